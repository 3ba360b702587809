//! Image loading and resizing for the XFeat backbone.
//!
//! Decided and assumed:
//! - Grayscale as XFeat does it: the network's first step is `x.mean(dim=1)`
//!   over the RGB channels of the image scaled to [0, 1], so gray =
//!   (R + G + B) / 3 of the normalised channels (no luma weights). A
//!   single-channel image is used as is; alpha is dropped; 16-bit images are
//!   scaled by 1/65535.
//! - Size: the longest side is resized to `max_image_size` (never upscaled),
//!   then each side is floored to a multiple of 32 as XFeat's `preprocess_tensor`
//!   does (`H // 32 * 32`). The resize goes from the original straight to the
//!   final size with a triangle (bilinear) filter whose support widens with the
//!   reduction, i.e. antialiased when shrinking; when the original is already of
//!   the final size no resampling happens at all.
//! - The exact per-axis ratios are kept: `scale_x = original_width / net_width`,
//!   `scale_y = original_height / net_height`. With coordinates measured from the
//!   image's top-left *corner* (COLMAP's convention, first pixel centre at 0.5),
//!   `x_original = x_net · scale_x`. A network pixel with integer index `i`
//!   (centre-at-integer, as grids and `argmax`es give) is at corner coordinate
//!   `i + 0.5`, hence at `(i + 0.5) · scale_x` in COLMAP's original-image pixels;
//!   see [`Prepared::net_to_colmap`].

use std::path::{Path, PathBuf};

/// XFeat needs both sides divisible by 32 (five stride-2 stages).
pub const SIDE_MULTIPLE: u32 = 32;

