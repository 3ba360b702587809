//! The EXIF focal length prior of a JPEG, read by hand (no EXIF crate is used).
//!
//! What is read: the first APP1 segment of a JPEG that starts with `Exif\0\0`, its TIFF
//! header (`II` or `MM` byte order), IFD0's pointer to the Exif IFD (tag 0x8769) and,
//! there, FocalLengthIn35mmFilm (0xA405), FocalLength (0x920A), FocalPlaneXResolution
//! (0xA20E), FocalPlaneResolutionUnit (0xA210) and PixelXDimension (0xA002).
//!
//! Decided (COLMAP 3.8's `Bitmap::ExifFocalLength` reads the same tags and prefers the
//! 35 mm equivalent too), the focal length in pixels of an image whose longest side is
//! `max(w, h)` is, in this order:
//! 1. `f35 / 35 · max(w, h)` when FocalLengthIn35mmFilm is positive;
//! 2. `f_mm / sensor_width_mm · max(w, h)` when FocalLength is positive and the sensor
//!    width is known from the focal plane resolution: `PixelXDimension /
//!    FocalPlaneXResolution` in the resolution unit (2 inch, 3 cm, 4 mm, 5 µm),
//!    converted to mm (`max(w, h)` rather than PixelXDimension scales it, so a resized
//!    copy keeps the same field of view). COLMAP also looks the camera model up in its
//!    sensor-width database; tiepoint has no such table, so that source is missing;
//! 3. otherwise `None`, and the caller uses COLMAP's default `1.2 · max(w, h)`.
//!
//! Assumed: every value that cannot be read (a file that is not a JPEG, a truncated
//! segment, an offset out of range, a zero denominator) means "no prior", never an
//! error: the focal length is only a starting value for the mapper.
use std::path::Path;

/// Tag numbers read.
const TAG_EXIF_IFD: u16 = 0x8769;
const TAG_FOCAL_LENGTH: u16 = 0x920A;
const TAG_FOCAL_35MM: u16 = 0xA405;
const TAG_FOCAL_PLANE_X_RES: u16 = 0xA20E;
const TAG_FOCAL_PLANE_UNIT: u16 = 0xA210;
const TAG_PIXEL_X_DIMENSION: u16 = 0xA002;

/// The EXIF values the focal prior uses (all optional).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExifFocal {
    pub focal_length_mm: Option<f64>,
    pub focal_length_35mm: Option<f64>,
    pub focal_plane_x_resolution: Option<f64>,
    /// 2 inch, 3 cm, 4 mm, 5 µm (the TIFF/EXIF codes).
    pub focal_plane_unit: Option<u16>,
    pub pixel_x_dimension: Option<f64>,
}

impl ExifFocal {
    /// The focal length in pixels for an image of `width × height` (see the module
    /// docs), or `None`.
    pub fn focal_px(&self, width: u32, height: u32) -> Option<f64> {
        let max_size = f64::from(width.max(height));
        if let Some(f35) = self.focal_length_35mm.filter(|f| *f > 0.0) {
            return Some(f35 / 35.0 * max_size);
        }
        let f_mm = self.focal_length_mm.filter(|f| *f > 0.0)?;
        let resolution = self
            .focal_plane_x_resolution
            .filter(|r| r.is_finite() && *r > 0.0)?;
        let pixels = self.pixel_x_dimension.filter(|p| *p > 0.0)?;
        let mm_per_unit = match self.focal_plane_unit? {
            2 => 25.4,
            3 => 10.0,
            4 => 1.0,
            5 => 0.001,
            _ => return None,
        };
        let sensor_width_mm = pixels / resolution * mm_per_unit;
        let focal = f_mm / sensor_width_mm * max_size;
        (focal.is_finite() && focal > 0.0).then_some(focal)
    }
}

/// The focal prior of the JPEG at `path` for its `width × height`, or `None` (not a
/// JPEG, no EXIF, no usable tags, or the file cannot be read).
pub fn focal_length_prior(path: &Path, width: u32, height: u32) -> Option<f64> {
    let bytes = std::fs::read(path).ok()?;
    read_jpeg_exif(&bytes)?.focal_px(width, height)
}

