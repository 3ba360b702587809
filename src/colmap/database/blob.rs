//! Encoding and checked decoding of COLMAP's blobs (little-endian, row-major).
//!
//! Decoding never trusts `rows`/`cols`: the element count is computed with checked
//! arithmetic and compared with the blob's length before anything is allocated, and
//! the allocation is sized from the blob SQLite already holds in memory.
use rusqlite::types::ValueRef;

/// Why a stored blob cannot be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum BlobError {
    NotABlob(&'static str),
    NegativeShape {
        rows: i64,
        cols: i64,
    },
    SizeMismatch {
        rows: i64,
        cols: i64,
        elem: usize,
        bytes: usize,
    },
    FixedSizeMismatch {
        want: usize,
        bytes: usize,
    },
}

impl std::fmt::Display for BlobError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BlobError::NotABlob(kind) => write!(f, "data is {kind}, not a blob"),
            BlobError::NegativeShape { rows, cols } => {
                write!(f, "negative shape rows={rows} cols={cols}")
            }
            BlobError::SizeMismatch {
                rows,
                cols,
                elem,
                bytes,
            } => write!(
                f,
                "rows={rows} × cols={cols} × {elem} bytes does not match the blob's {bytes} bytes"
            ),
            BlobError::FixedSizeMismatch { want, bytes } => {
                write!(f, "blob has {bytes} bytes, expected {want} (or none)")
            }
        }
    }
}

/// The bytes of a blob column; NULL gives `None`. A text value is an error.
pub(crate) fn blob_or_null<'a>(value: ValueRef<'a>) -> Result<Option<&'a [u8]>, BlobError> {
    match value {
        ValueRef::Null => Ok(None),
        ValueRef::Blob(b) => Ok(Some(b)),
        ValueRef::Text(_) => Err(BlobError::NotABlob("text")),
        ValueRef::Integer(_) => Err(BlobError::NotABlob("an integer")),
        ValueRef::Real(_) => Err(BlobError::NotABlob("a real")),
    }
}

/// Checks `rows × cols × elem == bytes.len()` (NULL counts as zero bytes) and returns
/// the shape as usize.
pub(crate) fn check_shape(
    rows: i64,
    cols: i64,
    elem: usize,
    bytes: Option<&[u8]>,
) -> Result<(usize, usize), BlobError> {
    let len = bytes.map_or(0, |b| b.len());
    let (Ok(r), Ok(c)) = (usize::try_from(rows), usize::try_from(cols)) else {
        return Err(BlobError::NegativeShape { rows, cols });
    };
    let want = r.checked_mul(c).and_then(|n| n.checked_mul(elem));
    if want != Some(len) {
        return Err(BlobError::SizeMismatch {
            rows,
            cols,
            elem,
            bytes: len,
        });
    }
    Ok((r, c))
}

pub(crate) fn decode_f32(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

pub(crate) fn decode_u32(bytes: &[u8]) -> Vec<u32> {
    bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

pub(crate) fn decode_f64(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect()
}

/// A fixed-size f64 blob (F/E/H: 9, qvec: 4, tvec: 3). NULL or empty gives `None`.
pub(crate) fn decode_fixed_f64<const N: usize>(
    bytes: Option<&[u8]>,
) -> Result<Option<[f64; N]>, BlobError> {
    match bytes {
        None => Ok(None),
        Some([]) => Ok(None),
        Some(b) if b.len() == 8 * N => {
            let mut out = [0.0; N];
            for (o, v) in out.iter_mut().zip(decode_f64(b)) {
                *o = v;
            }
            Ok(Some(out))
        }
        Some(b) => Err(BlobError::FixedSizeMismatch {
            want: 8 * N,
            bytes: b.len(),
        }),
    }
}

pub(crate) fn encode_f32(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

pub(crate) fn encode_f64(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

pub(crate) fn encode_matches(matches: &[[u32; 2]]) -> Vec<u8> {
    matches
        .iter()
        .flat_map(|m| {
            let mut b = [0u8; 8];
            b[..4].copy_from_slice(&m[0].to_le_bytes());
            b[4..].copy_from_slice(&m[1].to_le_bytes());
            b
        })
        .collect()
}

/// A blob for binding: COLMAP binds an empty matrix as NULL (its data pointer is
/// null), so tiepoint writes NULL for zero rows as well.
pub(crate) fn null_if_empty(bytes: Vec<u8>) -> Option<Vec<u8>> {
    if bytes.is_empty() {
        None
    } else {
        Some(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shape_checks_reject_lies_without_allocating() {
        assert_eq!(check_shape(2, 2, 4, Some(&[0u8; 16])), Ok((2, 2)));
        assert_eq!(check_shape(0, 2, 4, None), Ok((0, 2)));
        assert!(matches!(
            check_shape(i64::MAX, 2, 4, Some(&[0u8; 16])),
            Err(BlobError::SizeMismatch { .. })
        ));
        assert!(matches!(
            check_shape(-1, 2, 4, None),
            Err(BlobError::NegativeShape { .. })
        ));
        assert!(matches!(
            check_shape(3, 2, 4, Some(&[0u8; 16])),
            Err(BlobError::SizeMismatch { .. })
        ));
    }

    #[test]
    fn fixed_blobs() {
        assert_eq!(decode_fixed_f64::<3>(None), Ok(None));
        assert_eq!(decode_fixed_f64::<3>(Some(&[])), Ok(None));
        let b = encode_f64(&[1.0, -2.0, 3.5]);
        assert_eq!(decode_fixed_f64::<3>(Some(&b)), Ok(Some([1.0, -2.0, 3.5])));
        assert!(decode_fixed_f64::<4>(Some(&b)).is_err());
    }
}
