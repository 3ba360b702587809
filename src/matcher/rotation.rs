//! Rotated copies of a network image, for the rotation search
//! (docs/decisions/100-rotation-search.md).
//!
//! Coordinates here are *corner* coordinates (the first pixel spans `[0, 1]`, its centre
//! at 0.5, as COLMAP's). With the base network image of `w × h` and the canvas of
//! `W × H`, a point `p` of the base maps to `q = c' + R_k (p − c)` with `c = (w/2, h/2)`,
//! `c' = (W/2, H/2)` and `R_k` the rotation by `k·45°` (x right, y down; exact 0/±1 for
//! multiples of 90°, so those copies are exact pixel permutations). For odd `k` the
//! canvas is square with side `(w + h)/√2` rounded up to a multiple of 32; for `k` = 2, 6
//! it is `h × w`. Canvas pixels outside the rotated image get the image's mean grey
//! (XFeat normalises its input per image; black padding would shift that and draw
//! strong edges). Points come back through `p = c + R_kᵀ (q − c')`, then to original
//! pixels by the per-axis resize ratio; a point more than one network pixel outside the
//! image drops its match, one closer is clipped.
use crate::matcher::options::ORIENTATIONS;
use crate::matcher::preprocess::{GrayImage32, SIDE_MULTIPLE};

/// A rotation of a base network image by `k·45°` onto a canvas (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rotation {
    /// Multiples of 45°, 0..7.
    pub k: u8,
    /// `[width, height]` of the unrotated network image.
    pub base: [u32; 2],
    /// `[width, height]` of the canvas, multiples of 32.
    pub canvas: [u32; 2],
}

impl Rotation {
    /// The rotation by `k·45°` (k taken modulo 8) of a `base_width × base_height` image.
    pub fn new(k: u8, base_width: u32, base_height: u32) -> Rotation {
        let k = k % ORIENTATIONS;
        let canvas = match k {
            0 | 4 => [base_width, base_height],
            2 | 6 => [base_height, base_width],
            _ => {
                let side = f64::from(base_width + base_height) * std::f64::consts::FRAC_1_SQRT_2;
                let m = f64::from(SIDE_MULTIPLE);
                let side = ((side / m).ceil() * m) as u32;
                [side, side]
            }
        };
        Rotation {
            k,
            base: [base_width, base_height],
            canvas,
        }
    }

    /// The angle in degrees.
    pub fn degrees(&self) -> f64 {
        f64::from(self.k) * 45.0
    }

    /// `(cos, sin)` of the angle, exact for multiples of 90°.
    fn cos_sin(&self) -> (f64, f64) {
        let r = std::f64::consts::FRAC_1_SQRT_2;
        let cos = [1.0, r, 0.0, -r, -1.0, -r, 0.0, r];
        let sin = [0.0, r, 1.0, r, 0.0, -r, -1.0, -r];
        (cos[self.k as usize], sin[self.k as usize])
    }

    /// A base point (corner coordinates) on the canvas.
    pub fn canvas_from_base(&self, p: [f64; 2]) -> [f64; 2] {
        let (c, s) = self.cos_sin();
        let (dx, dy) = (
            p[0] - f64::from(self.base[0]) / 2.0,
            p[1] - f64::from(self.base[1]) / 2.0,
        );
        [
            f64::from(self.canvas[0]) / 2.0 + c * dx - s * dy,
            f64::from(self.canvas[1]) / 2.0 + s * dx + c * dy,
        ]
    }

    /// A canvas point (corner coordinates) back on the base image.
    pub fn base_from_canvas(&self, q: [f64; 2]) -> [f64; 2] {
        let (c, s) = self.cos_sin();
        let (dx, dy) = (
            q[0] - f64::from(self.canvas[0]) / 2.0,
            q[1] - f64::from(self.canvas[1]) / 2.0,
        );
        [
            f64::from(self.base[0]) / 2.0 + c * dx + s * dy,
            f64::from(self.base[1]) / 2.0 - s * dx + c * dy,
        ]
    }
}

