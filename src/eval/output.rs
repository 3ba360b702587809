//! The reports of `tiepoint eval pairs|model|cloud`: human-readable lines and one JSON
//! object each (the keys are listed in each subcommand's `--help`).
use std::fmt::Write;
use std::path::Path;

use serde_json::json;

use super::cloud::CloudDistance;
use super::database_pairs::DatabasePairsReport;
use super::gt::GroundTruth;
use super::model::ModelEvalReport;
use super::pair_pose::WRONG_PAIR_EPIPOLAR_PX;

fn format_gt(gt: &GroundTruth) -> serde_json::Value {
    serde_json::to_value(gt.format).unwrap_or(serde_json::Value::Null)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
}

fn path_text(path: &Path) -> String {
    path.display().to_string()
}

/// What `eval pairs` evaluated.
#[derive(Debug, Clone, Copy)]
pub struct PairsInput<'a> {
    pub database_path: &'a Path,
    pub gt_path: &'a Path,
    pub gt: &'a GroundTruth,
    /// Raw matches instead of the verified inliers.
    pub raw: bool,
    /// Images with a GT camera.
    pub num_images_with_gt: usize,
    /// Names of the images without one.
    pub skipped: &'a [String],
}

/// `eval pairs --format json`.
pub fn pairs_json(report: &DatabasePairsReport, input: &PairsInput) -> serde_json::Value {
    let per_pair: Vec<serde_json::Value> = report
        .results
        .iter()
        .zip(&report.counts)
        .map(|(r, c)| {
            let mut v = serde_json::to_value(r).unwrap_or_default();
            if let Some(o) = v.as_object_mut() {
                o.insert("initial_matches".into(), json!(c.initial_matches));
                o.insert("inliers".into(), json!(c.inliers));
            }
            v
        })
        .collect();
    json!({
        "database_path": path_text(input.database_path),
        "gt_path": path_text(input.gt_path),
        "gt_format": format_gt(input.gt),
        "correspondences": if input.raw { "raw" } else { "inliers" },
        "skipped_images": input.skipped,
        "summary": report.summary,
        "pairs": per_pair,
    })
}

/// `eval pairs --format text`: the summary lines, then one line per pair.
pub fn pairs_text(report: &DatabasePairsReport, input: &PairsInput) -> String {
    let summary = &report.summary;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Pairs evaluated: {} ({} images with GT; correspondences: {})",
        summary.num_pairs,
        input.num_images_with_gt,
        if input.raw {
            "raw matches"
        } else {
            "verified inliers"
        }
    );
    let _ = writeln!(out, "Matching pairs: {}", summary.matching_pairs);
    let _ = writeln!(
        out,
        "Pose AUC@5/10/20: {:.3} / {:.3} / {:.3}",
        summary.auc_5, summary.auc_10, summary.auc_20
    );
    let _ = writeln!(
        out,
        "Matching accuracy: {} (mean per pair {})",
        opt(summary.matching_accuracy, 4),
        opt(summary.mean_pair_precision, 4)
    );
    let _ = writeln!(out, "Initial matches: {}", summary.initial_matches);
    let _ = writeln!(
        out,
        "Inliers: {} ({:.1} per pair, {} per matching pair)",
        summary.inliers,
        summary.inliers_per_pair,
        opt(summary.inliers_per_matching_pair, 1)
    );
    let _ = writeln!(out, "Failed pairs (180 deg): {}", summary.failed_pairs);
    let _ = writeln!(
        out,
        "Wrong pairs (median GT epipolar distance over {} px): {}",
        WRONG_PAIR_EPIPOLAR_PX, summary.wrong_pairs
    );
    let _ = writeln!(
        out,
        "image1 image2 correspondences correct ransac_inliers rot_err_deg t_err_deg pose_err_deg median_epipolar_px"
    );
    for r in &report.results {
        let _ = writeln!(
            out,
            "{} {} {} {} {} {} {} {:.3} {}",
            r.image1,
            r.image2,
            r.num_correspondences,
            r.num_correct,
            r.num_ransac_inliers,
            opt(r.rotation_error_deg, 3),
            opt(r.translation_error_deg, 3),
            r.pose_error_deg,
            opt(r.median_epipolar_px, 2)
        );
    }
    out
}

/// `eval model --format json`.
pub fn model_json(
    report: &ModelEvalReport,
    input_path: &Path,
    gt_path: &Path,
    gt: &GroundTruth,
) -> Result<serde_json::Value, serde_json::Error> {
    let mut v = serde_json::to_value(report)?;
    if let Some(o) = v.as_object_mut() {
        o.insert("input_path".into(), json!(path_text(input_path)));
        o.insert("gt_path".into(), json!(path_text(gt_path)));
        o.insert("gt_format".into(), format_gt(gt));
    }
    Ok(v)
}

/// `eval model --format text`: the statistics and errors, then one line per image.
pub fn model_text(report: &ModelEvalReport) -> String {
    let mut out = String::new();
    let s = &report.statistics;
    let _ = writeln!(
        out,
        "Registered images: {} / {} GT ({} matched by name)",
        s.num_registered_images, report.gt_images, report.matched_images
    );
    if !report.unregistered.is_empty() {
        let _ = writeln!(out, "Not registered: {}", report.unregistered.join(" "));
    }
    let _ = writeln!(out, "3D points: {}", s.num_points3d);
    let _ = writeln!(out, "Observations: {}", s.num_observations);
    let _ = writeln!(out, "Mean track length: {:.3}", s.mean_track_length);
    let _ = writeln!(
        out,
        "Mean reprojection error: {:.3} px (recomputed {})",
        s.mean_reprojection_error,
        opt(s.mean_reprojection_error_recomputed, 3)
    );
    let p = &report.position_error;
    let r = &report.rotation_error_deg;
    let _ = writeln!(
        out,
        "Position error (GT units): mean {:.6} median {:.6} max {:.6}",
        p.mean, p.median, p.max
    );
    let _ = writeln!(
        out,
        "Rotation error (deg): mean {:.4} median {:.4} max {:.4}",
        r.mean, r.median, r.max
    );
    let _ = writeln!(
        out,
        "Alignment scale (gt_from_model): {:.6}",
        report.gt_from_model.scale
    );
    let _ = writeln!(out, "image position_error rotation_error_deg");
    for i in &report.images {
        let _ = writeln!(
            out,
            "{} {:.6} {:.4}",
            i.name, i.position_error, i.rotation_error_deg
        );
    }
    out
}

/// `eval cloud --format json`.
pub fn cloud_json(
    d: &CloudDistance,
    input_path: &Path,
    reference_path: &Path,
    aligned: bool,
) -> Result<serde_json::Value, serde_json::Error> {
    let mut v = serde_json::to_value(d)?;
    if let Some(o) = v.as_object_mut() {
        o.insert("input_path".into(), json!(path_text(input_path)));
        o.insert("reference_path".into(), json!(path_text(reference_path)));
        o.insert("aligned".into(), json!(aligned));
    }
    Ok(v)
}

/// `eval cloud --format text`.
pub fn cloud_text(d: &CloudDistance, aligned: bool) -> String {
    format!(
        "Points: {} (reference {}){}\nCloud-to-cloud distance: mean {:.6} std {:.6} median {:.6} max {:.6}\n",
        d.num_points,
        d.num_reference_points,
        if aligned { ", aligned to GT" } else { "" },
        d.mean,
        d.std,
        d.median,
        d.max
    )
}
