//! The large rendered city (`tiepoint synth --scene city_large`,
//! `RenderOptions::large`, decision 182): its cameras and geometry, without
//! rendering full images.
//!
//! - `large_city_has_its_counts_passes_the_capture_check_and_keeps_the_gsd_ratio`:
//!   seeds 0–2 at 800x600 (geometry only): 80 aerial and 120 street-level views, 9
//!   buildings with facade styles of their own, every view with at least 10 % of
//!   the facade it sees seen well by two more views, the median over the seeds of
//!   the facade GSD ratio aerial / ground inside the paper's 1.45–2.1; on seed 0
//!   every view overlapping two others or more. Prints the numbers of decision 182.
//! - `same_seed_gives_the_same_large_city`: one seed twice gives the same cameras,
//!   buildings, pixels (at 80x60) and ground truth surface; another seed others.
//! - `synth_cli_writes_the_large_city_eval_model_reads`: `tiepoint synth --scene
//!   city_large` at 80x60 writes 200 images and a `gt/` that `tiepoint eval model`
//!   reads.
mod support;

use support::tiepoint_ok;
use tiepoint::colmap::model::read_model;
use tiepoint::synthetic::render::{CityLayout, RenderOptions, RenderScene};

fn large(seed: u64) -> RenderScene {
    RenderScene::generate(&RenderOptions {
        seed,
        ..RenderOptions::large(800, 600)
    })
    .expect("large scene")
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    0.5 * (v[(n - 1) / 2] + v[n / 2])
}

#[test]
fn large_city_has_its_counts_passes_the_capture_check_and_keeps_the_gsd_ratio() {
    let mut ratios = Vec::new();
    for seed in 0..3 {
        let scene = large(seed);
        assert_eq!(scene.options.layout, CityLayout::Grid { blocks: 3 });
        let aerial = scene.cameras.iter().filter(|c| c.aerial).count();
        assert_eq!((aerial, scene.cameras.len() - aerial), (80, 120));
        assert_eq!(scene.buildings.len(), 9);
        for (i, a) in scene.buildings.iter().enumerate() {
            for b in &scene.buildings[i + 1..] {
                assert_ne!(a.style.seed, b.style.seed, "seed {seed}: shared facade key");
                assert_ne!(a.style, b.style, "seed {seed}: shared facade style");
            }
        }
        // The capture check, on every view (decision 001).
        let mut lowest = (f64::INFINITY, String::new());
        for (i, cam) in scene.cameras.iter().enumerate() {
            let share = scene.supported_share(i);
            assert!(share >= 0.10, "seed {seed} {}: {share:.3}", cam.name);
            if share < lowest.0 {
                lowest = (share, cam.name.clone());
            }
        }
        // The walk stays 1 m or more clear of the footprints (module docs).
        let nearest = scene
            .cameras
            .iter()
            .filter(|c| !c.aerial)
            .flat_map(|c| {
                let p = c.center_in_world();
                scene
                    .buildings
                    .iter()
                    .map(move |b| b.footprint_distance(&p))
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest >= 1.0,
            "seed {seed}: a street view {nearest:.2} m from a wall"
        );
        // Street views the capture check drew again.
        let unchecked = RenderScene::generate(&RenderOptions {
            seed,
            min_supported_share: 0.0,
            ..RenderOptions::large(800, 600)
        })
        .expect("unchecked");
        let redrawn = unchecked
            .cameras
            .iter()
            .zip(&scene.cameras)
            .filter(|(a, b)| a != b)
            .count();
        // The GSD of decision 180.
        let (ga, gg) = (scene.facade_gsd(true), scene.facade_gsd(false));
        let ratio = median(&ga) / median(&gg);
        eprintln!(
            "seed {seed}: facade GSD aerial median {:.1} cm, ground median {:.1} cm (range {:.1}-{:.1}), ratio {ratio:.2}; lowest capture share {:.0} % ({}); {redrawn} views drawn again; nearest wall {nearest:.2} m",
            100.0 * median(&ga),
            100.0 * median(&gg),
            100.0 * gg[0],
            100.0 * gg[gg.len() - 1],
            100.0 * lowest.0,
            lowest.1,
        );
        ratios.push(ratio);
    }
    let m = median(&ratios);
    eprintln!("median aerial/ground GSD ratio over seeds 0-2: {m:.3}");
    assert!((1.45..=2.1).contains(&m), "median ratio {m:.3}");

    // Pairs sharing visible surface (either way round), seed 0.
    let scene = large(0);
    let n = scene.cameras.len();
    let mut partners = vec![0usize; n];
    let (mut overlapping, mut over_5) = (0usize, 0usize);
    for ((a, b), share) in scene.overlaps() {
        if share > 0.0 {
            overlapping += 1;
            partners[a] += 1;
            partners[b] += 1;
        }
        if share >= 0.05 {
            over_5 += 1;
        }
    }
    let fewest = partners.iter().min().copied().unwrap_or(0);
    eprintln!(
        "seed 0: {overlapping} of {} pairs overlap, {over_5} by 5 % or more; a view overlaps {fewest} others or more",
        n * (n - 1) / 2
    );
    assert!(fewest >= 2, "a view overlaps only {fewest} others");
}

#[test]
fn same_seed_gives_the_same_large_city() {
    let tiny = |seed| {
        RenderScene::generate(&RenderOptions {
            seed,
            supersampling: 1,
            surface_spacing: 1.0,
            ..RenderOptions::large(80, 60)
        })
        .expect("tiny large scene")
    };
    let (a, b, c) = (tiny(4), tiny(4), tiny(5));
    assert_eq!(a, b);
    assert_ne!(a.buildings, c.buildings);
    assert_ne!(a.cameras, c.cameras);
    assert_eq!(a.surface_cloud(), b.surface_cloud());
    for i in [0, 79, 80, 199] {
        assert_eq!(a.render(i), b.render(i), "{}", a.cameras[i].name);
        assert_ne!(a.render(i), c.render(i), "{}", a.cameras[i].name);
    }
}

#[test]
fn synth_cli_writes_the_large_city_eval_model_reads() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("large");
    let s = out.to_str().expect("UTF-8");
    let report = tiepoint_ok(&[
        "synth",
        "--scene",
        "city_large",
        "--output_path",
        s,
        "--width",
        "80",
        "--height",
        "60",
        "--supersampling",
        "1",
    ]);
    assert!(
        report.contains("200 images (80 aerial, 120 ground)"),
        "{report}"
    );
    assert!(report.contains("9 buildings"), "{report}");
    let gt = out.join("gt");
    let model = read_model(&gt).expect("gt");
    assert_eq!(model.images.len(), 200);
    assert_eq!(model.cameras.len(), 2);
    for image in model.images.values() {
        assert!(
            out.join("images").join(&image.name).is_file(),
            "{}",
            image.name
        );
    }
    assert!(out.join("gt_surface.ply").is_file());
    let g = gt.to_str().expect("UTF-8");
    let eval = tiepoint_ok(&["eval", "model", "--input_path", g, "--gt_path", g]);
    assert!(!eval.trim().is_empty());
}
