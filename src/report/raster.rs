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
    /// Drawing is limited to `[x0, x1) × [y0, y1)` when set.
    clip: Option<[i64; 4]>,
}

impl Canvas {
    /// A `width x height` canvas filled with `background`.
    pub fn new(width: u32, height: u32, background: Color) -> Self {
        Canvas {
            image: image::RgbImage::from_pixel(width, height, image::Rgb(background)),
            clip: None,
        }
    }

    /// Wraps an image.
    pub fn from_image(image: image::RgbImage) -> Self {
        Canvas { image, clip: None }
    }

    /// Limits all drawing to the rectangle `[x0, x1) × [y0, y1)` (`None`: the whole
    /// canvas).
    pub fn set_clip(&mut self, clip: Option<[i64; 4]>) {
        self.clip = clip;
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
        if let Some([x0, y0, x1, y1]) = self.clip {
            if x < x0 || y < y0 || x >= x1 || y >= y1 {
                return;
            }
        }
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

    /// Writes `text` with its top-left corner at `(x, y)` in a 5×7 pixel font scaled
    /// by `scale` (upper case letters, digits and ` ()-.:/,%+`; lower case letters are
    /// drawn as upper case, other characters as a blank). Returns the width drawn.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: u32, color: Color) -> i64 {
        let scale = i64::from(scale.max(1));
        let mut cx = x;
        for ch in text.chars() {
            let rows = glyph(ch.to_ascii_uppercase());
            for (r, bits) in rows.iter().enumerate() {
                for c in 0..5 {
                    if bits & (0x10 >> c) != 0 {
                        let (px, py) = (cx + c as i64 * scale, y + r as i64 * scale);
                        self.fill_rect(px, py, px + scale, py + scale, color);
                    }
                }
            }
            cx += 6 * scale;
        }
        cx - x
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

/// Rows (top first, 5 bits, most significant bit left) of a 5×7 glyph.
fn glyph(c: char) -> [u8; 7] {
    match c {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        _ => [0; 7],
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
    fn clip_rectangle_limits_drawing_and_text_marks_pixels() {
        let mut c = Canvas::new(40, 20, [0, 0, 0]);
        c.set_clip(Some([0, 0, 20, 20]));
        c.line([0.0, 5.0], [39.0, 5.0], [255, 0, 0]);
        assert_eq!(c.get(19, 5), Some([255, 0, 0]));
        assert_eq!(c.get(20, 5), Some([0, 0, 0]));
        c.set_clip(None);
        // 'I' is a 3-pixel bar on rows 0 and 6 and one column in between.
        let w = c.text(25, 2, "I", 1, [9, 9, 9]);
        assert_eq!(w, 6);
        assert_eq!(c.get(26, 2), Some([9, 9, 9]));
        assert_eq!(c.get(27, 5), Some([9, 9, 9]));
        assert_eq!(c.get(25, 5), Some([0, 0, 0]));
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
