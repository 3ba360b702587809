//! What tiepoint wrote into a database: the keypoints it wrote, by image, so that a
//! later `tiepoint match` may replace them (adding images to a matched database)
//! without `--overwrite`, and refuses to replace anybody else's.
//!
//! Decided:
//! - The ledger is `written.json` in the match store (`<database_path>.tiepoint/`, or
//!   `--cache_path`): per image name, the FNV-1a hashes of keypoint rows tiepoint
//!   wrote (the `f32` values' bytes, little-endian, with the row count). A row is
//!   tiepoint's when its content hashes to one of them; nothing in the COLMAP
//!   database marks it (it receives only standard rows).
//! - Order around the one database transaction: before it, the new rows' hashes are
//!   *added* ([`Ledger::record_pending`]); after its commit, each image keeps only the
//!   hash of what is now in the database ([`Ledger::record_committed`]). A crash
//!   between the two leaves both the old and the new rows recognised, whichever the
//!   database holds.
//! - Pairs need no entry: matches and geometries index keypoints, so replacing an
//!   image's keypoints is safe exactly when those keypoints were tiepoint's (the
//!   writer then also clears stale pairs that reference them).
//! - The check runs twice: on the images found in the folder before anything is
//!   added to the database ([`Ledger::check_names`]), and on the rows about to be
//!   written just before the write ([`Ledger::before_write`]), outside the write's
//!   transaction (assumed: no other program writes keypoints into the same images
//!   while tiepoint matches).
//! - Assumed: whoever edits tiepoint's keypoints by hand changes their content, which
//!   then no longer hashes to the ledger's entry and is refused like a foreign row.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::colmap::database::{Database, DatabaseError};
use crate::util::fs::{write_bytes_atomically, FsError};
use crate::util::hash::fnv1a64;

/// The ledger file's name inside the match store.
pub const LEDGER_FILE: &str = "written.json";

#[derive(Debug, Error)]
pub enum LedgerError {
    #[error("ledger {}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error(
        "database {}: {} already {} keypoints that tiepoint did not write (COLMAP's \
         feature extractor, another tool, or edited since); replacing them would break \
         the matches that use them. Pass --overwrite to replace them, or match into a \
         new database",
        path.display(),
        name_list(images),
        if images.len() == 1 { "has" } else { "have" }
    )]
    Foreign { path: PathBuf, images: Vec<String> },
    #[error("match store {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Fs(#[from] FsError),
    #[error(transparent)]
    Database(#[from] DatabaseError),
}

/// Per image name, hashes of keypoint rows tiepoint wrote.
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct Entries {
    keypoints: BTreeMap<String, Vec<u64>>,
}

/// The ledger of one match store.
#[derive(Debug)]
pub struct Ledger {
    path: PathBuf,
    entries: Entries,
}

/// The hash of one image's keypoint rows (COLMAP pixels, any column count).
pub fn keypoints_hash(cols: usize, values: &[f32]) -> u64 {
    let mut bytes = Vec::with_capacity(16 + values.len() * 4);
    bytes.extend_from_slice(&(cols as u64).to_le_bytes());
    bytes.extend_from_slice(&(values.len() as u64).to_le_bytes());
    for v in values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    fnv1a64(&bytes)
}

/// What a database holds that this run would replace.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Existing {
    /// Images whose keypoints tiepoint wrote (replaceable).
    pub own: Vec<String>,
    /// Images whose keypoints tiepoint did not write, or that changed since.
    pub foreign: Vec<String>,
}