/// A single-channel f32 image, row-major, values nominally in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage32 {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl GrayImage32 {
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Result<GrayImage32, PreprocessError> {
        if data.len() != width as usize * height as usize {
            return Err(PreprocessError::BufferSize {
                width,
                height,
                len: data.len(),
            });
        }
        Ok(GrayImage32 {
            width,
            height,
            data,
        })
    }

    /// XFeat's grayscale of a decoded image (mean of the [0, 1] RGB channels,
    /// [`crate::image::unit_gray`], the one conversion of both stages).
    pub fn from_dynamic(img: &image::DynamicImage) -> GrayImage32 {
        let (width, height) = (img.width(), img.height());
        let data = crate::image::unit_gray(img);
        GrayImage32 {
            width,
            height,
            data,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PreprocessError {
    #[error("cannot read image {path}: {source}")]
    Read {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("image {name} is {width}x{height}: after resizing to max_image_size {max_image_size} a side is below {SIDE_MULTIPLE} px")]
    TooSmall {
        name: String,
        width: u32,
        height: u32,
        max_image_size: u32,
    },
    #[error("gray image buffer of {len} values does not match {width}x{height}")]
    BufferSize { width: u32, height: u32, len: usize },
}

/// A network-ready image and how it maps back to the original.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub image: GrayImage32,
    pub original_width: u32,
    pub original_height: u32,
    /// `original_width / image.width`.
    pub scale_x: f64,
    /// `original_height / image.height`.
    pub scale_y: f64,
}

impl Prepared {
    /// Network pixel index (centre-at-integer, possibly fractional) to COLMAP
    /// original-image coordinates (corner origin, first pixel centre at 0.5).
    pub fn net_to_colmap(&self, x_net: f64, y_net: f64) -> (f64, f64) {
        ((x_net + 0.5) * self.scale_x, (y_net + 0.5) * self.scale_y)
    }
}

/// The network input size for an original of `width × height`.
pub fn network_size(width: u32, height: u32, max_image_size: u32) -> (u32, u32) {
    let longest = width.max(height).max(1);
    let s = if longest > max_image_size {
        max_image_size as f64 / longest as f64
    } else {
        1.0
    };
    let w = (width as f64 * s).round() as u32;
    let h = (height as f64 * s).round() as u32;
    (
        w / SIDE_MULTIPLE * SIDE_MULTIPLE,
        h / SIDE_MULTIPLE * SIDE_MULTIPLE,
    )
}

/// The network input size of an original of `width × height` brought to
/// `max_image_size` and then magnified `upscale` times (1: [`network_size`]). The
/// scale search ([`crate::matcher::pair`]) matches an image of coarser ground
/// resolution at twice the size of its partner.
pub fn network_size_scaled(
    width: u32,
    height: u32,
    max_image_size: u32,
    upscale: u32,
) -> (u32, u32) {
    let u = upscale.max(1);
    network_size(
        width.saturating_mul(u),
        height.saturating_mul(u),
        max_image_size.saturating_mul(u),
    )
}

/// Resizes a gray image for the network (see module docs). `name` is used in
/// errors only.
pub fn prepare(
    gray: &GrayImage32,
    max_image_size: u32,
    name: &str,
) -> Result<Prepared, PreprocessError> {
    prepare_scaled(gray, max_image_size, 1, name)
}

/// [`prepare`] at [`network_size_scaled`]: `upscale` 2 magnifies the network image
/// twice (bilinear), so its grid has four times the cells.
pub fn prepare_scaled(
    gray: &GrayImage32,
    max_image_size: u32,
    upscale: u32,
    name: &str,
) -> Result<Prepared, PreprocessError> {
    let (w, h) = network_size_scaled(gray.width, gray.height, max_image_size, upscale);
    if w == 0 || h == 0 {
        return Err(PreprocessError::TooSmall {
            name: name.to_owned(),
            width: gray.width,
            height: gray.height,
            max_image_size,
        });
    }
    let image = if (w, h) == (gray.width, gray.height) {
        gray.clone()
    } else {
        let buf: image::ImageBuffer<image::Luma<f32>, Vec<f32>> =
            image::ImageBuffer::from_raw(gray.width, gray.height, gray.data.clone()).ok_or(
                PreprocessError::BufferSize {
                    width: gray.width,
                    height: gray.height,
                    len: gray.data.len(),
                },
            )?;
        let resized = image::imageops::resize(&buf, w, h, image::imageops::FilterType::Triangle);
        GrayImage32 {
            width: w,
            height: h,
            data: resized.into_raw(),
        }
    };
    Ok(Prepared {
        image,
        original_width: gray.width,
        original_height: gray.height,
        scale_x: gray.width as f64 / w as f64,
        scale_y: gray.height as f64 / h as f64,
    })
}

/// Decodes an image file and prepares it for the network.
pub fn load_and_prepare(path: &Path, max_image_size: u32) -> Result<Prepared, PreprocessError> {
    let img = image::open(path).map_err(|source| PreprocessError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    prepare(
        &GrayImage32::from_dynamic(&img),
        max_image_size,
        &path.display().to_string(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_never_upscale_and_are_multiples_of_32() {
        assert_eq!(network_size(6000, 4000, 1440), (1440, 960));
        assert_eq!(network_size(3072, 2048, 1024), (1024, 672));
        assert_eq!(network_size(1440, 1080, 1440), (1440, 1056));
        assert_eq!(network_size(500, 300, 1440), (480, 288));
        assert_eq!(network_size(20, 300, 1440), (0, 288));
    }

    #[test]
    fn upscaled_sizes_are_twice_the_base_before_rounding() {
        // 800 x 600 at 800: base 800 x 576; twice: 1600 x 1200 rounded down to 1184.
        assert_eq!(network_size_scaled(800, 600, 800, 1), (800, 576));
        assert_eq!(network_size_scaled(800, 600, 800, 2), (1600, 1184));
        // A large original is first brought to the limit, then magnified.
        assert_eq!(network_size_scaled(6000, 4000, 1440, 2), (2880, 1920));
        let g = GrayImage32::new(100, 70, vec![0.5; 7000]).unwrap();
        let p = prepare_scaled(&g, 1440, 2, "t").unwrap();
        assert_eq!((p.image.width, p.image.height), (192, 128));
        assert!((p.scale_x - 100.0 / 192.0).abs() < 1e-12);
    }

    #[test]
    fn scales_map_corners_back_to_the_original() {
        let g = GrayImage32::new(100, 70, vec![0.5; 7000]).unwrap();
        let p = prepare(&g, 1440, "t").unwrap();
        assert_eq!((p.image.width, p.image.height), (96, 64));
        let (x, y) = p.net_to_colmap(95.5, 63.5);
        assert!((x - 100.0).abs() < 1e-9 && (y - 70.0).abs() < 1e-9);
        let (x, y) = p.net_to_colmap(-0.5, -0.5);
        assert!(x.abs() < 1e-12 && y.abs() < 1e-12);
        // A constant image stays constant through the filter.
        assert!(p.image.data.iter().all(|v| (v - 0.5).abs() < 1e-6));
    }

    #[test]
    fn too_small_is_an_error_naming_the_image() {
        let g = GrayImage32::new(20, 300, vec![0.0; 6000]).unwrap();
        let e = prepare(&g, 1440, "thin.png").unwrap_err();
        assert!(e.to_string().contains("thin.png"));
    }

    #[test]
    fn rgb_gray_is_the_channel_mean() {
        let rgb = image::RgbImage::from_raw(2, 1, vec![255, 0, 0, 30, 60, 90]).unwrap();
        let g = GrayImage32::from_dynamic(&image::DynamicImage::ImageRgb8(rgb));
        assert!((g.data[0] - 1.0 / 3.0).abs() < 1e-6);
        assert!((g.data[1] - 60.0 / 255.0).abs() < 1e-6);
    }
}
