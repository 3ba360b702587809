//! Model I/O without COLMAP where possible: format detection, exact text round trip,
//! deterministic bytes, `rigs`/`frames` files kept through a conversion, and the text
//! header comments compared with what COLMAP 3.8 writes (when `colmap` is installed).
mod support;

use support::model::synthetic_model;
use support::{path_str, run_colmap, tiepoint};
use tiepoint::colmap::camera_models::ALL_MODELS;
use tiepoint::colmap::model::{detect_format, read_model, read_model_as, write_model, ModelFormat};

#[test]
fn text_round_trip_is_exact_and_output_deterministic() {
    let root = tempfile::tempdir().unwrap();
    let rec = synthetic_model(21, &ALL_MODELS[..11], 11, 50, 0.5);
    for format in [ModelFormat::Binary, ModelFormat::Text] {
        let a = root.path().join(format!("a_{}", format.extension()));
        let b = root.path().join(format!("b_{}", format.extension()));
        write_model(&rec, &a, format, false).unwrap();
        write_model(&read_model(&a).unwrap(), &b, format, false).unwrap();
        assert_eq!(detect_format(&a).unwrap(), format);
        assert_eq!(read_model(&a).unwrap(), rec);
        for name in format.file_names() {
            assert_eq!(
                std::fs::read(a.join(&name)).unwrap(),
                std::fs::read(b.join(&name)).unwrap(),
                "{name}"
            );
        }
    }
    // Ids ascend in the text files.
    let text = std::fs::read_to_string(root.path().join("a_txt/cameras.txt")).unwrap();
    let ids: Vec<u32> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split(' ').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(ids, (1..=11).collect::<Vec<_>>());
}

#[test]
fn binary_is_preferred_when_both_formats_exist() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("m");
    let rec = synthetic_model(22, &ALL_MODELS[..1], 2, 10, 0.5);
    write_model(&rec, &dir, ModelFormat::Binary, false).unwrap();
    let mut other = rec.clone();
    other.points3d.clear();
    tiepoint::colmap::model::text::write_text(&other, &dir).unwrap();
    assert_eq!(detect_format(&dir).unwrap(), ModelFormat::Binary);
    assert_eq!(read_model(&dir).unwrap(), rec);
    assert_eq!(read_model_as(&dir, ModelFormat::Text).unwrap(), other);
}

#[test]
fn rigs_and_frames_files_are_kept() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("m");
    let rec = synthetic_model(23, &ALL_MODELS[..2], 2, 10, 0.5);
    write_model(&rec, &dir, ModelFormat::Binary, false).unwrap();
    let rigs: Vec<u8> = (0..=255u8).collect();
    std::fs::write(dir.join("rigs.bin"), &rigs).unwrap();
    std::fs::write(dir.join("frames.bin"), b"\x01\x00\x00\x00frames").unwrap();
    let read = read_model(&dir).unwrap();
    assert_eq!(
        read.extra_files.keys().collect::<Vec<_>>(),
        ["frames.bin", "rigs.bin"]
    );
    for ty in ["BIN", "TXT"] {
        let out = root.path().join(format!("out_{ty}"));
        let res = tiepoint(&[
            "model_convert",
            "--input_path",
            path_str(&dir),
            "--output_path",
            path_str(&out),
            "--output_type",
            ty,
        ]);
        assert!(
            res.status.success(),
            "{}",
            String::from_utf8_lossy(&res.stderr)
        );
        assert_eq!(std::fs::read(out.join("rigs.bin")).unwrap(), rigs);
        assert_eq!(
            std::fs::read(out.join("frames.bin")).unwrap(),
            b"\x01\x00\x00\x00frames"
        );
        // An output holding extra files can itself be overwritten.
        let res = tiepoint(&[
            "model_convert",
            "--input_path",
            path_str(&dir),
            "--output_path",
            path_str(&out),
            "--output_type",
            ty,
            "--overwrite",
        ]);
        assert!(
            res.status.success(),
            "{}",
            String::from_utf8_lossy(&res.stderr)
        );
    }
}

