//! The EXIF focal length prior and the GPS position of a JPEG, read with the
//! `kamadak-exif` crate.
//!
//! GPS ([`read_jpeg_gps`]): GPSLatitude and GPSLongitude (three RATIONALs: degrees,
//! minutes, seconds) with GPSLatitudeRef `S` and GPSLongitudeRef `W` negating them, and
//! GPSAltitude (RATIONAL) with GPSAltitudeRef 1 (below sea level) negating it, as
//! COLMAP 3.8's `Bitmap::ExifLatitude/Longitude/Altitude` read them. Decided: without
//! GPSAltitude the altitude is 0 m (latitude and longitude still order neighbours);
//! without either of latitude and longitude there is no position.
//!
//! What is read: the first APP1 segment of a JPEG that starts with `Exif\0\0` and, in
//! its Exif IFD, FocalLengthIn35mmFilm (0xA405), FocalLength (0x920A),
//! FocalPlaneXResolution (0xA20E), FocalPlaneResolutionUnit (0xA210) and
//! PixelXDimension (0xA002), each as SHORT, LONG, RATIONAL or SRATIONAL (its first value).
//! Only JPEGs are read (a TIFF, PNG or WebP with EXIF gives no prior, as before the
//! crate was used).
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
//! error: the focal length is only a starting value for the mapper. The crate reads on
//! past a damaged IFD (`continue_on_error`), so one bad entry loses only its own value.
use std::path::Path;

use exif::{In, Reader, Tag, Value};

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

/// The Exif APP1 segment of a JPEG's bytes, parsed (what a damaged segment still
/// gives, too), or `None` when the bytes are not a JPEG or have no such segment.
fn parse_jpeg_exif(bytes: &[u8]) -> Option<exif::Exif> {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return None;
    }
    let tiff = exif::get_exif_attr_from_jpeg(&mut std::io::Cursor::new(bytes)).ok()?;
    match Reader::new().continue_on_error(true).read_raw(tiff) {
        Ok(parsed) => Some(parsed),
        Err(e) => e.distill_partial_result(|_| {}).ok(),
    }
}

/// The EXIF values of a JPEG file's bytes, `None` without an Exif APP1 segment whose
/// TIFF block holds an Exif IFD with at least one entry.
pub fn read_jpeg_exif(bytes: &[u8]) -> Option<ExifFocal> {
    let parsed = parse_jpeg_exif(bytes)?;
    // Without an Exif IFD there is nothing to read (its pointer in IFD0 is missing or
    // unreadable).
    if !parsed
        .fields()
        .any(|f| f.ifd_num == In::PRIMARY && f.tag.context() == exif::Context::Exif)
    {
        return None;
    }
    let number = |tag: Tag| {
        parsed
            .get_field(tag, In::PRIMARY)
            .and_then(|f| first_number(&f.value))
    };
    Some(ExifFocal {
        focal_length_mm: number(Tag::FocalLength),
        focal_length_35mm: number(Tag::FocalLengthIn35mmFilm),
        focal_plane_x_resolution: number(Tag::FocalPlaneXResolution),
        focal_plane_unit: number(Tag::FocalPlaneResolutionUnit).map(|v| v as u16),
        pixel_x_dimension: number(Tag::PixelXDimension),
    })
}

/// A GPS position from EXIF: WGS84 degrees and metres above sea level.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsPosition {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub altitude_m: f64,
}

/// The GPS position of the JPEG at `path` (see the module docs), or `None`.
pub fn gps_position(path: &Path) -> Option<GpsPosition> {
    let bytes = std::fs::read(path).ok()?;
    read_jpeg_gps(&bytes)
}

/// The GPS position of a JPEG file's bytes, or `None` (not a JPEG, no Exif APP1
/// segment, no readable latitude and longitude).
pub fn read_jpeg_gps(bytes: &[u8]) -> Option<GpsPosition> {
    let parsed = parse_jpeg_exif(bytes)?;
    let field = |tag: Tag| parsed.get_field(tag, In::PRIMARY).map(|f| &f.value);
    let first_byte = |tag: Tag| match field(tag)? {
        Value::Ascii(v) => v.first().and_then(|s| s.first()).copied(),
        Value::Byte(v) => v.first().copied(),
        _ => None,
    };
    let angle = |tag: Tag, negative_ref: Tag, negative: u8| -> Option<f64> {
        let Value::Rational(v) = field(tag)? else {
            return None;
        };
        let mut degrees = 0.0;
        for (r, unit) in v.iter().zip([1.0, 60.0, 3600.0]) {
            if r.denom == 0 {
                return None;
            }
            degrees += f64::from(r.num) / f64::from(r.denom) / unit;
        }
        let sign = if first_byte(negative_ref).map(|b| b.to_ascii_uppercase()) == Some(negative) {
            -1.0
        } else {
            1.0
        };
        Some(sign * degrees).filter(|d| d.is_finite())
    };
    let latitude_deg = angle(Tag::GPSLatitude, Tag::GPSLatitudeRef, b'S')?;
    let longitude_deg = angle(Tag::GPSLongitude, Tag::GPSLongitudeRef, b'W')?;
    if latitude_deg.abs() > 90.0 || longitude_deg.abs() > 360.0 {
        return None;
    }
    let altitude = field(Tag::GPSAltitude)
        .and_then(first_number)
        .filter(|a| a.is_finite())
        .unwrap_or(0.0);
    let below = first_byte(Tag::GPSAltitudeRef) == Some(1);
    Some(GpsPosition {
        latitude_deg,
        longitude_deg,
        altitude_m: if below { -altitude } else { altitude },
    })
}

/// The first value of a SHORT, LONG, RATIONAL or SRATIONAL field (`None` for other
/// types, an empty field or a zero denominator).
fn first_number(value: &Value) -> Option<f64> {
    match value {
        Value::Short(v) => v.first().map(|x| f64::from(*x)),
        Value::Long(v) => v.first().map(|x| f64::from(*x)),
        Value::Rational(v) => v.first().and_then(|r| {
            let (num, den) = (f64::from(r.num), f64::from(r.denom));
            (den != 0.0).then(|| num / den)
        }),
        Value::SRational(v) => v.first().and_then(|r| {
            let (num, den) = (f64::from(r.num), f64::from(r.denom));
            (den != 0.0).then(|| num / den)
        }),
        _ => None,
    }
}
