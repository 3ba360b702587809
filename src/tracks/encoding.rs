//! The match store's file format for one pair's [`PairMatches`].
//!
//! Layout (all little-endian), version 1:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `TPPM` |
//! | 4 | 2 | format version (1) |
//! | 6 | 2 | header length in bytes (40) |
//! | 8 | 4 | image_id1 (u32) |
//! | 12 | 4 | image_id2 (u32) |
//! | 16 | 8 | width1, height1 (u32 each) |
//! | 24 | 8 | width2, height2 (u32 each) |
//! | 32 | 8 | number of matches `n` (u64) |
//! | 40 | 20·n | per match x1, y1, x2, y2, P_f (f32 each) |
//!
//! Decided: the file length must be exactly `header + 20·n`; the count is checked
//! against the bytes present before anything is allocated, so a corrupt or truncated
//! file is an error naming what is wrong, never a large allocation. A decoded pair is
//! checked like any input ([`PairMatches::check`]). Coordinates are stored as given:
//! original-image COLMAP pixels (first pixel centre at 0.5). A later version may
//! lengthen the header; a reader of version 1 refuses any other version.
use std::io::Write;
use std::path::{Path, PathBuf};

use super::{PairMatches, TracksError};
use crate::util::fs::{write_file_atomically, FsError};

/// The first four bytes of a pair file.
pub const MAGIC: [u8; 4] = *b"TPPM";
/// The version this code writes and reads.
pub const VERSION: u16 = 1;
/// Header bytes of version 1.
pub const HEADER_LEN: usize = 40;
/// Bytes per match.
pub const RECORD_LEN: usize = 20;

/// What is wrong with an encoded pair.
#[derive(Debug, thiserror::Error)]
pub enum EncodingError {
    #[error("{}not a tiepoint pair-matches file (magic {found:?}, expected \"TPPM\")", at(.path))]
    BadMagic {
        path: Option<PathBuf>,
        found: Vec<u8>,
    },
    #[error("{}format version {version} is not supported (this build reads version {VERSION})", at(.path))]
    UnsupportedVersion { path: Option<PathBuf>, version: u16 },
    #[error("{}header length {header_len} does not match version 1's {HEADER_LEN}", at(.path))]
    BadHeader {
        path: Option<PathBuf>,
        header_len: u16,
    },
    #[error("{}{len} bytes, but the header and {count} matches need {expected}", at(.path))]
    WrongLength {
        path: Option<PathBuf>,
        len: usize,
        count: u64,
        expected: String,
    },
    #[error("{}{source}", at(.path))]
    Invalid {
        path: Option<PathBuf>,
        source: TracksError,
    },
    #[error("{}cannot read: {source}", at(.path))]
    Io {
        path: Option<PathBuf>,
        source: std::io::Error,
    },
    #[error(transparent)]
    Fs(#[from] FsError),
}

fn at(path: &Option<PathBuf>) -> String {
    path.as_ref()
        .map_or_else(String::new, |p| format!("{}: ", p.display()))
}

impl EncodingError {
    fn with_path(self, p: &Path) -> Self {
        let path = Some(p.to_path_buf());
        match self {
            EncodingError::BadMagic { found, .. } => EncodingError::BadMagic { path, found },
            EncodingError::UnsupportedVersion { version, .. } => {
                EncodingError::UnsupportedVersion { path, version }
            }
            EncodingError::BadHeader { header_len, .. } => {
                EncodingError::BadHeader { path, header_len }
            }
            EncodingError::WrongLength {
                len,
                count,
                expected,
                ..
            } => EncodingError::WrongLength {
                path,
                len,
                count,
                expected,
            },
            EncodingError::Invalid { source, .. } => EncodingError::Invalid { path, source },
            EncodingError::Io { source, .. } => EncodingError::Io { path, source },
            other => other,
        }
    }
}

/// Encodes a pair (see the module docs for the layout).
pub fn encode_pair_matches(pair: &PairMatches) -> Result<Vec<u8>, TracksError> {
    pair.check()?;
    let n = pair.len();
    let mut out = Vec::with_capacity(HEADER_LEN + RECORD_LEN * n);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(HEADER_LEN as u16).to_le_bytes());
    for v in [
        pair.image_id1,
        pair.image_id2,
        pair.size1[0],
        pair.size1[1],
        pair.size2[0],
        pair.size2[1],
    ] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(n as u64).to_le_bytes());
    for k in 0..n {
        for v in [
            pair.points1[k][0],
            pair.points1[k][1],
            pair.points2[k][0],
            pair.points2[k][1],
            pair.confidence[k],
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    Ok(out)
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(b, at))
}

