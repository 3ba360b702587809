//! Pruning a database against a model: a copy of a COLMAP database without the
//! verified pairs that a model contradicts ([`super::pair_check`]), for a second
//! `colmap mapper` run.
//!
//! Decided:
//! - The input database and model are only read. The copy is written with SQLite's
//!   `VACUUM INTO` (so a database in WAL mode is copied whole) to a temporary file
//!   beside the output, then the contradicted pairs' `two_view_geometries` rows are
//!   deleted in one transaction (their raw `matches` rows stay), then the file is
//!   renamed into place. An existing output file is refused unless `overwrite`.
//! - Re-verification (`reverify_max_error_px`): a pair whose two images are in one
//!   model and whose verified matches are contradicted or missing gets, in the same
//!   transaction, its raw matches within that distance of the model's epipolar lines
//!   as verified matches instead, when at least `reverify_min_matches` are
//!   ([`super::pair_check::model_consistent_matches`]).
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::colmap::database::{
    Database, DatabaseError, FeatureMatch, Keypoints, OpenOptions, TwoViewGeometry,
};
use crate::colmap::model::{read_model, ModelError};
use crate::colmap::Reconstruction;

use super::inputs::same_path;
use super::pair_check::{check_pairs, model_consistent_matches, PairCheck, PairCheckError};

/// Options of [`prune`]; the defaults are the CLI's.
#[derive(Debug, Clone, PartialEq)]
pub struct PruneOptions {
    /// COLMAP database to read (never modified).
    pub database_path: PathBuf,
    /// A model folder, or a folder of model folders ([`model_folders`]).
    pub input_path: PathBuf,
    /// Database file to write.
    pub output_path: PathBuf,
    /// Largest median epipolar distance (pixels) of a pair that is kept. CLI default 4.
    pub max_error_px: f64,
    /// Re-verify on the model within this distance (pixels); off when `None`.
    pub reverify_max_error_px: Option<f64>,
    /// Fewest raw matches a re-verified pair must keep (else it has none).
    pub reverify_min_matches: usize,
    /// Replace an existing output file.
    pub overwrite: bool,
}

impl PruneOptions {
    /// Checks the options and the files they name (as COLMAP's `Options::Check`).
    pub fn check(&self) -> Result<(), PruneError> {
        if !(self.max_error_px > 0.0) {
            return Err(PruneError::InvalidOption {
                name: "max_error",
                value: self.max_error_px,
            });
        }
        if let Some(value) = self.reverify_max_error_px {
            if !(value > 0.0) {
                return Err(PruneError::InvalidOption {
                    name: "reverify_max_error",
                    value,
                });
            }
        }
        if !self.database_path.is_file() {
            return Err(PruneError::NoDatabase {
                path: self.database_path.clone(),
            });
        }
        if self.output_path.exists() {
            if !self.overwrite {
                return Err(PruneError::OutputExists {
                    path: self.output_path.clone(),
                });
            }
            if same_path(&self.output_path, &self.database_path) {
                return Err(PruneError::OutputIsInput {
                    path: self.output_path.clone(),
                });
            }
        }
        Ok(())
    }
}

/// A pair given new verified matches by re-verification.
#[derive(Debug, Clone, PartialEq)]
pub struct Reverified {
    pub image_id1: u32,
    pub image_id2: u32,
    pub num_raw: usize,
    pub geometry: TwoViewGeometry,
}

/// What one run did.
#[derive(Debug, Clone, PartialEq)]
pub struct PruneReport {
    pub models: usize,
    pub checked: usize,
    pub dropped: Vec<PairCheck>,
    pub reverified: Vec<Reverified>,
    /// The database's image names by id.
    pub names: BTreeMap<u32, String>,
}

/// Reading the models of a folder.
#[derive(Debug, thiserror::Error)]
pub enum ModelsError {
    #[error("model folder {} does not exist", path.display())]
    NoFolder { path: PathBuf },
    #[error("{}: no model (cameras.bin or cameras.txt) in the folder or its sub-folders", path.display())]
    NoModel { path: PathBuf },
    #[error("reading model {}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: ModelError,
    },
}