/// Rotates a network image by `k·45°` onto its canvas (bilinear; mean grey outside).
pub fn rotate_image(image: &GrayImage32, k: u8) -> (GrayImage32, Rotation) {
    let rotation = Rotation::new(k, image.width, image.height);
    if rotation.k == 0 {
        return (image.clone(), rotation);
    }
    let (w, h) = (image.width as usize, image.height as usize);
    let mean = if image.data.is_empty() {
        0.0
    } else {
        (image.data.iter().map(|&v| f64::from(v)).sum::<f64>() / image.data.len() as f64) as f32
    };
    let [cw, ch] = rotation.canvas;
    let mut data = vec![mean; cw as usize * ch as usize];
    for (row, out) in data.chunks_exact_mut(cw as usize).enumerate() {
        for (col, value) in out.iter_mut().enumerate() {
            let p = rotation.base_from_canvas([col as f64 + 0.5, row as f64 + 0.5]);
            // Index coordinates (pixel centres at integers).
            let (x, y) = (p[0] - 0.5, p[1] - 0.5);
            if x < -0.5 || y < -0.5 || x > w as f64 - 0.5 || y > h as f64 - 0.5 {
                continue;
            }
            let x = x.clamp(0.0, (w - 1) as f64);
            let y = y.clamp(0.0, (h - 1) as f64);
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
            let at = |xx: usize, yy: usize| image.data[yy * w + xx];
            let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
            let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
            *value = top * (1.0 - fy) + bottom * fy;
        }
    }
    (
        GrayImage32 {
            width: cw,
            height: ch,
            data,
        },
        rotation,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matcher::preprocess::SIDE_MULTIPLE;

    #[test]
    fn rotations_round_trip_and_compose() {
        for k in 0..8u8 {
            let r = Rotation::new(k, 640, 480);
            for p in [[0.0, 0.0], [640.0, 480.0], [12.5, 300.25], [320.0, 240.0]] {
                let q = r.canvas_from_base(p);
                let back = r.base_from_canvas(q);
                assert!((back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9);
                // Inside the canvas.
                assert!(
                    q[0] >= -1e-9 && q[0] <= f64::from(r.canvas[0]) + 1e-9,
                    "{k} {q:?}"
                );
                assert!(
                    q[1] >= -1e-9 && q[1] <= f64::from(r.canvas[1]) + 1e-9,
                    "{k} {q:?}"
                );
            }
            assert_eq!(r.canvas[0] % SIDE_MULTIPLE, 0);
            assert_eq!(r.canvas[1] % SIDE_MULTIPLE, 0);
        }
        // 90° (k = 2) sends the x axis to the y axis (x right, y down).
        let r = Rotation::new(2, 640, 480);
        assert_eq!(r.canvas, [480, 640]);
        let a = r.canvas_from_base([320.0, 240.0]);
        let b = r.canvas_from_base([330.0, 240.0]);
        assert!((b[0] - a[0]).abs() < 1e-12 && (b[1] - a[1] - 10.0).abs() < 1e-12);
        // 45° then 45° equals 90° up to the canvas offset: directions compose.
        let r1 = Rotation::new(1, 64, 64);
        let d0 = r1.canvas_from_base([32.0, 32.0]);
        let d1 = r1.canvas_from_base([42.0, 32.0]);
        let h = std::f64::consts::FRAC_1_SQRT_2 * 10.0;
        assert!((d1[0] - d0[0] - h).abs() < 1e-9 && (d1[1] - d0[1] - h).abs() < 1e-9);
    }

    #[test]
    fn quarter_turns_are_exact_pixel_permutations() {
        let (w, h) = (64usize, 32usize);
        let data: Vec<f32> = (0..w * h).map(|i| i as f32).collect();
        let img = GrayImage32 {
            width: w as u32,
            height: h as u32,
            data,
        };
        let (r, rot) = rotate_image(&img, 2);
        assert_eq!((r.width, r.height), (32, 64));
        // Independent derivation: x right, y down, rotation by +90° maps base pixel
        // (x, y) to canvas pixel (h - 1 - y, x).
        for y in 0..h {
            for x in 0..w {
                let (cx, cy) = (h - 1 - y, x);
                assert_eq!(r.data[cy * h + cx], img.data[y * w + x], "({x}, {y})");
            }
        }
        let (r4, _) = rotate_image(&img, 4);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(r4.data[(h - 1 - y) * w + (w - 1 - x)], img.data[y * w + x]);
            }
        }
        assert_eq!(rot.k, 2);
    }
}