/// Decodes and checks a pair.
pub fn decode_pair_matches(bytes: &[u8]) -> Result<PairMatches, EncodingError> {
    if bytes.len() < 8 || bytes[..4] != MAGIC {
        return Err(EncodingError::BadMagic {
            path: None,
            found: bytes[..bytes.len().min(4)].to_vec(),
        });
    }
    let version = u16_at(bytes, 4);
    if version != VERSION {
        return Err(EncodingError::UnsupportedVersion {
            path: None,
            version,
        });
    }
    let header_len = u16_at(bytes, 6);
    if usize::from(header_len) != HEADER_LEN {
        return Err(EncodingError::BadHeader {
            path: None,
            header_len,
        });
    }
    if bytes.len() < HEADER_LEN {
        return Err(EncodingError::WrongLength {
            path: None,
            len: bytes.len(),
            count: 0,
            expected: format!("at least {HEADER_LEN}"),
        });
    }
    let count = u64::from_le_bytes(bytes[32..40].try_into().unwrap_or([0; 8]));
    let body = bytes.len() - HEADER_LEN;
    let expected = usize::try_from(count)
        .ok()
        .and_then(|n| n.checked_mul(RECORD_LEN))
        .and_then(|b| b.checked_add(HEADER_LEN));
    if expected != Some(bytes.len()) {
        return Err(EncodingError::WrongLength {
            path: None,
            len: bytes.len(),
            count,
            expected: expected
                .map_or_else(|| "more than addressable".to_string(), |e| e.to_string()),
        });
    }
    // From here count == body / RECORD_LEN, bounded by the bytes present.
    let n = body / RECORD_LEN;
    let mut pair = PairMatches {
        image_id1: u32_at(bytes, 8),
        image_id2: u32_at(bytes, 12),
        size1: [u32_at(bytes, 16), u32_at(bytes, 20)],
        size2: [u32_at(bytes, 24), u32_at(bytes, 28)],
        points1: Vec::with_capacity(n),
        points2: Vec::with_capacity(n),
        confidence: Vec::with_capacity(n),
    };
    for record in bytes[HEADER_LEN..].chunks_exact(RECORD_LEN) {
        pair.points1.push([f32_at(record, 0), f32_at(record, 4)]);
        pair.points2.push([f32_at(record, 8), f32_at(record, 12)]);
        pair.confidence.push(f32_at(record, 16));
    }
    pair.check()
        .map_err(|source| EncodingError::Invalid { path: None, source })?;
    Ok(pair)
}

/// Writes a pair file atomically (temporary file renamed into place); an existing
/// file is replaced only with `overwrite`.
pub fn write_pair_file(
    path: &Path,
    pair: &PairMatches,
    overwrite: bool,
) -> Result<(), EncodingError> {
    let bytes = encode_pair_matches(pair).map_err(|source| EncodingError::Invalid {
        path: Some(path.to_path_buf()),
        source,
    })?;
    write_file_atomically(path, overwrite, |w| {
        w.write_all(&bytes).map_err(|source| EncodingError::Io {
            path: Some(path.to_path_buf()),
            source,
        })
    })
}

/// Reads and checks a pair file.
pub fn read_pair_file(path: &Path) -> Result<PairMatches, EncodingError> {
    let bytes = std::fs::read(path).map_err(|source| EncodingError::Io {
        path: Some(path.to_path_buf()),
        source,
    })?;
    decode_pair_matches(&bytes).map_err(|e| e.with_path(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PairMatches {
        PairMatches {
            image_id1: 7,
            image_id2: 3,
            size1: [1440, 960],
            size2: [1000, 1500],
            points1: vec![[0.5, 0.5], [1439.9, 12.25]],
            points2: vec![[999.0, 1500.0], [3.0, 4.0]],
            confidence: vec![0.25, 1.0],
        }
    }

    #[test]
    fn round_trip_and_layout() {
        let p = sample();
        let bytes = encode_pair_matches(&p).unwrap();
        assert_eq!(bytes.len(), HEADER_LEN + 2 * RECORD_LEN);
        assert_eq!(&bytes[..4], b"TPPM");
        assert_eq!(u32_at(&bytes, 8), 7);
        assert_eq!(f32_at(&bytes, HEADER_LEN + 20 + 4), 12.25);
        assert_eq!(decode_pair_matches(&bytes).unwrap(), p);
    }

    #[test]
    fn corrupt_input_is_an_error_not_an_allocation() {
        let bytes = encode_pair_matches(&sample()).unwrap();
        // Truncated.
        assert!(matches!(
            decode_pair_matches(&bytes[..bytes.len() - 1]),
            Err(EncodingError::WrongLength { count: 2, .. })
        ));
        // A huge count with a short body.
        let mut huge = bytes.clone();
        huge[32..40].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(matches!(
            decode_pair_matches(&huge),
            Err(EncodingError::WrongLength { .. })
        ));
        let mut v = bytes.clone();
        v[4] = 9;
        assert!(matches!(
            decode_pair_matches(&v),
            Err(EncodingError::UnsupportedVersion { version: 9, .. })
        ));
        assert!(matches!(
            decode_pair_matches(b"PNG\x89...."),
            Err(EncodingError::BadMagic { .. })
        ));
        // A NaN confidence is caught by the check.
        let mut nan = bytes.clone();
        nan[HEADER_LEN + 16..HEADER_LEN + 20].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(
            decode_pair_matches(&nan),
            Err(EncodingError::Invalid { .. })
        ));
    }

    #[test]
    fn files_are_written_atomically_and_named_in_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("3_7.tppm");
        write_pair_file(&path, &sample(), false).unwrap();
        assert!(write_pair_file(&path, &sample(), false).is_err());
        write_pair_file(&path, &sample(), true).unwrap();
        assert_eq!(read_pair_file(&path).unwrap(), sample());
        std::fs::write(&path, b"TPPM\x01\x00\x28\x00").unwrap();
        let e = read_pair_file(&path).unwrap_err();
        assert!(e.to_string().contains("3_7.tppm"), "{e}");
    }
}