/// The EXIF values of a JPEG file's bytes, `None` without an Exif APP1 segment.
pub fn read_jpeg_exif(bytes: &[u8]) -> Option<ExifFocal> {
    if bytes.get(0..2)? != [0xFF, 0xD8] {
        return None;
    }
    let mut at = 2usize;
    loop {
        if *bytes.get(at)? != 0xFF {
            return None;
        }
        let marker = *bytes.get(at + 1)?;
        // Markers without a length: padding, TEM, RSTn.
        if marker == 0xFF {
            at += 1;
            continue;
        }
        if marker == 0x01 || (0xD0..=0xD7).contains(&marker) {
            at += 2;
            continue;
        }
        // Start of scan or end of image: no metadata follows.
        if marker == 0xDA || marker == 0xD9 {
            return None;
        }
        let length = usize::from(u16::from_be_bytes([
            *bytes.get(at + 2)?,
            *bytes.get(at + 3)?,
        ]));
        if length < 2 {
            return None;
        }
        let payload = bytes.get(at + 4..at + 2 + length)?;
        if marker == 0xE1 && payload.starts_with(b"Exif\0\0") {
            return parse_tiff(&payload[6..]);
        }
        at += 2 + length;
    }
}

/// A TIFF block's byte order.
#[derive(Clone, Copy)]
struct Tiff<'a> {
    data: &'a [u8],
    little: bool,
}

impl Tiff<'_> {
    fn u16(&self, at: usize) -> Option<u16> {
        let b = self.data.get(at..at.checked_add(2)?)?;
        Some(if self.little {
            u16::from_le_bytes([b[0], b[1]])
        } else {
            u16::from_be_bytes([b[0], b[1]])
        })
    }

    fn u32(&self, at: usize) -> Option<u32> {
        let b = self.data.get(at..at.checked_add(4)?)?;
        let b = [b[0], b[1], b[2], b[3]];
        Some(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    /// The entries of the IFD at `offset`: (tag, type, count, value-or-offset field
    /// position).
    fn entries(&self, offset: usize) -> Option<Vec<(u16, u16, u32, usize)>> {
        let n = usize::from(self.u16(offset)?);
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            let e = offset + 2 + 12 * i;
            out.push((self.u16(e)?, self.u16(e + 2)?, self.u32(e + 4)?, e + 8));
        }
        Some(out)
    }

    /// A numeric value of one entry: SHORT (3), LONG (4), RATIONAL (5), SRATIONAL (10).
    fn number(&self, kind: u16, count: u32, field: usize) -> Option<f64> {
        if count == 0 {
            return None;
        }
        match kind {
            3 => self.u16(field).map(f64::from),
            4 => self.u32(field).map(f64::from),
            5 | 10 => {
                let at = usize::try_from(self.u32(field)?).ok()?;
                let (num, den) = (self.u32(at)?, self.u32(at + 4)?);
                let (num, den) = if kind == 10 {
                    (f64::from(num as i32), f64::from(den as i32))
                } else {
                    (f64::from(num), f64::from(den))
                };
                (den != 0.0).then(|| num / den)
            }
            _ => None,
        }
    }
}

fn parse_tiff(data: &[u8]) -> Option<ExifFocal> {
    let little = match data.get(0..2)? {
        b"II" => true,
        b"MM" => false,
        _ => return None,
    };
    let tiff = Tiff { data, little };
    if tiff.u16(2)? != 42 {
        return None;
    }
    let ifd0 = usize::try_from(tiff.u32(4)?).ok()?;
    let exif_ifd = tiff
        .entries(ifd0)?
        .into_iter()
        .find(|e| e.0 == TAG_EXIF_IFD)
        .and_then(|(_, kind, count, field)| tiff.number(kind, count, field))?;
    let mut out = ExifFocal::default();
    for (tag, kind, count, field) in tiff.entries(exif_ifd as usize)? {
        let value = tiff.number(kind, count, field);
        match tag {
            TAG_FOCAL_LENGTH => out.focal_length_mm = value,
            TAG_FOCAL_35MM => out.focal_length_35mm = value,
            TAG_FOCAL_PLANE_X_RES => out.focal_plane_x_resolution = value,
            TAG_FOCAL_PLANE_UNIT => out.focal_plane_unit = value.map(|v| v as u16),
            TAG_PIXEL_X_DIMENSION => out.pixel_x_dimension = value,
            _ => {}
        }
    }
    Some(out)
}
