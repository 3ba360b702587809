//! The view-graph check (`geometry::view_graph`) on the exact correspondences of a
//! generated scene: every right pair is kept, and a pair whose matches point at the
//! wrong structure (a coherent shift, as a facade matched to its neighbour) is
//! dropped, while its images keep their right pairs. The right and wrong pairs are
//! known by construction (projections of the same 3D point, or not).
use std::collections::BTreeMap;

use tiepoint::geometry::view_graph::{check_view_graph, PairPoints, ViewGraphOptions};
use tiepoint::synthetic::{Scene, SceneOptions};

fn scene(seed: u64) -> Scene {
    Scene::generate(&SceneOptions {
        seed,
        pixel_noise_std: 0.5,
        // Dense as a detector-free matcher's matches: a local affine map needs
        // several matches within 5 % of the image diagonal.
        points_per_building: 20_000,
        num_ground_points: 20_000,
        ..SceneOptions::default()
    })
    .expect("scene")
}

/// Every pair of the scene with its exact correspondences, and the image sizes.
fn pairs_of(scene: &Scene) -> (Vec<PairPoints>, BTreeMap<u32, [u32; 2]>) {
    let rec = &scene.reconstruction;
    let xy = |id: u32, k: u32| rec.images[&id].points2d[k as usize].xy;
    let pairs = scene
        .correspondences
        .iter()
        .map(|(&(a, b), m)| PairPoints {
            image_id1: a,
            image_id2: b,
            points1: m.iter().map(|c| xy(a, c[0])).collect(),
            points2: m.iter().map(|c| xy(b, c[1])).collect(),
        })
        .collect();
    let sizes = rec
        .images
        .values()
        .map(|im| {
            let c = &rec.cameras[&im.camera_id];
            (im.image_id, [c.width as u32, c.height as u32])
        })
        .collect();
    (pairs, sizes)
}

#[test]
fn right_pairs_are_kept() {
    for seed in [0, 1] {
        let s = scene(seed);
        let (pairs, sizes) = pairs_of(&s);
        let report = check_view_graph(&pairs, &sizes, &ViewGraphOptions::default()).unwrap();
        assert!(report.ran);
        let dropped: Vec<_> = report
            .dropped()
            .map(|p| (p.image_id1, p.image_id2))
            .collect();
        println!(
            "seed {seed}: {} pairs, {} triangles ({} consistent), dropped {dropped:?}",
            report.pairs.len(),
            report.triangles,
            report.consistent_triangles
        );
        // A right pair can go only when no third image shares its overlap; on this
        // scene every pair is in a consistent triangle, so none may go.
        assert!(
            dropped.is_empty(),
            "seed {seed}: right pairs dropped: {dropped:?}"
        );
    }
}

#[test]
fn a_pair_matched_on_shifted_structure_is_dropped() {
    let s = scene(0);
    let (mut pairs, sizes) = pairs_of(&s);
    // The strongest pair between two ground images becomes wrong: image 2's points
    // move by a fifth of the image width, as a facade matched one bay off.
    let target = (0..pairs.len())
        .filter(|&k| !s.is_aerial(pairs[k].image_id1) && !s.is_aerial(pairs[k].image_id2))
        .max_by_key(|&k| pairs[k].points1.len())
        .expect("a ground pair");
    let shift = 0.2 * f64::from(sizes[&pairs[target].image_id2][0]);
    for p in &mut pairs[target].points2 {
        p[0] += shift;
    }
    let wrong = (pairs[target].image_id1, pairs[target].image_id2);
    let report = check_view_graph(&pairs, &sizes, &ViewGraphOptions::default()).unwrap();
    let dropped: Vec<_> = report
        .dropped()
        .map(|p| (p.image_id1, p.image_id2))
        .collect();
    println!("wrong pair {wrong:?}; dropped {dropped:?}");
    assert!(
        dropped.contains(&wrong),
        "the shifted pair {wrong:?} was kept"
    );
    let right_dropped = dropped.iter().filter(|&&p| p != wrong).count();
    assert_eq!(right_dropped, 0, "right pairs dropped: {dropped:?}");
}

#[test]
fn two_images_are_not_checked() {
    let s = scene(0);
    let (pairs, sizes) = pairs_of(&s);
    let one = vec![pairs[0].clone()];
    let report = check_view_graph(&one, &sizes, &ViewGraphOptions::default()).unwrap();
    assert!(!report.ran);
    assert_eq!(report.dropped().count(), 0);
}

#[test]
fn bad_options_are_refused() {
    let options = ViewGraphOptions {
        max_disagreement: 0.0,
        ..ViewGraphOptions::default()
    };
    let e = check_view_graph(&[], &BTreeMap::new(), &options).unwrap_err();
    assert!(e.to_string().contains("max_disagreement"), "{e}");
}
