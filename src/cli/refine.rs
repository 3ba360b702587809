//! `tiepoint refine`: rounds of bundle adjustment, observation filtering and track
//! repair on a COLMAP sparse model ([`crate::refine`]), written as a new model.
//!
//! Before any work the inputs are checked against each other: every image of the
//! model must exist in the database under the same name, with as many keypoints as
//! the model has 2D points for it and the model's observed 2D points at the
//! database's keypoint positions (0.01 px, the keypoints being float32), and must be
//! a file in `--image_path`. A model of another dataset fails these checks. Any
//! failure is an error (exit 2) and nothing is written. The input model is never
//! modified; the output folder must differ from it.
//!
//! With `--track_refinement patch` (the default) the output's 2D points are the moved
//! observations, so they no longer equal the database's keypoints: the output model
//! is not an input for another `refine` against the same database.
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use rusqlite::OpenFlags;

use super::Outcome;
use crate::colmap::database::{Database, OpenOptions};
use crate::colmap::model::{read_model, write_model, ModelFormat};
use crate::colmap::Reconstruction;
use crate::refine::ba::LossFunction;
use crate::refine::track::{PatchRefineOptions, PatchTrackRefinement, ReferenceRule};
use crate::refine::{refine, RefineOptions, RefineReport, TrackRefinement};
use crate::util::fs::{write_file_atomically, FsError};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputType {
    /// cameras.bin, images.bin, points3D.bin (COLMAP 3.8 binary).
    #[value(name = "BIN", alias = "bin")]
    Bin,
    /// cameras.txt, images.txt, points3D.txt (COLMAP text).
    #[value(name = "TXT", alias = "txt")]
    Txt,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TrackRefinementArg {
    /// Move observations to agree with each track's reference view by matching image
    /// patches at full resolution (warped by the plane through the 3D point).
    Patch,
    /// Keep the observations where the matcher put them.
    None,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReferenceArg {
    /// The observation with the most pixels per metre.
    Finest,
    /// The observation of median pixels per metre.
    Median,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum IntrinsicsArg {
    /// focal, plus the principal point for densely observed cameras.
    Auto,
    /// Intrinsics constant.
    Fixed,
    /// Focal length(s) and distortion.
    Focal,
    /// Focal length(s), distortion and principal point.
    All,
}

/// `(refine focal and distortion, refine principal point)` for `mode` on `rec`: auto
/// refines the principal point when every camera has at least `min_per_image`
/// observations per registered image over at least 3 images.
pub fn intrinsics_choice(
    mode: IntrinsicsArg,
    rec: &Reconstruction,
    min_per_image: usize,
) -> (bool, bool) {
    match mode {
        IntrinsicsArg::Fixed => (false, false),
        IntrinsicsArg::Focal => (true, false),
        IntrinsicsArg::All => (true, true),
        IntrinsicsArg::Auto => {
            let mut per_camera: std::collections::HashMap<u32, (usize, usize)> =
                std::collections::HashMap::new();
            for image in rec.images.values() {
                let e = per_camera.entry(image.camera_id).or_default();
                e.0 += 1;
                e.1 += image
                    .points2d
                    .iter()
                    .filter(|p| p.point3d_id.is_some())
                    .count();
            }
            let dense = !per_camera.is_empty()
                && per_camera
                    .values()
                    .all(|&(images, obs)| images >= 3 && obs >= min_per_image * images);
            (true, dense)
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LossArg {
    /// Plain least squares.
    Trivial,
    /// Huber, quadratic up to --loss_scale pixels.
    Huber,
    /// Cauchy with scale --loss_scale pixels.
    Cauchy,
}

/// Refine a COLMAP sparse model: bundle adjustment, drop observations above each
/// round's threshold, re-triangulate and merge tracks, bundle adjustment again.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Track refinement (--track_refinement patch) first moves every track's observations to
sub-pixel agreement with a reference view by patch matching in the full-resolution
images of --image_path (before round 1, or before every round with
--track_refinement_every_round).
Rounds (default 1.5 px then 1.0 px): bundle adjustment; drop observations whose
reprojection error exceeds the round's threshold and points left with fewer than two;
re-triangulate points that lost observations; merge 3D points whose observations
reproject within the threshold into each other's images; bundle adjustment again.
The model's images must be in the database (by name, with the same keypoints) and in
--image_path (at their cameras' sizes for track refinement). Statistics per round (3D points, observations, mean reprojection error)
are printed and, with --stats_path, written as JSON.
Exit codes: 0 done; 2 failed (nothing written).")]
pub struct RefineArgs {
    /// COLMAP database the model was reconstructed from (read only).
    #[arg(long = "database_path", visible_alias = "database-path")]
    pub database_path: PathBuf,
    /// Folder of the images (names as in the database).
    #[arg(long = "image_path", visible_alias = "image-path")]
    pub image_path: PathBuf,
    /// Folder of the input model (.bin or .txt); never modified.
    #[arg(long = "input_path", visible_alias = "input-path")]
    pub input_path: PathBuf,
    /// Folder to write the refined model to (not the input folder).
    #[arg(long = "output_path", visible_alias = "output-path")]
    pub output_path: PathBuf,
    /// Reprojection threshold of each round, pixels, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1.5,1.0")]
    pub thresholds: Vec<f64>,
    /// Which intrinsics bundle adjustment refines: auto, fixed, focal (focal length(s)
    /// and distortion, COLMAP bundle_adjuster's default) or all (also the principal
    /// point). auto: focal, plus the principal point when every camera of the model has
    /// at least --auto_principal_point_observations observations per image over at
    /// least 3 images (dense matches constrain it; sparse ones do not).
    #[arg(long = "intrinsics", value_enum, default_value = "auto")]
    pub intrinsics: IntrinsicsArg,
    /// Observations per image from which --intrinsics auto refines the principal point.
    #[arg(
        long = "auto_principal_point_observations",
        visible_alias = "auto-principal-point-observations",
        default_value_t = 5000
    )]
    pub auto_principal_point_observations: usize,
    /// Same as --intrinsics focal.
    #[arg(long = "refine_intrinsics", visible_alias = "refine-intrinsics")]
    pub refine_intrinsics: bool,
    /// Same as --intrinsics all.
    #[arg(
        long = "refine_principal_point",
        visible_alias = "refine-principal-point"
    )]
    pub refine_principal_point: bool,
    /// Multi-view track refinement before the rounds.
    #[arg(
        long = "track_refinement",
        visible_alias = "track-refinement",
        value_enum,
        default_value = "patch"
    )]
    pub track_refinement: TrackRefinementArg,
    /// Run the track refinement before every round, not only the first.
    #[arg(
        long = "track_refinement_every_round",
        visible_alias = "track-refinement-every-round"
    )]
    pub track_refinement_every_round: bool,
    /// Which observation of a track the others are moved to agree with.
    #[arg(
        long = "patch_reference",
        visible_alias = "patch-reference",
        value_enum,
        default_value = "finest"
    )]
    pub patch_reference: ReferenceArg,
    /// Half size of the matched patch, pixels (window 2h+1).
    #[arg(
        long = "patch_half_window",
        visible_alias = "patch-half-window",
        default_value_t = 7
    )]
    pub patch_half_window: usize,
    /// Search radius of the patch matching, pixels; also the largest move.
    #[arg(
        long = "patch_search_radius",
        visible_alias = "patch-search-radius",
        default_value_t = 5
    )]
    pub patch_search_radius: usize,
    /// Smallest zero-normalised correlation for a move to be accepted.
    #[arg(
        long = "patch_min_correlation",
        visible_alias = "patch-min-correlation",
        default_value_t = 0.85
    )]
    pub patch_min_correlation: f64,
    /// Decoded images held in memory at once (8 bits per pixel each).
    #[arg(
        long = "patch_cached_images",
        visible_alias = "patch-cached-images",
        default_value_t = 16
    )]
    pub patch_cached_images: usize,
    /// Robust loss of the bundle adjustment.
    #[arg(long, value_enum, default_value = "cauchy")]
    pub loss: LossArg,
    /// Scale of the robust loss, pixels.
    #[arg(
        long = "loss_scale",
        visible_alias = "loss-scale",
        default_value_t = 1.0
    )]
    pub loss_scale: f64,
    /// Iterations per bundle adjustment.
    #[arg(
        long = "max_iterations",
        visible_alias = "max-iterations",
        default_value_t = 100
    )]
    pub max_iterations: usize,
    /// Output model format.
    #[arg(
        long = "output_type",
        visible_alias = "output-type",
        value_enum,
        ignore_case = true,
        default_value = "BIN"
    )]
    pub output_type: OutputType,
    /// Write the per-round statistics as JSON to this file.
    #[arg(long = "stats_path", visible_alias = "stats-path")]
    pub stats_path: Option<PathBuf>,
    /// Replace an existing output folder (only if it holds nothing but model files)
    /// and statistics file.
    #[arg(long)]
    pub overwrite: bool,
}

