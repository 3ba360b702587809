//! An RGB canvas with the few primitives the report pictures need.
use std::path::Path;

/// 8-bit RGB colour.
pub type Color = [u8; 3];

/// What can go wrong saving a canvas.
#[derive(Debug, thiserror::Error)]
#[error("{}: writing the PNG: {source}", path.display())]
pub struct RasterError {
    pub path: std::path::PathBuf,
    #[source]
    pub source: image::ImageError,
}

/// An RGB raster.
#[derive(Debug, Clone)]
pub struct Canvas {
    image: image::RgbImage,
}

impl Canvas {
    /// A `width x height` canvas filled with `background`.
    pub fn new(width: u32, height: u32, background: Color) -> Self {
        Canvas {
            image: image::RgbImage::from_pixel(width, height, image::Rgb(background)),
        }
    }

    /// Wraps an image.
    pub fn from_image(image: image::RgbImage) -> Self {
        Canvas { image }
    }

    pub fn width(&self) -> u32 {
        self.image.width()
    }

    pub fn height(&self) -> u32 {
        self.image.height()
    }

    pub fn image(&self) -> &image::RgbImage {
        &self.image
    }

    /// The colour at `(x, y)`, `None` outside.
    pub fn get(&self, x: i64, y: i64) -> Option<Color> {
        if x < 0 || y < 0 || x >= i64::from(self.width()) || y >= i64::from(self.height()) {
            return None;
        }
        Some(self.image.get_pixel(x as u32, y as u32).0)
    }

    /// Sets one pixel (ignored outside).
    pub fn set(&mut self, x: i64, y: i64, color: Color) {
        if x >= 0 && y >= 0 && x < i64::from(self.width()) && y < i64::from(self.height()) {
            self.image.put_pixel(x as u32, y as u32, image::Rgb(color));
        }
    }

    /// Copies `other` with its top-left corner at `(x0, y0)`.
    pub fn blit(&mut self, other: &image::RgbImage, x0: i64, y0: i64) {
        for (x, y, p) in other.enumerate_pixels() {
            self.set(x0 + i64::from(x), y0 + i64::from(y), p.0);
        }
    }

    /// A one-pixel line between two points (Bresenham on the rounded end points).
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], color: Color) {
        let (mut x0, mut y0) = (a[0].floor() as i64, a[1].floor() as i64);
        let (x1, y1) = (b[0].floor() as i64, b[1].floor() as i64);
        let dx = (x1 - x0).abs();
        let dy = -(y1 - y0).abs();
        let sx = if x0 < x1 { 1 } else { -1 };
        let sy = if y0 < y1 { 1 } else { -1 };
        let mut err = dx + dy;
        // Bounded by the longer side; stops early at the end point.
        for _ in 0..=(dx.max(-dy) + 1) {
            self.set(x0, y0, color);
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }

    /// A line `thickness` pixels wide (square brush).
    pub fn thick_line(&mut self, a: [f64; 2], b: [f64; 2], thickness: u32, color: Color) {
        let r = f64::from(thickness.saturating_sub(1)) / 2.0;
        let steps = thickness.max(1);
        for i in 0..steps {
            for j in 0..steps {
                let (ox, oy) = (f64::from(i) - r, f64::from(j) - r);
                self.line([a[0] + ox, a[1] + oy], [b[0] + ox, b[1] + oy], color);
            }
        }
    }

    /// A filled disc of `radius` pixels centred at `c`.
    pub fn disc(&mut self, c: [f64; 2], radius: f64, color: Color) {
        let r = radius.ceil() as i64;
        let (cx, cy) = (c[0].floor() as i64, c[1].floor() as i64);
        for y in -r..=r {
            for x in -r..=r {
                if ((x * x + y * y) as f64) <= radius * radius {
                    self.set(cx + x, cy + y, color);
                }
            }
        }
    }

    /// A circle outline of `radius` pixels centred at `c`.
    pub fn circle(&mut self, c: [f64; 2], radius: f64, color: Color) {
        let n = (radius * 8.0).ceil().max(8.0) as usize;
        for i in 0..n {
            let a0 = std::f64::consts::TAU * i as f64 / n as f64;
            let a1 = std::f64::consts::TAU * (i + 1) as f64 / n as f64;
            self.line(
                [c[0] + radius * a0.cos(), c[1] + radius * a0.sin()],
                [c[0] + radius * a1.cos(), c[1] + radius * a1.sin()],
                color,
            );
        }
    }

    /// An "x" marker of half size `r` pixels, two pixels thick.
    pub fn cross(&mut self, c: [f64; 2], r: f64, color: Color) {
        self.thick_line([c[0] - r, c[1] - r], [c[0] + r, c[1] + r], 2, color);
        self.thick_line([c[0] - r, c[1] + r], [c[0] + r, c[1] - r], 2, color);
    }

    /// A filled axis-aligned rectangle `[x0, x1) x [y0, y1)`.
    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, color: Color) {
        for y in y0.max(0)..y1.min(i64::from(self.height())) {
            for x in x0.max(0)..x1.min(i64::from(self.width())) {
                self.set(x, y, color);
            }
        }
    }

    /// Writes the canvas as PNG.
    pub fn save_png(&self, path: &Path) -> Result<(), RasterError> {
        self.image
            .save_with_format(path, image::ImageFormat::Png)
            .map_err(|source| RasterError {
                path: path.to_path_buf(),
                source,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_covers_both_end_points_and_stays_on_the_segment() {
        let mut c = Canvas::new(20, 20, [0, 0, 0]);
        c.line([1.5, 2.5], [15.5, 9.5], [255, 0, 0]);
        assert_eq!(c.get(1, 2), Some([255, 0, 0]));
        assert_eq!(c.get(15, 9), Some([255, 0, 0]));
        let mut lit = 0;
        for y in 0..20 {
            for x in 0..20 {
                if c.get(x, y) == Some([255, 0, 0]) {
                    lit += 1;
                    // Distance of the pixel to the line through the end points.
                    let (dx, dy) = (14.0, 7.0);
                    let d = ((x as f64 - 1.0) * dy - (y as f64 - 2.0) * dx).abs()
                        / (dx * dx + dy * dy).sqrt();
                    assert!(d < 1.0, "pixel ({x}, {y}) is {d} px off the line");
                }
            }
        }
        // One pixel per column along the longer axis.
        assert_eq!(lit, 15);
    }

    #[test]
    fn shapes_outside_the_canvas_are_clipped() {
        let mut c = Canvas::new(4, 4, [0, 0, 0]);
        c.line([-10.0, -10.0], [20.0, 20.0], [9, 9, 9]);
        c.disc([100.0, 100.0], 3.0, [9, 9, 9]);
        assert_eq!(c.get(0, 0), Some([9, 9, 9]));
        assert_eq!(c.get(3, 3), Some([9, 9, 9]));
        assert_eq!(c.get(4, 4), None);
    }
}
