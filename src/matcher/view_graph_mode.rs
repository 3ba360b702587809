//! `tiepoint match --view_graph`: whether the view-graph check
//! ([`crate::geometry::view_graph`]) runs between verification and writing, and how
//! its result is reported (every dropped pair named on stderr and in `--stats_path`).
use std::collections::BTreeMap;

use crate::geometry::view_graph::{PairVerdict, ViewGraphReport};

/// The view-graph check of the verified pairs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ViewGraphMode {
    /// Three-view transfer: a pair is kept when the trusted pairs confirm it (see
    /// `tiepoint match --help`).
    Transfer,
    /// Every verified pair is written as verified.
    None,
}

/// Why a pair was dropped, in words.
pub fn reason(v: &PairVerdict) -> String {
    let best = v.best.map_or(String::new(), |b| {
        format!(
            "; best third image {}: {} of {} carried matches agree",
            b.third_image_id, b.agreeing, b.closed
        )
    });
    if v.contradicting > v.confirming {
        format!(
            "contradicted by {} triangles of kept pairs, confirmed by {}{best}",
            v.contradicting, v.confirming
        )
    } else {
        format!(
            "no triangle of kept pairs confirms it ({} triangles, {} judged, {} consistent){best}",
            v.triangles, v.judged, v.consistent
        )
    }
}

/// Prints the check's summary and every dropped pair (by image name) to stderr and
/// returns the JSON value of `--stats_path`'s key `view_graph`.
pub fn report(report: &ViewGraphReport, names: &BTreeMap<u32, String>) -> serde_json::Value {
    let seconds = report.seconds;
    let name = |id: u32| {
        names
            .get(&id)
            .cloned()
            .unwrap_or_else(|| format!("image {id}"))
    };
    if !report.ran {
        eprintln!("view-graph check: fewer than three images with verified pairs, nothing checked");
    }
    let dropped: Vec<serde_json::Value> = report
        .dropped()
        .map(|v| {
            let why = reason(v);
            eprintln!(
                "view-graph check dropped {} / {}: {why}",
                name(v.image_id1),
                name(v.image_id2)
            );
            serde_json::json!({
                "image1": name(v.image_id1),
                "image2": name(v.image_id2),
                "reason": why,
                "verdict": v,
            })
        })
        .collect();
    let checked = report.pairs.len();
    eprintln!(
        "view-graph check: {} of {checked} verified pairs kept, {} dropped ({} triangles, {} judged, {} consistent; {seconds:.2} s)",
        checked - dropped.len(),
        dropped.len(),
        report.triangles,
        report.judged_triangles,
        report.consistent_triangles
    );
    serde_json::json!({
        "ran": report.ran,
        "pairs_checked": checked,
        "pairs_kept": checked - dropped.len(),
        "triangles": report.triangles,
        "judged_triangles": report.judged_triangles,
        "consistent_triangles": report.consistent_triangles,
        "seconds": seconds,
        "dropped": dropped,
    })
}