/// What can go wrong pruning; each variant names the file, model or image.
#[derive(Debug, thiserror::Error)]
pub enum PruneError {
    #[error("--{name} must be a positive number of pixels, got {value}")]
    InvalidOption { name: &'static str, value: f64 },
    #[error("database {} does not exist", path.display())]
    NoDatabase { path: PathBuf },
    #[error("{} exists; pass --overwrite to replace it", path.display())]
    OutputExists { path: PathBuf },
    #[error("--output_path {} is the input database; write the copy elsewhere", path.display())]
    OutputIsInput { path: PathBuf },
    #[error(transparent)]
    Models(#[from] ModelsError),
    #[error(transparent)]
    Open(DatabaseError),
    #[error("reading {what} of {}", path.display())]
    Read {
        what: String,
        path: PathBuf,
        #[source]
        source: DatabaseError,
    },
    #[error("model {}: image {image_id} ({name}) is not image {image_id} of database {}", model.display(), database.display())]
    ForeignImage {
        model: PathBuf,
        image_id: u32,
        name: String,
        database: PathBuf,
    },
    #[error("checking pairs against model {}", model.display())]
    Check {
        model: PathBuf,
        #[source]
        source: PairCheckError,
    },
    #[error("re-verifying pairs on model {}", model.display())]
    Reverify {
        model: PathBuf,
        #[source]
        source: PairCheckError,
    },
    #[error("creating a temporary file in {}", dir.display())]
    TempFile {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("copying {} to {}", from.display(), to.display())]
    Copy {
        from: PathBuf,
        to: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("opening the copy {}", path.display())]
    OpenCopy {
        path: PathBuf,
        #[source]
        source: DatabaseError,
    },
    #[error("pruning the copy {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("writing {}", path.display())]
    Persist {
        path: PathBuf,
        #[source]
        source: tempfile::PathPersistError,
    },
}

fn is_model(dir: &Path) -> bool {
    ["cameras.bin", "cameras.txt"]
        .iter()
        .any(|f| dir.join(f).is_file())
}

/// The model folders at `path`: the folder itself when it holds a model, else its
/// sub-folders that do (sorted); empty when there are none or `path` is no folder.
pub fn model_folders(path: &Path) -> Vec<PathBuf> {
    if is_model(path) {
        return vec![path.to_path_buf()];
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(path)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.is_dir() && is_model(p))
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    dirs
}

/// The models at `path` ([`model_folders`]), read.
pub fn read_models(path: &Path) -> Result<Vec<(PathBuf, Reconstruction)>, ModelsError> {
    if !path.is_dir() {
        return Err(ModelsError::NoFolder {
            path: path.to_path_buf(),
        });
    }
    let dirs = model_folders(path);
    if dirs.is_empty() {
        return Err(ModelsError::NoModel {
            path: path.to_path_buf(),
        });
    }
    dirs.into_iter()
        .map(|d| match read_model(&d) {
            Ok(rec) => Ok((d, rec)),
            Err(source) => Err(ModelsError::Read { path: d, source }),
        })
        .collect()
}

/// What the checks read of the input database.
struct Inputs {
    names: BTreeMap<u32, String>,
    geometries: Vec<((u32, u32), TwoViewGeometry)>,
    registered: BTreeSet<u32>,
    keypoints: BTreeMap<u32, Keypoints>,
}

/// Checks the database's pairs against the models and writes the pruned copy (see
/// the module docs). Calls [`PruneOptions::check`] first.
pub fn prune(options: &PruneOptions) -> Result<PruneReport, PruneError> {
    options.check()?;
    let models = read_models(&options.input_path)?;
    let input = Database::open_read_only(&options.database_path).map_err(PruneError::Open)?;
    let inputs = read_inputs(options, &input, &models)?;
    let mut checked = 0;
    let mut dropped = Vec::new();
    for (dir, rec) in &models {
        let checks = check_pairs(rec, &inputs.geometries, &inputs.keypoints).map_err(|source| {
            PruneError::Check {
                model: dir.clone(),
                source,
            }
        })?;
        checked += checks.len();
        dropped.extend(
            checks
                .into_iter()
                .filter(|c| !(c.median_error_px <= options.max_error_px)),
        );
    }
    dropped.sort_by_key(|c| (c.image_id1, c.image_id2));
    dropped.dedup_by_key(|c| (c.image_id1, c.image_id2));
    let reverified = match options.reverify_max_error_px {
        Some(max_error) => reverify(options, &input, &models, &inputs, &dropped, max_error)?,
        None => Vec::new(),
    };
    write_copy(options, input, &dropped, &reverified)?;
    Ok(PruneReport {
        models: models.len(),
        checked,
        dropped,
        reverified,
        names: inputs.names,
    })
}

/// Reads the image names (checking every model image against them), the verified
/// pairs and the registered images' keypoints.
fn read_inputs(
    options: &PruneOptions,
    input: &Database,
    models: &[(PathBuf, Reconstruction)],
) -> Result<Inputs, PruneError> {
    let db_path = &options.database_path;
    let read = |what: String| {
        move |source| PruneError::Read {
            what,
            path: db_path.clone(),
            source,
        }
    };
    let names: BTreeMap<u32, String> = input
        .images()
        .map_err(read("images".into()))?
        .into_iter()
        .map(|r| (r.image_id, r.name))
        .collect();
    for (dir, rec) in models {
        for im in rec.images.values() {
            if names.get(&im.image_id) != Some(&im.name) {
                return Err(PruneError::ForeignImage {
                    model: dir.clone(),
                    image_id: im.image_id,
                    name: im.name.clone(),
                    database: db_path.clone(),
                });
            }
        }
    }
    let geometries = input
        .all_two_view_geometries()
        .map_err(read("two_view_geometries".into()))?;
    // Only registered images' keypoints are looked at.
    let registered: BTreeSet<u32> = models
        .iter()
        .flat_map(|(_, rec)| rec.images.keys().copied())
        .collect();
    let mut keypoints = BTreeMap::new();
    for &id in &registered {
        if let Some(k) = input
            .keypoints(id)
            .map_err(read(format!("keypoints of image {id}")))?
        {
            keypoints.insert(id, k);
        }
    }
    Ok(Inputs {
        names,
        geometries,
        registered,
        keypoints,
    })
}

/// The pairs of two registered images, verified matches contradicted (in `dropped`)
/// or missing, that get their raw matches near the model's epipolar lines.
fn reverify(
    options: &PruneOptions,
    input: &Database,
    models: &[(PathBuf, Reconstruction)],
    inputs: &Inputs,
    dropped: &[PairCheck],
    max_error: f64,
) -> Result<Vec<Reverified>, PruneError> {
    let dropped_pairs: BTreeSet<(u32, u32)> =
        dropped.iter().map(|c| (c.image_id1, c.image_id2)).collect();
    let verified: BTreeSet<(u32, u32)> = inputs
        .geometries
        .iter()
        .filter(|(pair, g)| !g.inlier_matches.is_empty() && !dropped_pairs.contains(pair))
        .map(|(pair, _)| *pair)
        .collect();
    let raw: Vec<((u32, u32), Vec<FeatureMatch>)> =
        input.all_matches().map_err(|source| PruneError::Read {
            what: "matches".into(),
            path: options.database_path.clone(),
            source,
        })?;
    let registered = &inputs.registered;
    let mut reverified = Vec::new();
    for ((a, b), matches) in raw {
        if verified.contains(&(a, b)) || !registered.contains(&a) || !registered.contains(&b) {
            continue;
        }
        let Some((dir, rec)) = models
            .iter()
            .find(|(_, rec)| rec.images.contains_key(&a) && rec.images.contains_key(&b))
        else {
            continue;
        };
        let geometry = model_consistent_matches(rec, a, b, &matches, &inputs.keypoints, max_error)
            .map_err(|source| PruneError::Reverify {
                model: dir.clone(),
                source,
            })?;
        if let Some(geometry) = geometry {
            if geometry.inlier_matches.len() >= options.reverify_min_matches {
                reverified.push(Reverified {
                    image_id1: a,
                    image_id2: b,
                    num_raw: matches.len(),
                    geometry,
                });
            }
        }
    }
    Ok(reverified)
}

/// Copies `input` whole (WAL included) to a temporary file beside the output, removes
/// the dropped pairs' geometry and writes the re-verified ones, then renames it.
fn write_copy(
    options: &PruneOptions,
    input: Database,
    dropped: &[PairCheck],
    reverified: &[Reverified],
) -> Result<(), PruneError> {
    let parent = options
        .output_path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = tempfile::Builder::new()
        .prefix(".tiepoint_prune")
        .suffix(".db")
        .tempfile_in(parent)
        .map_err(|source| PruneError::TempFile {
            dir: parent.to_path_buf(),
            source,
        })?
        .into_temp_path();
    std::fs::remove_file(&tmp).ok();
    input.copy_to(&tmp).map_err(|source| PruneError::Copy {
        from: options.database_path.clone(),
        to: tmp.to_path_buf(),
        source,
    })?;
    drop(input);
    {
        let mut out = Database::open_with(&tmp, &OpenOptions::default()).map_err(|source| {
            PruneError::OpenCopy {
                path: tmp.to_path_buf(),
                source,
            }
        })?;
        let written = (|| -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
            // Rolled back on drop unless committed.
            let mut writer = out.writer(true)?;
            let pairs: Vec<(u32, u32)> =
                dropped.iter().map(|c| (c.image_id1, c.image_id2)).collect();
            writer.delete_two_view_geometries(&pairs)?;
            for r in reverified {
                writer.write_two_view_geometry(r.image_id1, r.image_id2, &r.geometry)?;
            }
            writer.commit()?;
            Ok(())
        })();
        written.map_err(|source| PruneError::Write {
            path: tmp.to_path_buf(),
            source,
        })?;
    }
    tmp.persist(&options.output_path)
        .map_err(|source| PruneError::Persist {
            path: options.output_path.clone(),
            source,
        })?;
    Ok(())
}
