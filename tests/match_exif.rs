//! The EXIF focal prior, on JPEGs built here with hand-made EXIF blocks: the byte
//! layout is written from the TIFF 6.0 / EXIF 2.3 structure (header, IFD0 with the
//! Exif IFD pointer, the Exif IFD, rationals after it), independently of the reader.
use std::path::Path;

use tiepoint::matcher::exif::{focal_length_prior, read_jpeg_exif, ExifFocal};

/// An EXIF entry: tag, and its value.
enum Value {
    Short(u16),
    Rational(u32, u32),
}

/// The TIFF block (after `Exif\0\0`) holding `entries` in the Exif IFD.
fn tiff_block(little: bool, entries: &[(u16, Value)]) -> Vec<u8> {
    let u16b = |v: u16| {
        if little {
            v.to_le_bytes()
        } else {
            v.to_be_bytes()
        }
    };
    let u32b = |v: u32| {
        if little {
            v.to_le_bytes()
        } else {
            v.to_be_bytes()
        }
    };
    let mut out = Vec::new();
    out.extend_from_slice(if little { b"II" } else { b"MM" });
    out.extend_from_slice(&u16b(42));
    out.extend_from_slice(&u32b(8)); // IFD0 right after the header
                                     // IFD0: one entry, the Exif IFD pointer (LONG), then next-IFD 0.
    let exif_ifd = 8 + 2 + 12 + 4;
    out.extend_from_slice(&u16b(1));
    out.extend_from_slice(&u16b(0x8769));
    out.extend_from_slice(&u16b(4));
    out.extend_from_slice(&u32b(1));
    out.extend_from_slice(&u32b(exif_ifd as u32));
    out.extend_from_slice(&u32b(0));
    assert_eq!(out.len(), exif_ifd);
    // Exif IFD, rationals after it.
    let mut data_at = exif_ifd + 2 + 12 * entries.len() + 4;
    let mut data = Vec::new();
    out.extend_from_slice(&u16b(entries.len() as u16));
    for (tag, value) in entries {
        out.extend_from_slice(&u16b(*tag));
        match value {
            Value::Short(v) => {
                out.extend_from_slice(&u16b(3));
                out.extend_from_slice(&u32b(1));
                out.extend_from_slice(&u16b(*v));
                out.extend_from_slice(&[0, 0]);
            }
            Value::Rational(n, d) => {
                out.extend_from_slice(&u16b(5));
                out.extend_from_slice(&u32b(1));
                out.extend_from_slice(&u32b(data_at as u32));
                data.extend_from_slice(&u32b(*n));
                data.extend_from_slice(&u32b(*d));
                data_at += 8;
            }
        }
    }
    out.extend_from_slice(&u32b(0));
    out.extend_from_slice(&data);
    out
}

/// A real 64×48 JPEG (encoded by the `image` crate) with an APP1 Exif segment inserted
/// after SOI (and an APP0-like segment before it, which the reader must skip).
fn jpeg_with_exif(tiff: &[u8]) -> Vec<u8> {
    let img =
        image::GrayImage::from_fn(64, 48, |x, y| image::Luma([((x * 3 + y * 5) % 256) as u8]));
    let mut encoded = Vec::new();
    image::DynamicImage::ImageLuma8(img)
        .write_to(
            &mut std::io::Cursor::new(&mut encoded),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    assert_eq!(&encoded[..2], &[0xFF, 0xD8]);
    let mut out = vec![0xFF, 0xD8];
    // A comment segment first (COM, 0xFE).
    let comment = b"made by the test";
    out.extend_from_slice(&[0xFF, 0xFE]);
    out.extend_from_slice(&((comment.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(comment);
    let mut payload = b"Exif\0\0".to_vec();
    payload.extend_from_slice(tiff);
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&((payload.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(&payload);
    out.extend_from_slice(&encoded[2..]);
    out
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    // Still a JPEG every decoder reads.
    let img = image::open(&path).unwrap();
    assert_eq!((img.width(), img.height()), (64, 48));
    path
}

#[test]
fn the_35mm_equivalent_wins_in_both_byte_orders() {
    let dir = tempfile::tempdir().unwrap();
    for little in [true, false] {
        let tiff = tiff_block(
            little,
            &[
                (0x920A, Value::Rational(43, 10)), // 4.3 mm
                (0xA405, Value::Short(28)),        // 28 mm equivalent
            ],
        );
        let path = write(dir.path(), &format!("{little}.jpg"), &jpeg_with_exif(&tiff));
        // COLMAP: f35 / 35 · max(w, h), for the size the caller gives.
        let f = focal_length_prior(&path, 4000, 3000).unwrap();
        assert!((f - 28.0 / 35.0 * 4000.0).abs() < 1e-9, "{f}");
    }
}

#[test]
fn focal_length_and_focal_plane_resolution_give_the_sensor_width() {
    // 6000 px across a 23.5 mm sensor: 6000 / 2.35 px per cm (unit 3), f = 35 mm.
    let tiff = tiff_block(
        true,
        &[
            (0x920A, Value::Rational(35, 1)),
            (0xA002, Value::Short(6000)),
            (0xA20E, Value::Rational(600_000, 235)),
            (0xA210, Value::Short(3)),
        ],
    );
    let exif = read_jpeg_exif(&jpeg_with_exif(&tiff)).unwrap();
    assert_eq!(exif.focal_length_mm, Some(35.0));
    assert_eq!(exif.focal_length_35mm, None);
    let f = exif.focal_px(6000, 4000).unwrap();
    assert!((f - 35.0 / 23.5 * 6000.0).abs() < 1e-6, "{f}");
    // Resized to 1500 px wide, the same optics give a quarter of the pixels.
    let f = exif.focal_px(1500, 1000).unwrap();
    assert!((f - 35.0 / 23.5 * 1500.0).abs() < 1e-6, "{f}");
}

#[test]
fn no_usable_exif_means_no_prior() {
    let dir = tempfile::tempdir().unwrap();
    // Focal length alone: no sensor width (tiepoint has no camera database).
    let only_mm = tiff_block(true, &[(0x920A, Value::Rational(50, 1))]);
    let path = write(dir.path(), "mm.jpg", &jpeg_with_exif(&only_mm));
    assert_eq!(focal_length_prior(&path, 640, 480), None);
    // A zero denominator.
    let zero = tiff_block(
        false,
        &[(0xA405, Value::Short(0)), (0x920A, Value::Rational(5, 0))],
    );
    assert_eq!(
        read_jpeg_exif(&jpeg_with_exif(&zero)).unwrap(),
        ExifFocal {
            focal_length_35mm: Some(0.0),
            ..ExifFocal::default()
        }
    );
    assert_eq!(
        focal_length_prior(
            &write(dir.path(), "z.jpg", &jpeg_with_exif(&zero)),
            640,
            480
        ),
        None
    );
    // An Exif segment without a TIFF block, a PNG, a missing file, and truncations.
    let plain = jpeg_with_exif(&[]);
    assert_eq!(read_jpeg_exif(&plain), None);
    assert_eq!(read_jpeg_exif(b"\x89PNG\r\n\x1a\n"), None);
    assert_eq!(
        focal_length_prior(&dir.path().join("absent.jpg"), 640, 480),
        None
    );
    let good = jpeg_with_exif(&tiff_block(true, &[(0xA405, Value::Short(50))]));
    assert!(read_jpeg_exif(&good).is_some());
    for cut in 0..good.len().min(200) {
        let _ = read_jpeg_exif(&good[..cut]); // must not panic
    }
}
