//! `tiepoint prune_pairs`: writes a copy of a COLMAP database without the verified
//! pairs that a model contradicts ([`crate::refine::pair_check`]), for a second `colmap
//! mapper` run.
//!
//! The input database and model are only read. The copy is written with SQLite's
//! `VACUUM INTO` (so a database in WAL mode is copied whole), then the contradicted
//! pairs' `two_view_geometries` rows are deleted in one transaction; their raw
//! `matches` rows stay. With `--reverify_max_error PX` a pair whose two images are in
//! one model and whose verified matches are contradicted or missing gets, in the same
//! transaction, its raw matches within PX of the model's epipolar lines as verified
//! matches instead, when at least `--reverify_min_matches` are
//! ([`crate::refine::pair_check::model_consistent_matches`]). An existing output file is
//! refused unless `--overwrite`.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;

use super::Outcome;
use crate::colmap::database::TwoViewGeometry;
use crate::colmap::database::{image_ids_to_pair_id, Database, OpenOptions};
use crate::colmap::model::read_model;
use crate::colmap::Reconstruction;
use crate::refine::pair_check::{check_pairs, model_consistent_matches, PairCheck};

const EXAMPLES: &str = "\
Examples:
  # a first mapper pass on the strongest pairs, then prune, then the real pass:
  colmap mapper --database_path db.db --image_path images --output_path strong \\
      --Mapper.min_num_matches 300
  tiepoint prune_pairs --database_path db.db --input_path strong --output_path pruned.db
  colmap mapper --database_path pruned.db --image_path images --output_path sparse
  tiepoint prune_pairs --database_path db.db --input_path strong/0 --output_path pruned.db \\
      --max_error 2 --overwrite
  # after that pass: re-verify the pairs among its registered images on its poses
  tiepoint prune_pairs --database_path pruned.db --input_path sparse \\
      --output_path reverified.db --reverify_max_error 2
  colmap mapper --database_path reverified.db --image_path images --output_path final";

/// Arguments of `tiepoint prune_pairs`.
#[derive(Debug, Clone, Args)]
#[command(
    about = "Copy a COLMAP database without the verified pairs a model contradicts",
    long_about = "Copy a COLMAP database without the verified pairs a model contradicts: \
a pair whose two images are registered in the model, and whose verified matches lie \
off the model's epipolar lines (median symmetric distance above --max_error pixels), \
was verified on repeated structure. Pairs with an unregistered image are kept. With \
--reverify_max_error, such a pair (or one of two registered images with no verified \
matches) gets its raw matches near the model's epipolar lines as verified matches \
instead. The input database and model are never modified.",
    after_help = EXAMPLES
)]
pub struct PruneArgs {
    /// COLMAP database to read (never modified).
    #[arg(long = "database_path", visible_alias = "database-path")]
    pub database_path: PathBuf,
    /// A model folder (.bin or .txt), or a folder of model folders (the mapper's
    /// output: 0, 1, ...), all built from this database.
    #[arg(long = "input_path", visible_alias = "input-path")]
    pub input_path: PathBuf,
    /// Database file to write (a copy without the contradicted pairs).
    #[arg(long = "output_path", visible_alias = "output-path")]
    pub output_path: PathBuf,
    /// Largest median epipolar distance (pixels) of a pair that is kept.
    #[arg(long = "max_error", visible_alias = "max-error", default_value_t = 4.0)]
    pub max_error: f64,
    /// Re-verify on the model: a pair whose two images are in one model and whose
    /// verified matches are contradicted or missing gets its raw matches within this
    /// many pixels (symmetric epipolar distance) of the model's epipolar lines as its
    /// verified matches. Off unless given.
    #[arg(long = "reverify_max_error", visible_alias = "reverify-max-error")]
    pub reverify_max_error: Option<f64>,
    /// Fewest raw matches a re-verified pair must keep (else it has none).
    #[arg(
        long = "reverify_min_matches",
        visible_alias = "reverify-min-matches",
        default_value_t = crate::colmap::MAPPER_MIN_NUM_MATCHES
    )]
    pub reverify_min_matches: usize,
    /// Replace an existing output file.
    #[arg(long)]
    pub overwrite: bool,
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
pub fn read_models(path: &Path) -> anyhow::Result<Vec<(PathBuf, Reconstruction)>> {
    if !path.is_dir() {
        bail!("model folder {} does not exist", path.display());
    }
    let dirs = model_folders(path);
    if dirs.is_empty() {
        bail!(
            "{}: no model (cameras.bin or cameras.txt) in the folder or its sub-folders",
            path.display()
        );
    }
    dirs.into_iter()
        .map(|d| {
            let rec = read_model(&d).with_context(|| format!("reading model {}", d.display()))?;
            Ok((d, rec))
        })
        .collect()
}

