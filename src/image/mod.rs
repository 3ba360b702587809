//! The image and patch layer below both the matcher and the refinement: one 8-bit
//! grey image type ([`GrayImage`]), its grey conversions, and the patch matcher
//! ([`patch`]).
//!
//! Two grey conversions exist for now, one per stage, kept as they were so that
//! results stay byte-identical:
//! - [`GrayImage::from_unit_gray`]: the matcher's sub-pixel stage quantises XFeat's
//!   grey (mean of the RGB channels in 0..1, `matcher::preprocess`) to 8 bits,
//!   so the patches it matches are the pixels the network saw.
//! - [`GrayImage::open`]: the track refinement decodes an image as luminance (the
//!   `image` crate's `to_luma8`, Rec. 709 weights).
//!
//! Pixel convention: COLMAP's (first pixel centre at 0.5, 0.5); the pixel of row
//! `r`, column `c` is sampled at `(c + 0.5, r + 0.5)`.
pub mod patch;

use std::path::{Path, PathBuf};

pub use patch::{refine_observation, PatchMatchOptions, PatchOutcome};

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
    /// Reads any format of the `image` crate as luminance (the track refinement's
    /// conversion).
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let img = ::image::open(path).map_err(|source| ReadError {
            path: path.to_path_buf(),
            source,
        })?;
        let g = img.to_luma8();
        Ok(Self {
            width: g.width() as usize,
            height: g.height() as usize,
            data: g.into_raw(),
        })
    }

    /// Grey values in 0..1 (row major, `width × height`) rounded to 8 bits (the
    /// matcher's conversion, applied to its mean-of-RGB grey).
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
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        let xa = x - 0.5;
        let ya = y - 0.5;
        let x0 = xa.floor();
        let y0 = ya.floor();
        if !(x0 >= 0.0 && y0 >= 0.0) {
            return None;
        }
        let (c, r) = (x0 as usize, y0 as usize);
        if c + 1 >= self.width || r + 1 >= self.height {
            return None;
        }
        let fx = xa - x0;
        let fy = ya - y0;
        let i = r * self.width + c;
        let v00 = self.data[i] as f64;
        let v01 = self.data[i + 1] as f64;
        let v10 = self.data[i + self.width] as f64;
        let v11 = self.data[i + self.width + 1] as f64;
        Some((1.0 - fy) * ((1.0 - fx) * v00 + fx * v01) + fy * ((1.0 - fx) * v10 + fx * v11))
    }
}