pub(crate) fn open_read_only(path: &Path) -> anyhow::Result<Database> {
    if !path.is_file() {
        bail!("database {} does not exist", path.display());
    }
    let conn = rusqlite::Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .with_context(|| format!("opening database {} read-only", path.display()))?;
    Database::from_connection(conn, path, &OpenOptions::default())
        .with_context(|| format!("reading database {}", path.display()))
}

fn list(names: &[String]) -> String {
    const SHOWN: usize = 5;
    let mut s = names
        .iter()
        .take(SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > SHOWN {
        s.push_str(&format!(" and {} more", names.len() - SHOWN));
    }
    s
}

/// Checks the model against the database and the image folder (module docs).
pub fn check_inputs(rec: &Reconstruction, db: &Database, image_path: &Path) -> anyhow::Result<()> {
    if !image_path.is_dir() {
        bail!("image folder {} does not exist", image_path.display());
    }
    let mut not_in_db = Vec::new();
    let mut other_keypoints = Vec::new();
    let mut not_in_folder = Vec::new();
    for image in rec.images.values() {
        if !image_path.join(&image.name).is_file() {
            not_in_folder.push(image.name.clone());
        }
        let Some(record) = db
            .image_by_name(&image.name)
            .with_context(|| format!("reading image '{}' from the database", image.name))?
        else {
            not_in_db.push(image.name.clone());
            continue;
        };
        let keypoints = db
            .keypoints(record.image_id)
            .with_context(|| format!("reading the keypoints of image '{}'", image.name))?;
        let rows = keypoints.as_ref().map_or(0, |k| k.rows());
        if rows != image.points2d.len() {
            other_keypoints.push(format!(
                "{} ({} 2D points in the model, {rows} keypoints in the database)",
                image.name,
                image.points2d.len()
            ));
            continue;
        }
        let Some(keypoints) = keypoints else { continue };
        let moved = image.points2d.iter().enumerate().find(|(i, p)| {
            p.point3d_id.is_some()
                && keypoints.xy(*i).is_none_or(|xy| {
                    (xy[0] as f64 - p.xy[0]).abs() > 0.01 || (xy[1] as f64 - p.xy[1]).abs() > 0.01
                })
        });
        if let Some((i, p)) = moved {
            other_keypoints.push(format!(
                "{} (2D point {i} at ({:.3}, {:.3}) is not the database's keypoint)",
                image.name, p.xy[0], p.xy[1]
            ));
        }
    }
    if !not_in_db.is_empty() {
        bail!(
            "{} of the model's {} images are not in the database {}: {} (is the model of another dataset?)",
            not_in_db.len(),
            rec.images.len(),
            db.path().display(),
            list(&not_in_db)
        );
    }
    if !other_keypoints.is_empty() {
        bail!(
            "{} images of the model do not match the keypoints of the database {}: {} (is the model of another dataset?)",
            other_keypoints.len(),
            db.path().display(),
            list(&other_keypoints)
        );
    }
    if !not_in_folder.is_empty() {
        bail!(
            "{} of the model's {} images are not in the image folder {}: {}",
            not_in_folder.len(),
            rec.images.len(),
            image_path.display(),
            list(&not_in_folder)
        );
    }
    Ok(())
}

/// Track refinement reads the images: each must decode at its camera's size (images
/// of another dataset, or resized ones, fail here before any work).
pub fn check_image_sizes(rec: &Reconstruction, image_path: &Path) -> anyhow::Result<()> {
    let mut wrong = Vec::new();
    for image in rec.images.values() {
        let path = image_path.join(&image.name);
        let camera = rec.cameras.get(&image.camera_id).with_context(|| {
            format!(
                "image '{}': camera {} is not in the model",
                image.name, image.camera_id
            )
        })?;
        let (w, h) = image::image_dimensions(&path)
            .with_context(|| format!("reading the size of image {}", path.display()))?;
        if w as u64 != camera.width || h as u64 != camera.height {
            wrong.push(format!(
                "{} ({w}x{h}, camera {}x{})",
                image.name, camera.width, camera.height
            ));
        }
    }
    if !wrong.is_empty() {
        bail!(
            "{} images in {} are not at their camera's size: {} (images of another dataset, or resized?)",
            wrong.len(),
            image_path.display(),
            list(&wrong)
        );
    }
    Ok(())
}

fn same_folder(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

pub fn run(args: RefineArgs) -> anyhow::Result<Outcome> {
    if same_folder(&args.input_path, &args.output_path) {
        bail!(
            "--output_path {} is the input model's folder: the input is never modified, choose a new folder",
            args.output_path.display()
        );
    }
    let output_taken = std::fs::read_dir(&args.output_path)
        .map(|mut d| d.next().is_some())
        .unwrap_or(args.output_path.exists());
    if output_taken && !args.overwrite {
        bail!(
            "{} exists and is not empty (pass --overwrite to replace a model there)",
            args.output_path.display()
        );
    }
    if let Some(stats) = &args.stats_path {
        if stats.exists() && !args.overwrite {
            bail!(
                "{} exists (pass --overwrite to replace it)",
                stats.display()
            );
        }
    }
    let mut rec = read_model(&args.input_path)
        .with_context(|| format!("reading the model in {}", args.input_path.display()))?;
    let db = open_read_only(&args.database_path)?;
    check_inputs(&rec, &db, &args.image_path)?;
    drop(db);
    if args.track_refinement == TrackRefinementArg::Patch {
        check_image_sizes(&rec, &args.image_path)?;
    }

    let mut options = RefineOptions {
        thresholds_px: args.thresholds.clone(),
        track_refinement_every_round: args.track_refinement_every_round,
        ..RefineOptions::default()
    };
    let mode = if args.refine_principal_point {
        IntrinsicsArg::All
    } else if args.refine_intrinsics {
        IntrinsicsArg::Focal
    } else {
        args.intrinsics
    };
    let (focal, principal_point) =
        intrinsics_choice(mode, &rec, args.auto_principal_point_observations);
    options.ba.refine_intrinsics = focal;
    options.ba.refine_principal_point = principal_point;
    eprintln!(
        "refine: intrinsics ({}): {}",
        format!("{mode:?}").to_lowercase(),
        match (focal, principal_point) {
            (false, _) => "constant",
            (true, false) => "focal length and distortion refined",
            (true, true) => "focal length, distortion and principal point refined",
        }
    );
    options.ba.max_iterations = args.max_iterations;
    options.ba.loss = match args.loss {
        LossArg::Trivial => LossFunction::Trivial,
        LossArg::Huber => LossFunction::Huber {
            scale: args.loss_scale,
        },
        LossArg::Cauchy => LossFunction::Cauchy {
            scale: args.loss_scale,
        },
    };
    let patch = match args.track_refinement {
        TrackRefinementArg::Patch => Some(PatchTrackRefinement::new(
            &args.image_path,
            PatchRefineOptions {
                half_window: args.patch_half_window,
                search_radius_px: args.patch_search_radius,
                max_move_px: args.patch_search_radius as f64,
                min_correlation: args.patch_min_correlation,
                reference: match args.patch_reference {
                    ReferenceArg::Finest => ReferenceRule::FinestScale,
                    ReferenceArg::Median => ReferenceRule::MedianScale,
                },
                max_cached_images: args.patch_cached_images,
                ..PatchRefineOptions::default()
            },
            Box::new(|line: &str| eprintln!("refine: track refinement: {line}")),
        )),
        TrackRefinementArg::None => None,
    };
    let mut progress = |line: &str| eprintln!("refine: {line}");
    let step = patch.as_ref().map(|p| p as &dyn TrackRefinement);
    let report = refine(&mut rec, &options, step, &mut progress).context("refining the model")?;
    print!("{}", report.to_table());

    let format = match args.output_type {
        OutputType::Bin => ModelFormat::Binary,
        OutputType::Txt => ModelFormat::Text,
    };
    write_model(&rec, &args.output_path, format, args.overwrite).with_context(|| {
        format!(
            "writing the refined model to {}",
            args.output_path.display()
        )
    })?;
    if let Some(stats) = &args.stats_path {
        write_stats(stats, &report, args.overwrite)
            .with_context(|| format!("writing statistics to {}", stats.display()))?;
    }
    eprintln!("refine: wrote {}", args.output_path.display());
    Ok(Outcome::Done)
}

#[derive(Debug, thiserror::Error)]
enum StatsWriteError {
    #[error(transparent)]
    Fs(#[from] FsError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

fn write_stats(path: &Path, report: &RefineReport, overwrite: bool) -> anyhow::Result<()> {
    write_file_atomically::<StatsWriteError, _>(path, overwrite, |w| {
        serde_json::to_writer_pretty(&mut *w, report)?;
        w.write_all(b"\n")?;
        Ok(())
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::reconstruction::{Image, Point2D};

    fn model(images: u32, observed_per_image: usize, cameras: u32) -> Reconstruction {
        let mut rec = Reconstruction::default();
        for i in 0..images {
            let points2d = (0..observed_per_image + 10)
                .map(|k| Point2D {
                    xy: [k as f64, 0.0],
                    point3d_id: (k < observed_per_image).then_some(k as u64),
                })
                .collect();
            rec.images.insert(
                i + 1,
                Image {
                    image_id: i + 1,
                    qvec: [1.0, 0.0, 0.0, 0.0],
                    tvec: [0.0; 3],
                    camera_id: 1 + i % cameras,
                    name: format!("{i}.jpg"),
                    points2d,
                },
            );
        }
        rec
    }

    #[test]
    fn auto_refines_the_principal_point_of_densely_observed_cameras_only() {
        let dense = model(8, 6000, 1);
        assert_eq!(
            intrinsics_choice(IntrinsicsArg::Auto, &dense, 5000),
            (true, true)
        );
        // Unobserved 2D points do not count: 4,999 observed per image is sparse.
        let sparse = model(8, 4999, 1);
        assert_eq!(
            intrinsics_choice(IntrinsicsArg::Auto, &sparse, 5000),
            (true, false)
        );
        // Two images are too few even when dense.
        assert_eq!(
            intrinsics_choice(IntrinsicsArg::Auto, &model(2, 9000, 1), 5000),
            (true, false)
        );
        // Every camera must qualify: 8 images over 3 cameras leaves one with 2.
        assert_eq!(
            intrinsics_choice(IntrinsicsArg::Auto, &model(8, 9000, 3), 5000),
            (true, false)
        );
        assert_eq!(
            intrinsics_choice(IntrinsicsArg::Fixed, &dense, 5000),
            (false, false)
        );
        assert_eq!(
            intrinsics_choice(IntrinsicsArg::Focal, &dense, 5000),
            (true, false)
        );
        assert_eq!(
            intrinsics_choice(IntrinsicsArg::All, &sparse, 5000),
            (true, true)
        );
    }
}
