//! The steps between two bundle adjustments on synthetic scenes: filtering by
//! reprojection error, re-triangulation, merging of split tracks, and whole rounds.
mod support;

use std::collections::BTreeSet;

use nalgebra::Vector3;
use support::ba::{add_outliers, perturb, scene};
use tiepoint::colmap::{Point3D, Reconstruction};
use tiepoint::refine::filter::{
    filter_observations, merge_tracks, observation_error, retriangulate, triangulate_track,
};
use tiepoint::refine::{refine, RefineOptions};

fn check_consistent(rec: &Reconstruction) {
    let mut seen = BTreeSet::new();
    for point in rec.points3d.values() {
        for el in &point.track {
            let p = &rec.images[&el.image_id].points2d[el.point2d_idx as usize];
            assert_eq!(p.point3d_id, Some(point.point3d_id));
            assert!(seen.insert(*el), "a 2D point in two tracks");
        }
    }
    let referenced: usize = rec
        .images
        .values()
        .map(|i| i.points2d.iter().filter(|p| p.point3d_id.is_some()).count())
        .sum();
    assert_eq!(
        referenced,
        seen.len(),
        "2D points naming a 3D point that does not list them"
    );
}

#[test]
fn filter_drops_exactly_the_observations_above_the_threshold() {
    let mut rec = scene(0.3, 31).reconstruction;
    let moved = add_outliers(&mut rec, 0.05, 32);
    let before: usize = rec.points3d.values().map(|p| p.track.len()).sum();
    // Independent count: observations above 1.5 px at the exact positions.
    let mut above = 0;
    for point in rec.points3d.values() {
        let xyz = Vector3::from(point.xyz);
        for el in &point.track {
            if observation_error(&rec, el.image_id, el.point2d_idx, &xyz)
                .unwrap()
                .unwrap()
                > 1.5
            {
                above += 1;
            }
        }
    }
    assert!(
        above >= moved * 9 / 10 && above <= moved + before / 100,
        "{above} vs {moved}"
    );
    let outcome = filter_observations(&mut rec, 1.5).unwrap();
    let after: usize = rec.points3d.values().map(|p| p.track.len()).sum();
    // Points left with one observation lose that one too.
    assert_eq!(before - after, outcome.observations_removed);
    assert!(outcome.observations_removed >= above);
    assert!(outcome.observations_removed <= above + outcome.points_removed);
    check_consistent(&rec);
}

#[test]
fn triangulation_of_exact_tracks_is_exact_and_retriangulation_repairs_moved_points() {
    let s = scene(0.0, 33);
    let mut rec = s.reconstruction.clone();
    for point in rec.points3d.values().take(50) {
        let x = triangulate_track(&rec, &point.track).unwrap().unwrap();
        assert!((x - Vector3::from(point.xyz)).norm() < 1e-6 * (1.0 + x.norm()));
    }
    let ids: BTreeSet<u64> = rec.points3d.keys().take(30).copied().collect();
    for id in &ids {
        rec.points3d.get_mut(id).unwrap().xyz[0] += 0.5;
    }
    assert_eq!(retriangulate(&mut rec, &ids).unwrap(), ids.len());
    for id in &ids {
        let a = Vector3::from(rec.points3d[id].xyz);
        let b = Vector3::from(s.reconstruction.points3d[id].xyz);
        assert!((a - b).norm() < 1e-6, "point {id}");
    }
}

#[test]
fn split_tracks_are_merged_back() {
    let s = scene(0.2, 34);
    let mut rec = s.reconstruction.clone();
    // Split 40 tracks of length >= 4 into two points with disjoint halves.
    let mut next_id = rec.points3d.keys().max().unwrap() + 1;
    let long: Vec<u64> = rec
        .points3d
        .values()
        .filter(|p| p.track.len() >= 4)
        .map(|p| p.point3d_id)
        .take(40)
        .collect();
    assert_eq!(long.len(), 40);
    let points_before = rec.points3d.len();
    for id in &long {
        let point = rec.points3d.get_mut(id).unwrap();
        let half = point.track.split_off(point.track.len() / 2);
        let new = Point3D {
            point3d_id: next_id,
            xyz: point.xyz,
            rgb: point.rgb,
            error: 0.0,
            track: half.clone(),
        };
        for el in &half {
            rec.images.get_mut(&el.image_id).unwrap().points2d[el.point2d_idx as usize]
                .point3d_id = Some(next_id);
        }
        rec.points3d.insert(next_id, new);
        next_id += 1;
    }
    check_consistent(&rec);
    let merged = merge_tracks(&mut rec, 1.5).unwrap();
    check_consistent(&rec);
    // Every split is found; a few true neighbours may also agree within 1.5 px.
    assert!(merged >= 40, "merged {merged}");
    assert!(merged <= 40 + points_before / 50, "merged {merged}");
    for id in &long {
        assert!(
            rec.points3d[id].track.len() >= s.reconstruction.points3d[id].track.len(),
            "point {id} not restored"
        );
    }
}

