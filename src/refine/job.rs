//! The refinement job behind `tiepoint refine`: read a model, check it against its
//! database and images ([`super::inputs`]), refine it ([`super::refine`], with the
//! patch track refinement unless off), write the refined model as a new folder and,
//! on request, the statistics as JSON.
//!
//! Before the rounds, the image check ([`super::image_check`], on unless
//! `image_check` is `None`) removes the images the model's verified pairs
//! contradict; when they are half of the model or more, or fewer than two images are
//! left, that is an error, and nothing is written.
//!
//! Decided: the input model is never modified and the output folder must differ from
//! it; an output folder that is not empty, or an existing statistics file, is only
//! replaced with `overwrite`. Nothing is written when a check fails.
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::colmap::database::{Database, DatabaseError, Keypoints};
use crate::colmap::model::{read_model, write_model, ModelError, ModelFormat};
use crate::util::fs::{write_file_atomically, FsError};

use super::image_check::{
    contradicted_images, measure_max_error, remove_images, unsupported_images, MaxError,
    MeasuredMaxError, RemovalReason, RemovedImage, DEFAULT_MAX_ERROR_PX, MIN_OBSERVATIONS,
    OTHER_OBSERVERS,
};
use super::inputs::{check_image_sizes, check_inputs, same_path, InputError};
use super::intrinsics::choose_intrinsics;
pub use super::intrinsics::IntrinsicsMode;
use super::pair_check::PairCheckError;
use super::track::{PatchRefineOptions, PatchTrackRefinement};
use super::{refine, RefineError, RefineOptions, RefineReport, TrackRefinement};

/// Options of [`run_refine_job`].
#[derive(Debug, Clone, PartialEq)]
pub struct RefineJobOptions {
    /// COLMAP database the model was reconstructed from (read only).
    pub database_path: PathBuf,
    /// Folder of the images (names as in the database).
    pub image_path: PathBuf,
    /// Folder of the input model; never modified.
    pub input_path: PathBuf,
    /// Folder to write the refined model to (not the input folder).
    pub output_path: PathBuf,
    /// The rounds; its intrinsics flags are set by the job from `intrinsics`.
    pub refine: RefineOptions,
    /// Which intrinsics the rounds refine; [`IntrinsicsMode::Auto`] decides by
    /// cross-validation on the input model ([`super::intrinsics`]).
    pub intrinsics: IntrinsicsMode,
    /// Patch track refinement before the rounds; none when `None`.
    pub track_refinement: Option<PatchRefineOptions>,
    /// The image check's largest median epipolar distance of an agreeing pair,
    /// measured or in pixels; the check is off when `None`.
    pub image_check: Option<MaxError>,
    pub output_format: ModelFormat,
    /// Write the per-round statistics as JSON here.
    pub stats_path: Option<PathBuf>,
    /// Replace an output folder that holds only model files, and the statistics file.
    pub overwrite: bool,
}

impl RefineJobOptions {
    /// Checks the outputs against the inputs (as COLMAP's `Options::Check`).
    pub fn check(&self) -> Result<(), RefineJobError> {
        if let Some(MaxError::Pixels(e)) = self.image_check {
            if !(e.is_finite() && e > 0.0) {
                return Err(RefineJobError::BadImageCheckError { value: e });
            }
        }
        if same_path(&self.input_path, &self.output_path) {
            return Err(RefineJobError::OutputIsInput {
                path: self.output_path.clone(),
            });
        }
        let output_taken = std::fs::read_dir(&self.output_path)
            .map(|mut d| d.next().is_some())
            .unwrap_or(self.output_path.exists());
        if output_taken && !self.overwrite {
            return Err(RefineJobError::OutputTaken {
                path: self.output_path.clone(),
            });
        }
        if let Some(stats) = &self.stats_path {
            if stats.exists() && !self.overwrite {
                return Err(RefineJobError::StatsExist {
                    path: stats.clone(),
                });
            }
        }
        Ok(())
    }
}

