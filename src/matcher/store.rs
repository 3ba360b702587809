//! The match store: what COLMAP's database has no place for, kept beside it
//! (`<database_path>.tiepoint/`, or `--cache_path`).
//!
//! Layout:
//! - `features/<hash>.feat`: one feature map (raw 1/8 descriptors and the geometry
//!   that maps its grid back to the original image) per image, size and orientation.
//!   The key is the image's name, byte length and modification time, the network size,
//!   the orientation and a hash of the weights file; it is written into the file and
//!   compared on load, so a changed image, size or weights file is a miss, never a
//!   wrong hit.
//! - `pairs/<hash>.pair`: one pair's raw sub-pixel matches in original-image COLMAP
//!   pixels with their `P_f` (the encoding of `tracks::encoding`), keyed by both image
//!   names and the matching settings; `pairs/<hash>.json` beside it says which
//!   orientation was chosen and the orientation scores.
//!
//! Every file is written to a temporary file in the same folder and renamed into place,
//! so a killed run leaves only complete files; the `.json` is written before the
//! `.pair`, which marks the pair done. A pair done is not recomputed unless the caller
//! asks to overwrite. Integers and floats are little-endian.
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use thiserror::Error;

use crate::matcher::features::{FeatureCache, ImageFeatures, ImageSource};
use crate::matcher::network::xfeat::CELL;
use crate::matcher::rotation::Rotation;
use crate::util::fs::{write_bytes_atomically, FsError};
use crate::util::hash::fnv1a64;

const FEATURE_MAGIC: &[u8; 8] = b"TPFEAT01";
/// Bumped whenever the meaning of a stored feature or pair changes.
pub const STORE_VERSION: u32 = 1;

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("match store {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("match store {}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error(transparent)]
    Fs(#[from] FsError),
}

/// The match store rooted at one folder.
#[derive(Debug, Clone)]
pub struct MatchStore {
    root: PathBuf,
    weights_hash: u64,
}

impl MatchStore {
    /// The default root for a database: `<database_path>.tiepoint`.
    pub fn default_root(database_path: &Path) -> PathBuf {
        let mut s = database_path.as_os_str().to_owned();
        s.push(".tiepoint");
        PathBuf::from(s)
    }

