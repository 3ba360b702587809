//! The image and patch layer below both the matcher and the refinement: one 8-bit
//! grey image type ([`GrayImage`]), its grey conversions, and the patch matcher
//! ([`patch`]).
//!
//! One grey conversion, [`unit_gray`]: the mean of the RGB channels in 0..1, XFeat's
//! own (its network starts with `x.mean(dim=1)`). The network input, the matcher's
//! sub-pixel stage and the track refinement all read it, so the patches both stages
//! correlate are the pixels the network saw; the patch score is a normalised
//! correlation, so what counts is that every image goes through the same conversion,
//! not its channel weights.
//! 8-bit images ([`GrayImage`]) are it rounded to 0..255. The measurement that
//! replaced refine's former luma is in `docs/decisions/203-one-grey-conversion.md`.
//!
//! Pixel convention: COLMAP's (first pixel centre at 0.5, 0.5); the pixel of row
//! `r`, column `c` is sampled at `(c + 0.5, r + 0.5)`.
pub mod patch;

use std::path::{Path, PathBuf};

pub use patch::{refine_observation, PatchMatchOptions, PatchOutcome};

/// The grey of a decoded image in 0..1, row major: the mean of the RGB channels
/// (no luma weights). A single-channel image is used as is (16-bit scaled by
/// 1/65535); alpha is dropped.
pub fn unit_gray(img: &::image::DynamicImage) -> Vec<f32> {
    match img {
        ::image::DynamicImage::ImageLuma8(g) => {
            g.as_raw().iter().map(|v| *v as f32 / 255.0).collect()
        }
        ::image::DynamicImage::ImageLuma16(g) => {
            g.as_raw().iter().map(|v| *v as f32 / 65535.0).collect()
        }
        _ => {
            let rgb = img.to_rgb32f();
            rgb.as_raw()
                .chunks_exact(3)
                .map(|p| (p[0] + p[1] + p[2]) / 3.0)
                .collect()
        }
    }
}

/// An image file that could not be decoded.
#[derive(Debug, thiserror::Error)]
#[error("reading image {path}: {source}")]
pub struct ReadError {
    pub path: PathBuf,
    pub source: ::image::ImageError,
}

/// An 8-bit grey image, row major.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl GrayImage {
    /// Reads any format of the `image` crate through [`unit_gray`], rounded to 8 bits.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let img = ::image::open(path).map_err(|source| ReadError {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(Self::from_unit_gray(
            img.width(),
            img.height(),
            &unit_gray(&img),
        ))
    }

    /// Grey values in 0..1 (row major, `width × height`, as [`unit_gray`] gives them)
    /// rounded to 8 bits.
    pub fn from_unit_gray(width: u32, height: u32, data: &[f32]) -> Self {
        Self {
            width: width as usize,
            height: height as usize,
            data: data
                .iter()
                .map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
                .collect(),
        }
    }

    /// Bilinear value at COLMAP pixel coordinates (first pixel centre at 0.5);
    /// `None` unless all four neighbours are inside.
    #[inline(always)]
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        let xa = x - 0.5;
        let ya = y - 0.5;
        if !(xa >= 0.0 && ya >= 0.0) {
            return None;
        }
        // Truncation is the floor of a non-negative value, inline where `floor` is a
        // libm call on baseline x86-64 (the patch matcher's hottest line); the bound
        // is written so a saturated cast cannot wrap.
        let (c, r) = (xa as usize, ya as usize);
        if c >= self.width.saturating_sub(1) || r >= self.height.saturating_sub(1) {
            return None;
        }
        Some(self.bilinear(xa, ya, c, r))
    }

    /// [`sample`](Self::sample) where the caller knows it is inside (by
    /// [`inside`](Self::inside)): the same value, without the branches.
    #[inline(always)]
    pub fn sample_inside(&self, x: f64, y: f64) -> f64 {
        let xa = x - 0.5;
        let ya = y - 0.5;
        self.bilinear(xa, ya, xa as usize, ya as usize)
    }

    /// Whether [`sample`](Self::sample) is `Some` at every point of the rectangle
    /// `[x0, x1] × [y0, y1]` (each axis's valid set is an interval, so its corners
    /// decide).
    pub fn inside(&self, x0: f64, x1: f64, y0: f64, y1: f64) -> bool {
        self.sample(x0, y0).is_some() && self.sample(x1, y1).is_some()
    }

    #[inline(always)]
    fn bilinear(&self, xa: f64, ya: f64, c: usize, r: usize) -> f64 {
        let fx = xa - c as f64;
        let fy = ya - r as f64;
        let i = r * self.width + c;
        let v00 = self.data[i] as f64;
        let v01 = self.data[i + 1] as f64;
        let v10 = self.data[i + self.width] as f64;
        let v11 = self.data[i + self.width + 1] as f64;
        (1.0 - fy) * ((1.0 - fx) * v00 + fx * v01) + fy * ((1.0 - fx) * v10 + fx * v11)
    }
}

#[cfg(test)]
mod tests {
    use super::{unit_gray, GrayImage};

    /// Values worked by hand: (R + G + B) / 3, then rounded to 8 bits.
    #[test]
    fn grey_is_the_channel_mean_rounded_to_8_bits() {
        let rgb =
            ::image::RgbImage::from_raw(4, 1, vec![255, 0, 0, 30, 60, 90, 10, 20, 31, 0, 128, 255])
                .expect("4 pixels");
        let img = ::image::DynamicImage::ImageRgb8(rgb);
        let g = unit_gray(&img);
        assert!((g[0] - 1.0 / 3.0).abs() < 1e-6);
        assert!((g[1] - 60.0 / 255.0).abs() < 1e-6);
        let q = GrayImage::from_unit_gray(4, 1, &g);
        // 85; 60; 61 / 3 = 20.33 -> 20; 383 / 3 = 127.67 -> 128.
        assert_eq!(q.data, vec![85, 60, 20, 128]);
    }

    #[test]
    fn an_opened_file_is_the_decoded_grey_rounded() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("rgb.png");
        let rgb = ::image::RgbImage::from_fn(5, 3, |x, y| {
            ::image::Rgb([(40 * x) as u8, (70 * y) as u8, (13 * x * y + 7) as u8])
        });
        rgb.save(&path).expect("write png");
        let opened = GrayImage::open(&path).expect("read png");
        assert_eq!((opened.width, opened.height), (5, 3));
        for (i, p) in rgb.pixels().enumerate() {
            let mean = (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0;
            assert_eq!(opened.data[i], mean.round() as u8, "pixel {i}");
        }
        // An 8-bit grey file is read as it is.
        let grey =
            ::image::GrayImage::from_fn(4, 2, |x, y| ::image::Luma([(31 * x + 90 * y) as u8]));
        let gpath = dir.path().join("grey.png");
        grey.save(&gpath).expect("write png");
        assert_eq!(
            GrayImage::open(&gpath).expect("read png").data,
            grey.into_raw()
        );
    }
}