#[test]
fn two_rounds_keep_every_observation_within_the_last_threshold() {
    let sigma = 0.4;
    let s = scene(sigma, 35);
    let mut rec = s.reconstruction.clone();
    add_outliers(&mut rec, 0.05, 36);
    perturb(&mut rec, 37, 0.3, 0.2, 0.1);
    let input_points = rec.points3d.len();
    let mut lines = Vec::new();
    let report = refine(&mut rec, &RefineOptions::default(), None, &mut |l: &str| {
        lines.push(l.to_string())
    })
    .unwrap();
    println!("{}", report.to_table());
    assert_eq!(report.rounds.len(), 2);
    assert!(lines.iter().any(|l| l.contains("round 2")));
    check_consistent(&rec);
    assert_eq!(rec.images.len(), s.reconstruction.images.len());
    assert!(rec.points3d.len() * 10 >= input_points * 9);
    for point in rec.points3d.values() {
        let xyz = Vector3::from(point.xyz);
        for el in &point.track {
            let e = observation_error(&rec, el.image_id, el.point2d_idx, &xyz)
                .unwrap()
                .unwrap();
            assert!(e <= 1.0, "{e}");
        }
    }
    let last = &report.rounds[1].after;
    assert_eq!(last.num_points3d, rec.points3d.len());
    // Inliers with sigma per coordinate: mean 2D error about sigma * sqrt(pi / 2).
    assert!(last.mean_reprojection_error_px < 1.5 * sigma, "{last:?}");
    let (mean, _) = support::ba::aligned_centre_errors(&rec, &s.reconstruction);
    assert!(mean < 0.05 * sigma, "centre error {mean}");
}

/// A stand-in for multi-view track refinement: moves every observation to the exact
/// projection of its 3D point (the scene's points and poses are exact, so this is
/// what a perfect refiner would do).
struct SnapToProjection;

impl tiepoint::refine::TrackRefinement for SnapToProjection {
    fn name(&self) -> &str {
        "snap to projection"
    }
    fn refine_tracks(
        &self,
        rec: &mut Reconstruction,
    ) -> Result<usize, Box<dyn std::error::Error + Send + Sync>> {
        let mut moves = Vec::new();
        for point in rec.points3d.values() {
            for el in &point.track {
                let image = &rec.images[&el.image_id];
                let camera = &rec.cameras[&image.camera_id];
                let pose = image.cam_from_world();
                let p = pose.transform_point(&Vector3::from(point.xyz));
                let xy = camera
                    .model
                    .project(&camera.params, [p.x, p.y, p.z])
                    .ok_or("behind the camera")?;
                moves.push((*el, xy));
            }
        }
        for (el, xy) in &moves {
            rec.images.get_mut(&el.image_id).unwrap().points2d[el.point2d_idx as usize].xy = *xy;
        }
        Ok(moves.len())
    }
}

struct Failing;

impl tiepoint::refine::TrackRefinement for Failing {
    fn name(&self) -> &str {
        "failing"
    }
    fn refine_tracks(
        &self,
        _rec: &mut Reconstruction,
    ) -> Result<usize, Box<dyn std::error::Error + Send + Sync>> {
        Err("no features cached".into())
    }
}

#[test]
fn a_track_refinement_step_runs_before_the_first_bundle_adjustment() {
    let mut rec = scene(0.5, 38).reconstruction;
    let step = SnapToProjection;
    let report = refine(
        &mut rec,
        &RefineOptions::default(),
        Some(&step),
        &mut |_: &str| {},
    )
    .unwrap();
    let (name, moved) = report.track_refinement.clone().unwrap();
    assert_eq!(name, "snap to projection");
    assert!(moved > 1000);
    // With exact observations the first bundle adjustment already starts at zero error.
    assert!(report.rounds[0].bundle_adjustments[0].initial_rms_px < 1e-6);
    // Only merges of distinct points that project within the threshold everywhere
    // add error afterwards.
    assert!(report.rounds[1].after.mean_reprojection_error_px < 0.05);

    let mut other = scene(0.5, 38).reconstruction;
    let before = other.clone();
    let err = refine(
        &mut other,
        &RefineOptions::default(),
        Some(&Failing),
        &mut |_: &str| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("failing") && err.to_string().contains("no features cached"));
    // Only the stored per-point errors were recomputed.
    assert_eq!(other.images, before.images, "a failed step moved images");
    for (id, p) in &other.points3d {
        assert_eq!(p.xyz, before.points3d[id].xyz);
        assert_eq!(p.track, before.points3d[id].track);
    }
}