impl Ledger {
    /// Reads the ledger of the store at `store_root` (empty when absent).
    pub fn open(store_root: &Path) -> Result<Ledger, LedgerError> {
        let path = store_root.join(LEDGER_FILE);
        let entries = match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).map_err(|e| LedgerError::Invalid {
                path: path.clone(),
                message: e.to_string(),
            })?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Entries::default(),
            Err(source) => {
                return Err(LedgerError::Io {
                    path: path.clone(),
                    source,
                })
            }
        };
        Ok(Ledger { path, entries })
    }

    /// Sorts the images of `images` (id, name) that already have keypoints in `db`
    /// into tiepoint's own and foreign ones.
    pub fn classify(
        &self,
        db: &Database,
        images: &[(u32, String)],
    ) -> Result<Existing, LedgerError> {
        let mut out = Existing::default();
        for (image_id, name) in images {
            let Some(kp) = db.keypoints(*image_id)? else {
                continue;
            };
            if kp.rows() == 0 {
                continue;
            }
            let hash = keypoints_hash(kp.cols(), kp.data());
            let known = self
                .entries
                .keypoints
                .get(name)
                .is_some_and(|hashes| hashes.contains(&hash));
            if known {
                out.own.push(name.clone());
            } else {
                out.foreign.push(name.clone());
            }
        }
        Ok(out)
    }

    /// Adds the hashes of keypoints about to be written (two-column rows), keeping
    /// the ones already recorded; saved at once.
    pub fn record_pending(
        &mut self,
        keypoints: &[(String, &[[f32; 2]])],
    ) -> Result<(), LedgerError> {
        for (name, points) in keypoints {
            let hash = keypoints_hash(2, &flat(points));
            let hashes = self.entries.keypoints.entry(name.clone()).or_default();
            if !hashes.contains(&hash) {
                hashes.push(hash);
            }
        }
        self.save()
    }

    /// After the commit: each image written keeps only the hash of its new rows.
    pub fn record_committed(
        &mut self,
        keypoints: &[(String, &[[f32; 2]])],
    ) -> Result<(), LedgerError> {
        for (name, points) in keypoints {
            self.entries
                .keypoints
                .insert(name.clone(), vec![keypoints_hash(2, &flat(points))]);
        }
        self.save()
    }

    /// Fails with [`LedgerError::Foreign`] (unless `overwrite`) when an image of
    /// `names` is in `db` with keypoints tiepoint did not write: checked before
    /// anything is added to the database, so that such a run changes nothing.
    pub fn check_names(
        &self,
        db: &Database,
        names: &[String],
        overwrite: bool,
    ) -> Result<(), LedgerError> {
        if overwrite {
            return Ok(());
        }
        let mut images = Vec::new();
        for name in names {
            if let Some(image) = db.image_by_name(name)? {
                images.push((image.image_id, name.clone()));
            }
        }
        let existing = self.classify(db, &images)?;
        if existing.foreign.is_empty() {
            Ok(())
        } else {
            Err(LedgerError::Foreign {
                path: db.path().to_path_buf(),
                images: existing.foreign,
            })
        }
    }

    /// Before one transaction writes `keypoints` (by image id, names in `names`):
    /// whether existing rows may be replaced. Yes with `overwrite`, or when every
    /// image that already has keypoints has tiepoint's; [`LedgerError::Foreign`] when
    /// some image has keypoints tiepoint did not write. Records the pending rows.
    pub fn before_write(
        &mut self,
        db: &Database,
        names: &BTreeMap<u32, String>,
        keypoints: &BTreeMap<u32, Vec<[f32; 2]>>,
        overwrite: bool,
    ) -> Result<bool, LedgerError> {
        let images: Vec<(u32, String)> = keypoints
            .keys()
            .filter_map(|id| names.get(id).map(|n| (*id, n.clone())))
            .collect();
        let existing = self.classify(db, &images)?;
        if !overwrite && !existing.foreign.is_empty() {
            return Err(LedgerError::Foreign {
                path: db.path().to_path_buf(),
                images: existing.foreign,
            });
        }
        self.record_pending(&named(names, keypoints))?;
        Ok(overwrite || !existing.own.is_empty())
    }

    /// After that transaction committed.
    pub fn after_write(
        &mut self,
        names: &BTreeMap<u32, String>,
        keypoints: &BTreeMap<u32, Vec<[f32; 2]>>,
    ) -> Result<(), LedgerError> {
        self.record_committed(&named(names, keypoints))
    }

    fn save(&self) -> Result<(), LedgerError> {
        let bytes = serde_json::to_vec_pretty(&self.entries).map_err(|e| LedgerError::Invalid {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        write_bytes_atomically(&self.path, &bytes)?;
        Ok(())
    }
}

/// `a.png, b.png and 3 more images`.
fn name_list(names: &[String]) -> String {
    const SHOWN: usize = 5;
    let mut out = names
        .iter()
        .take(SHOWN)
        .map(String::as_str)
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > SHOWN {
        out.push_str(&format!(" and {} more images", names.len() - SHOWN));
    }
    format!("image{} {out}", if names.len() == 1 { "" } else { "s" })
}

fn named<'a>(
    names: &BTreeMap<u32, String>,
    keypoints: &'a BTreeMap<u32, Vec<[f32; 2]>>,
) -> Vec<(String, &'a [[f32; 2]])> {
    keypoints
        .iter()
        .filter_map(|(id, k)| names.get(id).map(|n| (n.clone(), k.as_slice())))
        .collect()
}