    /// Opens (creating the folders) the store at `root` for weights of `weights_hash`.
    pub fn open(root: &Path, weights_hash: u64) -> Result<MatchStore, StoreError> {
        for sub in ["features", "pairs"] {
            let dir = root.join(sub);
            std::fs::create_dir_all(&dir).map_err(|source| StoreError::Io { path: dir, source })?;
        }
        Ok(MatchStore {
            root: root.to_path_buf(),
            weights_hash,
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    fn feature_key(
        &self,
        image: &ImageSource,
        image_size: u32,
        upscale: u32,
        k: u8,
    ) -> Option<String> {
        let meta = std::fs::metadata(&image.path).ok()?;
        let mtime = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        // Unmagnified maps keep the names they had before the scale search.
        let magnified = if upscale == 1 {
            String::new()
        } else {
            format!("\0x{upscale}")
        };
        Some(format!(
            "v{STORE_VERSION}\0{}\0{}\0{mtime}\0{image_size}\0{k}\0{:016x}{magnified}",
            image.name,
            meta.len(),
            self.weights_hash
        ))
    }

    fn feature_path(&self, key: &str) -> PathBuf {
        self.root
            .join("features")
            .join(format!("{:016x}.feat", fnv1a64(key.as_bytes())))
    }

    /// The path of a pair's matches for `settings` (any string that changes with the
    /// matching options).
    pub fn pair_path(&self, name1: &str, name2: &str, settings: &str) -> PathBuf {
        let key = format!(
            "v{STORE_VERSION}\0{name1}\0{name2}\0{settings}\0{:016x}",
            self.weights_hash
        );
        self.root
            .join("pairs")
            .join(format!("{:016x}.pair", fnv1a64(key.as_bytes())))
    }

    /// The `.json` beside a pair file.
    pub fn pair_info_path(pair_path: &Path) -> PathBuf {
        pair_path.with_extension("json")
    }
}

fn encode_features(key: &str, f: &ImageFeatures) -> Vec<u8> {
    let mut out = Vec::with_capacity(64 + key.len() + f.desc.len() * 4);
    out.extend_from_slice(FEATURE_MAGIC);
    out.extend_from_slice(&(key.len() as u32).to_le_bytes());
    out.extend_from_slice(key.as_bytes());
    for v in [
        f.original[0],
        f.original[1],
        f.rotation.base[0],
        f.rotation.base[1],
        f.rotation.canvas[0],
        f.rotation.canvas[1],
        u32::from(f.rotation.k),
        f.w8 as u32,
        f.h8 as u32,
    ] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for v in &f.desc {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn decode_features(key: &str, bytes: &[u8]) -> Option<ImageFeatures> {
    let rest = bytes.strip_prefix(FEATURE_MAGIC.as_slice())?;
    let u32_at = |b: &[u8], i: usize| -> Option<u32> {
        Some(u32::from_le_bytes(b.get(i..i + 4)?.try_into().ok()?))
    };
    let key_len = u32_at(rest, 0)? as usize;
    let stored_key = rest.get(4..4 + key_len)?;
    if stored_key != key.as_bytes() {
        return None;
    }
    let rest = &rest[4 + key_len..];
    let mut v = [0u32; 9];
    for (i, slot) in v.iter_mut().enumerate() {
        *slot = u32_at(rest, 4 * i)?;
    }
    let [ow, oh, bw, bh, cw, ch, k, w8, h8] = v;
    let k = u8::try_from(k).ok()?;
    let rotation = Rotation::new(k, bw, bh);
    if rotation.canvas != [cw, ch]
        || cw / CELL as u32 != w8
        || ch / CELL as u32 != h8
        || ow == 0
        || oh == 0
    {
        return None;
    }
    let data = &rest[36..];
    let n = (w8 as usize) * (h8 as usize) * crate::matcher::network::DESC_DIM;
    if data.len() != n * 4 {
        return None;
    }
    let desc: Vec<f32> = data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if desc.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(ImageFeatures {
        original: [ow, oh],
        rotation,
        w8: w8 as usize,
        h8: h8 as usize,
        desc,
    })
}

impl FeatureCache for MatchStore {
    fn load(
        &self,
        image: &ImageSource,
        image_size: u32,
        upscale: u32,
        k: u8,
    ) -> Option<ImageFeatures> {
        let key = self.feature_key(image, image_size, upscale, k)?;
        let bytes = std::fs::read(self.feature_path(&key)).ok()?;
        decode_features(&key, &bytes)
    }

    fn save(
        &self,
        image: &ImageSource,
        image_size: u32,
        upscale: u32,
        k: u8,
        features: &ImageFeatures,
    ) -> Result<(), String> {
        let Some(key) = self.feature_key(image, image_size, upscale, k) else {
            return Err(format!("cannot stat {}", image.path.display()));
        };
        write_bytes_atomically(&self.feature_path(&key), &encode_features(&key, features))
            .map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_round_trip_and_stale_keys_miss() {
        let dir = tempfile::tempdir().unwrap();
        let image_path = dir.path().join("a.png");
        std::fs::write(&image_path, b"not really an image").unwrap();
        let image = ImageSource {
            name: "a.png".into(),
            path: image_path.clone(),
        };
        let store = MatchStore::open(&dir.path().join("db.db.tiepoint"), 7).unwrap();
        let f = ImageFeatures {
            original: [100, 50],
            rotation: Rotation::new(2, 64, 32),
            w8: 4,
            h8: 8,
            desc: (0..4 * 8 * 64).map(|i| i as f32 * 0.5 - 3.0).collect(),
        };
        assert!(store.load(&image, 64, 1, 2).is_none());
        store.save(&image, 64, 1, 2, &f).unwrap();
        assert_eq!(store.load(&image, 64, 1, 2).unwrap(), f);
        // Another size, orientation or weights file: a miss.
        assert!(store.load(&image, 128, 1, 2).is_none());
        assert!(store.load(&image, 64, 1, 3).is_none());
        // A magnified map is a map of its own.
        assert!(store.load(&image, 64, 2, 2).is_none());
        let other = MatchStore::open(store.root(), 8).unwrap();
        assert!(other.load(&image, 64, 1, 2).is_none());
        // A changed image (new length): a miss.
        std::fs::write(&image_path, b"a different, longer content").unwrap();
        assert!(store.load(&image, 64, 1, 2).is_none());
        // No temporary files left behind.
        let leftovers: Vec<_> = std::fs::read_dir(store.root().join("features"))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|n| !n.ends_with(".feat"))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
    }

    #[test]
    fn truncated_feature_files_are_misses() {
        let f = ImageFeatures {
            original: [10, 10],
            rotation: Rotation::new(0, 32, 32),
            w8: 4,
            h8: 4,
            desc: vec![1.0; 4 * 4 * 64],
        };
        let bytes = encode_features("k", &f);
        assert_eq!(decode_features("k", &bytes).unwrap(), f);
        assert!(decode_features("k", &bytes[..bytes.len() - 4]).is_none());
        assert!(decode_features("other", &bytes).is_none());
        assert!(decode_features("k", &bytes[..10]).is_none());
    }
}