/// Checks the database's pairs against the models and writes the pruned copy.
pub fn prune(args: &PruneArgs) -> anyhow::Result<PruneReport> {
    if !(args.max_error > 0.0) {
        bail!(
            "--max_error must be a positive number of pixels, got {}",
            args.max_error
        );
    }
    if let Some(e) = args.reverify_max_error {
        if !(e > 0.0) {
            bail!("--reverify_max_error must be a positive number of pixels, got {e}");
        }
    }
    if !args.database_path.is_file() {
        bail!("database {} does not exist", args.database_path.display());
    }
    if args.output_path.exists() {
        if !args.overwrite {
            bail!(
                "{} exists; pass --overwrite to replace it",
                args.output_path.display()
            );
        }
        if same_file(&args.output_path, &args.database_path) {
            bail!(
                "--output_path {} is the input database; write the copy elsewhere",
                args.output_path.display()
            );
        }
    }
    let models = read_models(&args.input_path)?;
    let input = super::refine::open_read_only(&args.database_path)?;
    let names: BTreeMap<u32, String> = input
        .images()
        .with_context(|| format!("reading images of {}", args.database_path.display()))?
        .into_iter()
        .map(|r| (r.image_id, r.name))
        .collect();
    for (dir, rec) in &models {
        for im in rec.images.values() {
            if names.get(&im.image_id) != Some(&im.name) {
                bail!(
                    "model {}: image {} ({}) is not image {} of database {}",
                    dir.display(),
                    im.image_id,
                    im.name,
                    im.image_id,
                    args.database_path.display()
                );
            }
        }
    }
    let geometries = input.all_two_view_geometries().with_context(|| {
        format!(
            "reading two_view_geometries of {}",
            args.database_path.display()
        )
    })?;
    // Only registered images' keypoints are looked at.
    let registered: std::collections::BTreeSet<u32> = models
        .iter()
        .flat_map(|(_, rec)| rec.images.keys().copied())
        .collect();
    let mut keypoints = BTreeMap::new();
    for &id in &registered {
        if let Some(k) = input.keypoints(id).with_context(|| {
            format!(
                "reading keypoints of image {id} of {}",
                args.database_path.display()
            )
        })? {
            keypoints.insert(id, k);
        }
    }
    let mut checked = 0;
    let mut dropped = Vec::new();
    for (dir, rec) in &models {
        let checks = check_pairs(rec, &geometries, &keypoints)
            .with_context(|| format!("checking pairs against model {}", dir.display()))?;
        checked += checks.len();
        dropped.extend(
            checks
                .into_iter()
                .filter(|c| !(c.median_error_px <= args.max_error)),
        );
    }
    dropped.sort_by_key(|c| (c.image_id1, c.image_id2));
    dropped.dedup_by_key(|c| (c.image_id1, c.image_id2));

    let mut reverified = Vec::new();
    if let Some(max_error) = args.reverify_max_error {
        let dropped_pairs: std::collections::BTreeSet<(u32, u32)> =
            dropped.iter().map(|c| (c.image_id1, c.image_id2)).collect();
        let verified: std::collections::BTreeSet<(u32, u32)> = geometries
            .iter()
            .filter(|(pair, g)| !g.inlier_matches.is_empty() && !dropped_pairs.contains(pair))
            .map(|(pair, _)| *pair)
            .collect();
        let raw = input
            .all_matches()
            .with_context(|| format!("reading matches of {}", args.database_path.display()))?;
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
            let geometry = model_consistent_matches(rec, a, b, &matches, &keypoints, max_error)
                .with_context(|| format!("re-verifying pairs on model {}", dir.display()))?;
            if let Some(geometry) = geometry {
                if geometry.inlier_matches.len() >= args.reverify_min_matches {
                    reverified.push(Reverified {
                        image_id1: a,
                        image_id2: b,
                        num_raw: matches.len(),
                        geometry,
                    });
                }
            }
        }
    }

    // Copy whole (WAL included) to a temporary file beside the output, prune, rename.
    let parent = args
        .output_path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = tempfile::Builder::new()
        .prefix(".tiepoint_prune")
        .suffix(".db")
        .tempfile_in(parent)
        .with_context(|| format!("creating a temporary file in {}", parent.display()))?
        .into_temp_path();
    std::fs::remove_file(&tmp).ok();
    input
        .conn()
        .execute("VACUUM INTO ?1", [tmp.to_string_lossy().as_ref()])
        .with_context(|| {
            format!(
                "copying {} to {}",
                args.database_path.display(),
                tmp.display()
            )
        })?;
    drop(input);
    {
        let mut out = Database::open_with(&tmp, &OpenOptions::default())
            .with_context(|| format!("opening the copy {}", tmp.display()))?;
        let written = (|| -> anyhow::Result<()> {
            // Rolled back on drop unless committed.
            let mut writer = out.writer(true)?;
            {
                let mut stmt = writer
                    .database()
                    .conn()
                    .prepare("DELETE FROM two_view_geometries WHERE pair_id = ?1")?;
                for c in &dropped {
                    stmt.execute([image_ids_to_pair_id(c.image_id1, c.image_id2) as i64])?;
                }
            }
            for r in &reverified {
                writer.write_two_view_geometry(r.image_id1, r.image_id2, &r.geometry)?;
            }
            writer.commit()?;
            Ok(())
        })();
        written.with_context(|| format!("pruning the copy {}", tmp.display()))?;
    }
    tmp.persist(&args.output_path)
        .with_context(|| format!("writing {}", args.output_path.display()))?;
    for c in &dropped {
        eprintln!(
            "prune_pairs: dropped {} - {} ({} verified matches, median epipolar distance {:.1} px)",
            names.get(&c.image_id1).map_or("?", String::as_str),
            names.get(&c.image_id2).map_or("?", String::as_str),
            c.num_matches,
            c.median_error_px
        );
    }
    for r in &reverified {
        eprintln!(
            "prune_pairs: re-verified {} - {}: {} of {} raw matches on the model's epipolar lines",
            names.get(&r.image_id1).map_or("?", String::as_str),
            names.get(&r.image_id2).map_or("?", String::as_str),
            r.geometry.inlier_matches.len(),
            r.num_raw
        );
    }
    Ok(PruneReport {
        models: models.len(),
        checked,
        dropped,
        reverified,
    })
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

pub fn run(args: PruneArgs) -> anyhow::Result<Outcome> {
    let report = prune(&args)?;
    let reverified = match args.reverify_max_error {
        Some(e) => format!(
            ", {} re-verified (raw matches within {e} px)",
            report.reverified.len()
        ),
        None => String::new(),
    };
    println!(
        "prune_pairs: {} model(s), {} pairs checked, {} dropped (median epipolar distance above {} px){reverified}; wrote {}",
        report.models,
        report.checked,
        report.dropped.len(),
        args.max_error,
        args.output_path.display()
    );
    Ok(Outcome::Done)
}