fn flat(points: &[[f32; 2]]) -> Vec<f32> {
    points.iter().flat_map(|p| [p[0], p[1]]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::database::{CameraRecord, ImageRecord, Keypoints};
    use crate::colmap::CameraModel;

    #[test]
    fn own_rows_are_recognised_changed_and_foreign_ones_are_not() {
        let dir = tempfile::tempdir().unwrap();
        let mut db = Database::in_memory().unwrap();
        let mut w = db.writer(false).unwrap();
        let cam = w
            .add_camera(&CameraRecord {
                camera_id: 0,
                model: CameraModel::SimplePinhole,
                width: 64,
                height: 48,
                params: vec![60.0, 32.0, 24.0],
                prior_focal_length: false,
            })
            .unwrap();
        let mut ids = Vec::new();
        for name in ["a.png", "b.png", "c.png"] {
            let (id, _) = w
                .add_image(&ImageRecord {
                    image_id: 0,
                    name: name.into(),
                    camera_id: cam,
                    priors: None,
                })
                .unwrap();
            ids.push((id, name.to_string()));
        }
        let ours: Vec<[f32; 2]> = vec![[0.5, 0.5], [10.25, 3.75]];
        let theirs: Vec<[f32; 2]> = vec![[1.5, 2.5]];
        w.write_keypoints(ids[0].0, &Keypoints::from_xy(&ours))
            .unwrap();
        w.write_keypoints(ids[1].0, &Keypoints::from_xy(&theirs))
            .unwrap();
        w.commit().unwrap();

        let mut ledger = Ledger::open(dir.path()).unwrap();
        ledger
            .record_committed(&[("a.png".into(), ours.as_slice())])
            .unwrap();
        let ledger = Ledger::open(dir.path()).unwrap();
        let found = ledger.classify(&db, &ids).unwrap();
        assert_eq!(found.own, vec!["a.png".to_string()]);
        assert_eq!(found.foreign, vec!["b.png".to_string()]);

        // The same name with other content is foreign.
        let mut w = db.writer(true).unwrap();
        w.write_keypoints(ids[0].0, &Keypoints::from_xy(&theirs))
            .unwrap();
        w.commit().unwrap();
        let found = ledger.classify(&db, &ids).unwrap();
        assert_eq!(
            found.foreign,
            vec!["a.png".to_string(), "b.png".to_string()]
        );
        assert!(found.own.is_empty());
    }

    #[test]
    fn pending_keeps_both_until_committed() {
        let dir = tempfile::tempdir().unwrap();
        let (old, new): (Vec<[f32; 2]>, Vec<[f32; 2]>) = (vec![[0.5, 0.5]], vec![[2.5, 0.5]]);
        let mut ledger = Ledger::open(dir.path()).unwrap();
        ledger
            .record_committed(&[("a.png".into(), old.as_slice())])
            .unwrap();
        ledger
            .record_pending(&[("a.png".into(), new.as_slice())])
            .unwrap();
        let hashes = |l: &Ledger| l.entries.keypoints["a.png"].clone();
        let reread = Ledger::open(dir.path()).unwrap();
        assert_eq!(
            hashes(&reread),
            vec![
                keypoints_hash(2, &[0.5, 0.5]),
                keypoints_hash(2, &[2.5, 0.5])
            ]
        );
        ledger
            .record_committed(&[("a.png".into(), new.as_slice())])
            .unwrap();
        let reread = Ledger::open(dir.path()).unwrap();
        assert_eq!(hashes(&reread), vec![keypoints_hash(2, &[2.5, 0.5])]);
    }
}