#[test]
fn text_header_comments_match_colmap() {
    let Some(colmap) = support::colmap() else {
        return;
    };
    let root = tempfile::tempdir().unwrap();
    let ours = root.path().join("ours");
    let rec = synthetic_model(24, &ALL_MODELS[..3], 3, 20, 0.5);
    write_model(&rec, &ours, ModelFormat::Text, false).unwrap();
    let theirs = root.path().join("theirs");
    std::fs::create_dir(&theirs).unwrap();
    run_colmap(
        &colmap,
        &[
            "model_converter",
            "--input_path",
            path_str(&ours),
            "--output_path",
            path_str(&theirs),
            "--output_type",
            "TXT",
        ],
    );
    for name in ModelFormat::Text.file_names() {
        let comments = |dir: &std::path::Path| -> Vec<String> {
            std::fs::read_to_string(dir.join(&name))
                .unwrap()
                .lines()
                .filter(|l| l.starts_with('#'))
                // The last header line holds counts and means; compare only up to the
                // first number's formatting (COLMAP prints 6 significant digits).
                .map(|l| l.split(": ").next().unwrap().to_string())
                .collect()
        };
        assert_eq!(comments(&ours), comments(&theirs), "{name}");
    }
}

#[test]
fn inconsistent_model_is_not_written() {
    let root = tempfile::tempdir().unwrap();
    let mut rec = synthetic_model(25, &ALL_MODELS[..2], 2, 10, 0.5);
    rec.points3d.values_mut().next().unwrap().track[0].point2d_idx = 10_000;
    let out = root.path().join("out");
    let err = write_model(&rec, &out, ModelFormat::Binary, false).unwrap_err();
    assert!(err.to_string().contains("2D point 10000"), "{err}");
    assert!(!out.exists());
    let mut rec = synthetic_model(25, &ALL_MODELS[..2], 2, 10, 0.5);
    rec.cameras.remove(&2);
    let err = write_model(&rec, &out, ModelFormat::Text, false).unwrap_err();
    assert!(err.to_string().contains("camera 2"), "{err}");
    assert!(!out.exists());
}

#[test]
fn newer_camera_models_are_carried_through() {
    use tiepoint::colmap::Camera;
    let root = tempfile::tempdir().unwrap();
    let mut rec = synthetic_model(26, &ALL_MODELS[..1], 2, 10, 0.5);
    for (k, model) in ALL_MODELS[11..].iter().copied().enumerate() {
        let camera_id = 100 + k as u32;
        let params = (0..model.num_params())
            .map(|i| 0.5 + i as f64 / 7.0)
            .collect();
        rec.cameras.insert(
            camera_id,
            Camera {
                camera_id,
                model,
                width: 800,
                height: 600,
                params,
            },
        );
    }
    // One image uses a newer model: statistics still come, the recomputation says why not.
    rec.images.get_mut(&2).unwrap().camera_id = 100;
    for format in [ModelFormat::Binary, ModelFormat::Text] {
        let dir = root.path().join(format.extension());
        write_model(&rec, &dir, format, false).unwrap();
        assert_eq!(read_model(&dir).unwrap(), rec);
        let res = tiepoint(&[
            "model_stats",
            "--input_path",
            path_str(&dir),
            "--format",
            "json",
        ]);
        assert!(
            res.status.success(),
            "{}",
            String::from_utf8_lossy(&res.stderr)
        );
        let json: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
        assert!(json["mean_reprojection_error_recomputed"].is_null());
        let why = json["recompute_error"].as_str().unwrap();
        assert!(why.contains("RAD_TAN_THIN_PRISM_FISHEYE"), "{why}");
        assert_eq!(json["num_cameras"], 8);
    }
}
