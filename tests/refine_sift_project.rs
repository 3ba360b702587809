//! `tiepoint refine` on a project COLMAP made on its own: `colmap feature_extractor`
//! (SIFT), `exhaustive_matcher` and `mapper` on a small rendered scene, no tiepoint
//! match store. Refine runs its default rounds, patch track refinement and
//! `--intrinsics auto` included, and:
//! - leaves the database and the input model byte for byte as they were;
//! - moves SIFT's observations (the patch step works on any keypoints), records the
//!   intrinsics decision in `--stats_path`, and lowers the reprojection error;
//! - puts every registered camera within the tolerance below of the renderer's ground
//!   truth after a similarity alignment, and no worse on average than the mapper did.
//!
//! Scene: 10 oblique aerial views of the rendered block (45 m altitude, 45° from
//! nadir, headings all round), 640x480; SIFT matches aerial views among themselves
//! (the street-level views are left out: SIFT's aerial-ground pairs are what tiepoint
//! is for, not what this test is about). Tolerance: 0.45 m, 1 % of the 45 m flying
//! height, far below the 10–40 m by which a wrongly placed view is off.
mod support;

use std::path::{Path, PathBuf};

use serde_json::Value;
use support::{colmap, path_str, run_colmap, tiepoint_ok};
use tiepoint::synthetic::render::{write_scene_files, RenderOptions, RenderScene};

const TOLERANCE_M: f64 = 0.45;

fn files_of(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect();
    out.sort();
    out
}

fn eval(model: &Path, gt: &Path) -> Value {
    let text = tiepoint_ok(&[
        "eval",
        "model",
        "--input_path",
        path_str(model),
        "--gt_path",
        path_str(gt),
        "--format",
        "json",
    ]);
    let start = text.find('{').expect("JSON output");
    serde_json::from_str(text[start..].trim()).expect("eval model JSON")
}

#[test]
fn refine_runs_on_a_colmap_sift_project_and_leaves_it_intact() {
    let Some(colmap) = colmap() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let options = RenderOptions {
        seed: 4,
        width: 640,
        height: 480,
        supersampling: 2,
        num_aerial: 10,
        num_ground: 0,
        aerial_focal: 640.0,
        min_supported_share: 0.0,
        ..RenderOptions::default()
    };
    let scene = RenderScene::generate(&options).expect("scene");
    write_scene_files(&scene, dir, |_, _| {}).expect("render");
    let images = dir.join("images");
    let gt = dir.join("gt");
    let db = dir.join("sift.db");
    let sparse = dir.join("sparse");
    std::fs::create_dir_all(&sparse).unwrap();
    let (db_s, images_s) = (path_str(&db), path_str(&images));
    run_colmap(
        &colmap,
        &[
            "feature_extractor",
            "--database_path",
            db_s,
            "--image_path",
            images_s,
            "--ImageReader.single_camera",
            "1",
            "--SiftExtraction.use_gpu",
            "0",
        ],
    );
    run_colmap(
        &colmap,
        &[
            "exhaustive_matcher",
            "--database_path",
            db_s,
            "--SiftMatching.use_gpu",
            "0",
        ],
    );
    run_colmap(
        &colmap,
        &[
            "mapper",
            "--database_path",
            db_s,
            "--image_path",
            images_s,
            "--output_path",
            path_str(&sparse),
        ],
    );
    let input = sparse.join("0");
    let before = eval(&input, &gt);
    let registered = before["statistics"]["num_registered_images"]
        .as_u64()
        .unwrap();
    assert!(
        registered >= 6,
        "COLMAP SIFT registered only {registered} of 10 views: {before}"
    );

    let db_bytes = std::fs::read(&db).unwrap();
    let model_files = files_of(&input);
    let refined = dir.join("refined");
    let stats_path = dir.join("refine.json");
    let log = tiepoint_ok(&[
        "refine",
        "--database_path",
        db_s,
        "--image_path",
        images_s,
        "--input_path",
        path_str(&input),
        "--output_path",
        path_str(&refined),
        "--stats_path",
        path_str(&stats_path),
    ]);
    println!("{log}");
    assert_eq!(
        std::fs::read(&db).unwrap(),
        db_bytes,
        "the database changed"
    );
    assert_eq!(files_of(&input), model_files, "the input model changed");

    let stats: Value = serde_json::from_slice(&std::fs::read(&stats_path).unwrap()).unwrap();
    let moved = stats["track_refinement"][1].as_u64().unwrap();
    assert!(moved > 0, "patch track refinement moved nothing: {stats}");
    let candidates = stats["intrinsics"]["candidates"].as_array().unwrap();
    assert_eq!(candidates.len(), 3, "{stats}");
    let input_error = stats["input"]["mean_reprojection_error_px"]
        .as_f64()
        .unwrap();
    let final_error = stats["rounds"][1]["after"]["mean_reprojection_error_px"]
        .as_f64()
        .unwrap();
    assert!(final_error < input_error, "{input_error} -> {final_error}");

    let after = eval(&refined, &gt);
    println!(
        "before: {}\nafter: {}",
        before["position_error"], after["position_error"]
    );
    assert_eq!(
        after["statistics"]["num_registered_images"]
            .as_u64()
            .unwrap(),
        registered
    );
    let mean_before = before["position_error"]["mean"].as_f64().unwrap();
    let mean_after = after["position_error"]["mean"].as_f64().unwrap();
    let max_after = after["position_error"]["max"].as_f64().unwrap();
    assert!(
        max_after < TOLERANCE_M,
        "a camera {max_after} m off: {after}"
    );
    // No worse than the mapper, up to a tenth of a millimetre of noise.
    assert!(
        mean_after <= mean_before + 1e-4,
        "refine moved the cameras away from the truth: {mean_before} -> {mean_after}"
    );
}