/// Writing the statistics file.
#[derive(Debug, thiserror::Error)]
pub enum StatsWriteError {
    #[error(transparent)]
    Fs(#[from] FsError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

/// What can go wrong in the job; each variant names the file or folder.
#[derive(Debug, thiserror::Error)]
pub enum RefineJobError {
    #[error("--image_check_max_error {value}: must be a positive number of pixels")]
    BadImageCheckError { value: f64 },
    #[error("--output_path {} is the input model's folder: the input is never modified, choose a new folder", path.display())]
    OutputIsInput { path: PathBuf },
    #[error("{} exists and is not empty (pass --overwrite to replace a model there)", path.display())]
    OutputTaken { path: PathBuf },
    #[error("{} exists (pass --overwrite to replace it)", path.display())]
    StatsExist { path: PathBuf },
    #[error("reading the model in {}", path.display())]
    ReadModel {
        path: PathBuf,
        #[source]
        source: ModelError,
    },
    #[error(transparent)]
    Database(#[from] DatabaseError),
    #[error(transparent)]
    Inputs(#[from] InputError),
    #[error("checking the images of {} against the verified pairs of {}", model.display(), database.display())]
    ImageCheck {
        model: PathBuf,
        database: PathBuf,
        #[source]
        source: PairCheckError,
    },
    #[error("{}: the image check removes {removed} of its {registered} images (the verified pairs of {} contradict them, or too few observations are left); the rest is no majority of the model (or fewer than two images), so no model is written (--image_check 0 keeps them)", model.display(), database.display())]
    NothingLeft {
        model: PathBuf,
        database: PathBuf,
        removed: usize,
        registered: usize,
    },
    #[error("refining the model")]
    Refine(#[source] RefineError),
    #[error("writing the refined model to {}", path.display())]
    WriteModel {
        path: PathBuf,
        #[source]
        source: ModelError,
    },
    #[error("writing statistics to {}", path.display())]
    WriteStats {
        path: PathBuf,
        #[source]
        source: StatsWriteError,
    },
}

/// Runs the job (see the module docs), [`RefineJobOptions::check`] first; `progress`
/// receives one line per step. Returns the refinement's record.
pub fn run_refine_job(
    options: &RefineJobOptions,
    progress: Arc<dyn Fn(&str) + Send + Sync>,
) -> Result<RefineReport, RefineJobError> {
    options.check()?;
    let mut rec = read_model(&options.input_path).map_err(|source| RefineJobError::ReadModel {
        path: options.input_path.clone(),
        source,
    })?;
    let db = Database::open_read_only(&options.database_path)?;
    let keypoints = check_inputs(&rec, &db, &options.image_path)?;
    let registered = rec.images.len();
    let (mut removed_images, threshold) = match options.image_check {
        Some(max_error) => {
            let (removed, px, measured) =
                check_images(options, &db, &keypoints, &mut rec, max_error, &*progress)?;
            (removed, Some((px, measured)))
        }
        None => (Vec::new(), None),
    };
    drop(keypoints);
    drop(db);
    if options.track_refinement.is_some() {
        check_image_sizes(&rec, &options.image_path)?;
    }
    let mut refine_options = options.refine.clone();
    let (focal, principal_point, decision) = match options.intrinsics.flags() {
        Some((focal, principal_point)) => (focal, principal_point, None),
        None => {
            let decision = choose_intrinsics(&rec, &refine_options.ba, &mut |line: &str| {
                progress(&format!("intrinsics auto: {line}"))
            })
            .map_err(|source| RefineJobError::Refine(RefineError::Ba(source)))?;
            for line in decision.lines() {
                progress(&format!("intrinsics auto: {line}"));
            }
            (
                decision.refine_intrinsics,
                decision.refine_principal_point,
                Some(decision),
            )
        }
    };
    refine_options.ba.refine_intrinsics = focal;
    refine_options.ba.refine_principal_point = principal_point;
    progress(&format!(
        "intrinsics ({}): {}",
        options.intrinsics.name(),
        match (focal, principal_point) {
            (false, _) => "constant",
            (true, false) => "focal length and distortion refined",
            (true, true) => "focal length, distortion and principal point refined",
        }
    ));
    let patch = options.track_refinement.as_ref().map(|patch_options| {
        let progress = progress.clone();
        PatchTrackRefinement::new(
            &options.image_path,
            patch_options.clone(),
            Box::new(move |line: &str| progress(&format!("track refinement: {line}"))),
        )
    });
    let step = patch.as_ref().map(|p| p as &dyn TrackRefinement);
    let mut report = refine(&mut rec, &refine_options, step, &mut |line: &str| {
        progress(line)
    })
    .map_err(RefineJobError::Refine)?;
    if options.image_check.is_some() {
        remove_unsupported(
            options,
            &mut rec,
            registered,
            &mut removed_images,
            &*progress,
        )?;
    }
    report.intrinsics = decision;
    report.removed_images = removed_images;
    if let Some((max_error_px, measured)) = threshold {
        report.image_check_max_error_px = Some(max_error_px);
        report.image_check_measured = measured;
    }
    write_model(
        &rec,
        &options.output_path,
        options.output_format,
        options.overwrite,
    )
    .map_err(|source| RefineJobError::WriteModel {
        path: options.output_path.clone(),
        source,
    })?;
    if let Some(stats) = &options.stats_path {
        write_stats(stats, &report, options.overwrite).map_err(|source| {
            RefineJobError::WriteStats {
                path: stats.clone(),
                source,
            }
        })?;
    }
    Ok(report)
}

/// Fails unless the images kept after `removed` of `registered` went are a majority of
/// the model, and at least two.
fn majority_left(
    options: &RefineJobOptions,
    registered: usize,
    removed: usize,
) -> Result<(), RefineJobError> {
    // Each group removed is a minority of what is left, but the images kept must also
    // be a majority of the model: otherwise the images that judged the others are
    // no more than the ones they removed, and the model as a whole is not supported.
    if registered - removed < 2 || 2 * removed >= registered {
        return Err(RefineJobError::NothingLeft {
            model: options.input_path.clone(),
            database: options.database_path.clone(),
            removed,
            registered,
        });
    }
    Ok(())
}

/// After the rounds: removes the images left with fewer than the mapper's minimum of
/// observations ([`unsupported_images`]), one progress line each, under the same
/// majority rule as the check before the rounds.
fn remove_unsupported(
    options: &RefineJobOptions,
    rec: &mut crate::colmap::Reconstruction,
    registered: usize,
    removed: &mut Vec<RemovedImage>,
    progress: &(dyn Fn(&str) + Send + Sync),
) -> Result<(), RefineJobError> {
    let late = unsupported_images(rec);
    if late.is_empty() {
        return Ok(());
    }
    for r in &late {
        progress(&format!(
            "image check: removed {} after the rounds: only {} of its observations are of points {OTHER_OBSERVERS} other images see (the mapper registers an image on at least {MIN_OBSERVATIONS})",
            r.name, r.observations
        ));
    }
    removed.extend(late.iter().cloned());
    remove_under_majority(
        options,
        rec,
        registered,
        removed,
        &late,
        "removed in all",
        progress,
    )
}

/// Removes `now` from `rec` when the images kept after all of `removed` (which holds
/// `now`) went are still a majority of the `registered` ([`majority_left`]), then one
/// progress line with the counts.
fn remove_under_majority(
    options: &RefineJobOptions,
    rec: &mut crate::colmap::Reconstruction,
    registered: usize,
    removed: &[RemovedImage],
    now: &[RemovedImage],
    wording: &str,
    progress: &(dyn Fn(&str) + Send + Sync),
) -> Result<(), RefineJobError> {
    majority_left(options, registered, removed.len())?;
    let ids: BTreeSet<u32> = now.iter().map(|r| r.image_id).collect();
    remove_images(rec, &ids);
    progress(&format!(
        "image check: {} of {registered} images {wording}, {} kept",
        removed.len(),
        rec.images.len()
    ));
    Ok(())
}

/// Runs the image check on `rec` and removes what it finds, one progress line per
/// removed image; returns them with the threshold used (and how it was measured).
/// `keypoints` are [`check_inputs`]'s, by the model's image ids; the verified pairs
/// are read under the database's ids and renamed to the model's.
fn check_images(
    options: &RefineJobOptions,
    db: &Database,
    keypoints: &BTreeMap<u32, Keypoints>,
    rec: &mut crate::colmap::Reconstruction,
    max_error: MaxError,
    progress: &(dyn Fn(&str) + Send + Sync),
) -> Result<(Vec<RemovedImage>, f64, Option<MeasuredMaxError>), RefineJobError> {
    let model_id: BTreeMap<&str, u32> = rec
        .images
        .values()
        .map(|im| (im.name.as_str(), im.image_id))
        .collect();
    let to_model: BTreeMap<u32, u32> = db
        .images()?
        .into_iter()
        .filter_map(|r| Some((r.image_id, *model_id.get(r.name.as_str())?)))
        .collect();
    // Pairs with an image outside the model are not judged, so they are left out here.
    let geometries: Vec<_> = db
        .all_two_view_geometries()?
        .into_iter()
        .filter_map(|((a, b), g)| Some(((*to_model.get(&a)?, *to_model.get(&b)?), g)))
        .collect();
    let check_error = |source| RefineJobError::ImageCheck {
        model: options.input_path.clone(),
        database: options.database_path.clone(),
        source,
    };
    let (max_error_px, measured) = match max_error {
        MaxError::Pixels(px) => (px, None),
        MaxError::Measured => {
            match measure_max_error(rec, &geometries, keypoints).map_err(check_error)? {
                Some(m) => {
                    progress(&format!(
                    "image check: a pair agrees within {:.2} px: the median distance of a verified match to its own pair's geometry, {:.2} px ({} pairs), + the median distance at which the model's poses put the verified matches of its own 3D points, {:.2} px ({} matches)",
                    m.max_error_px, m.verification_px, m.verification_pairs, m.model_px, m.model_matches
                ));
                    (m.max_error_px, Some(m))
                }
                None => {
                    progress(&format!(
                    "image check: a pair agrees within {DEFAULT_MAX_ERROR_PX} px (no verified pair with a fundamental matrix, or no match on one of the model's 3D points, to measure it on)"
                ));
                    (DEFAULT_MAX_ERROR_PX, None)
                }
            }
        }
    };
    let removed =
        contradicted_images(rec, &geometries, keypoints, max_error_px).map_err(check_error)?;
    let registered = rec.images.len();
    for r in &removed {
        // A group is named once, on its first image.
        if r.group.first() != Some(&r.name) {
            continue;
        }
        if r.reason == RemovalReason::TooFewObservations {
            progress(&format!(
                "image check: removed {}: only {} of its observations are of points {OTHER_OBSERVERS} other images left see (the mapper registers an image on at least {MIN_OBSERVATIONS})",
                r.name, r.observations
            ));
            continue;
        }
        let (what, whose, agree) = if r.group.len() == 1 {
            (r.name.clone(), "pose contradicts", "agrees")
        } else {
            (
                format!("{} together", r.group.join(", ")),
                "poses contradict, across the group's boundary,",
                "agree",
            )
        };
        progress(&format!(
            "image check: removed {what}: the model's {whose} {} verified matches of {} pairs (median epipolar distance over {max_error_px:.2} px) and {agree} with {} matches of {} pairs",
            r.contradicting_matches, r.contradicting_pairs, r.agreeing_matches, r.agreeing_pairs
        ));
    }
    remove_under_majority(
        options, rec, registered, &removed, &removed, "removed", progress,
    )?;
    Ok((removed, max_error_px, measured))
}

fn write_stats(path: &Path, report: &RefineReport, overwrite: bool) -> Result<(), StatsWriteError> {
    write_file_atomically::<StatsWriteError, _>(path, overwrite, |w| {
        serde_json::to_writer_pretty(&mut *w, report)?;
        w.write_all(b"\n")?;
        Ok(())
    })
}
