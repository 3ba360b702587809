//! `--intrinsics auto` ([`tiepoint::refine::intrinsics`]) on the shared synthetic
//! generator's scenes, where the true intrinsics are known:
//! 1. the true principal points are off the image centres and the model starts with
//!    them at the centres (as COLMAP's mapper leaves them): auto frees them, and the
//!    cameras come out as close to the truth as with `all` and closer than with
//!    `focal`;
//! 2. the model starts at the true intrinsics: freeing anything only fits noise, so
//!    auto must not free the principal point (cross-validation that scored the fit
//!    points themselves would always prefer the richer model and fail here);
//! 3. the focal lengths start 1 % off: auto frees at least focal and distortion.
//!
//! The expected choices follow from the construction of each scene, not from the
//! code under test; the camera errors are measured against the generator's truth.
mod support;

use support::ba::{aligned_centre_errors, perturb, scene};
use tiepoint::colmap::Reconstruction;
use tiepoint::refine::ba::{bundle_adjust, BaOptions};
use tiepoint::refine::intrinsics::{choose_intrinsics, IntrinsicsDecision, IntrinsicsMode};

const SIGMA: f64 = 0.5;

fn decide(start: &Reconstruction) -> IntrinsicsDecision {
    let decision = choose_intrinsics(start, &BaOptions::default(), &mut |_| {}).unwrap();
    for line in decision.lines() {
        println!("{line}");
    }
    decision
}

/// Mean camera-centre error after bundle adjustment of `start` with `mode`'s flags.
fn centre_error(start: &Reconstruction, gt: &Reconstruction, mode: IntrinsicsMode) -> f64 {
    let (focal, principal_point) = mode.flags().unwrap();
    let mut rec = start.clone();
    bundle_adjust(
        &mut rec,
        &BaOptions {
            refine_intrinsics: focal,
            refine_principal_point: principal_point,
            ..BaOptions::default()
        },
    )
    .unwrap();
    aligned_centre_errors(&rec, gt).0
}

#[test]
fn off_centre_principal_points_are_freed_and_recovered() {
    let s = scene(SIGMA, 21);
    let gt = &s.reconstruction;
    let mut start = gt.clone();
    perturb(&mut start, 22, 0.05, 0.02, 0.01);
    // The truth is 2 % of the width right and 1.5 % of the height up of where the
    // model starts (the image centre).
    for camera in start.cameras.values_mut() {
        let idx = camera.model.principal_point_idxs().unwrap().to_vec();
        camera.params[idx[0]] -= 0.02 * camera.width as f64;
        camera.params[idx[1]] += 0.015 * camera.height as f64;
    }
    let decision = decide(&start);
    assert_eq!(decision.chosen, IntrinsicsMode::All, "{decision:?}");
    assert!(decision.refine_intrinsics && decision.refine_principal_point);
    let focal = centre_error(&start, gt, IntrinsicsMode::Focal);
    let all = centre_error(&start, gt, IntrinsicsMode::All);
    println!("centre error: focal {focal:.4} m, all {all:.4} m");
    assert!(
        all < 0.5 * focal,
        "freeing the principal point did not help: {all} vs {focal}"
    );
}

#[test]
fn true_intrinsics_keep_the_principal_point() {
    for seed in [31, 33] {
        let s = scene(SIGMA, seed);
        let gt = &s.reconstruction;
        let mut start = gt.clone();
        perturb(&mut start, seed + 1, 0.05, 0.02, 0.01);
        let decision = decide(&start);
        assert!(
            !decision.refine_principal_point,
            "seed {seed}: principal point freed although it starts at the truth: {decision:?}"
        );
        // Every candidate was scored on every point.
        assert_eq!(decision.candidates.len(), 3);
        assert!(decision.points > 1000);
    }
}

#[test]
fn focal_lengths_one_percent_off_are_freed() {
    let s = scene(SIGMA, 41);
    let gt = &s.reconstruction;
    let mut start = gt.clone();
    perturb(&mut start, 42, 0.05, 0.02, 0.01);
    for camera in start.cameras.values_mut() {
        for &i in camera.model.focal_length_idxs().unwrap() {
            camera.params[i] *= 1.01;
        }
    }
    let decision = decide(&start);
    assert!(decision.refine_intrinsics, "{decision:?}");
    let fixed = centre_error(&start, gt, IntrinsicsMode::Fixed);
    let chosen = centre_error(&start, gt, decision.chosen);
    println!("centre error: fixed {fixed:.4} m, chosen {chosen:.4} m");
    assert!(chosen < fixed);
}
