//! Corrupt or missing input: every failure is a typed error naming the file and what
//! is wrong; the CLI exits 2 and leaves no output folder (or temporary sibling) behind.
//! Where `colmap` is installed, an unknown camera model id and missing files are shown
//! to make COLMAP 3.8 fail too, so those cases are genuinely broken rather than merely
//! unusual (COLMAP silently accepts a truncated `images.bin`; tiepoint is stricter).
mod support;

use std::path::{Path, PathBuf};

use support::model::synthetic_model;
use support::{path_str, tiepoint};
use tiepoint::colmap::camera_models::ALL_MODELS;
use tiepoint::colmap::model::{read_model, write_model, ModelError, ModelFormat};

fn good_model(root: &Path, format: ModelFormat) -> PathBuf {
    let dir = root.join("model");
    let rec = synthetic_model(3, &ALL_MODELS[..4], 4, 30, 0.5);
    write_model(&rec, &dir, format, false).unwrap();
    dir
}

/// Runs `model_convert` and `model_stats` on `input`; both must exit 2 with an error
/// naming `file`, and no output may appear.
fn assert_cli_fails(input: &Path, file: &str) {
    let parent = input.parent().unwrap();
    let before: Vec<_> = std::fs::read_dir(parent)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    let out_dir = parent.join("converted");
    for ty in ["BIN", "TXT", "PLY"] {
        let res = tiepoint(&[
            "model_convert",
            "--input_path",
            path_str(input),
            "--output_path",
            path_str(&out_dir),
            "--output_type",
            ty,
        ]);
        let stderr = String::from_utf8_lossy(&res.stderr);
        assert_eq!(res.status.code(), Some(2), "{ty}: {stderr}");
        assert!(
            stderr.contains(file),
            "{ty}: error does not name {file}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!out_dir.exists(), "{ty}: output folder left behind");
    }
    let after: Vec<_> = std::fs::read_dir(parent)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(before, after, "something was left beside the output");
    let res = tiepoint(&["model_stats", "--input_path", path_str(input)]);
    assert_eq!(res.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&res.stderr).contains(file));
}

/// COLMAP itself must refuse (or crash on) the same input.
fn assert_colmap_rejects(input: &Path) {
    let Some(colmap) = support::colmap() else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let res = std::process::Command::new(colmap)
        .args([
            "model_converter",
            "--input_path",
            path_str(input),
            "--output_path",
            path_str(out.path()),
            "--output_type",
            "TXT",
        ])
        .env("QT_QPA_PLATFORM", "offscreen")
        .output()
        .unwrap();
    assert!(!res.status.success(), "colmap accepted {}", input.display());
}

#[test]
fn truncated_images_bin() {
    let root = tempfile::tempdir().unwrap();
    let dir = good_model(root.path(), ModelFormat::Binary);
    let path = dir.join("images.bin");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 13]).unwrap();
    let err = read_model(&dir).unwrap_err();
    // Cut inside the last image's 2D points: its point count no longer fits.
    assert!(
        matches!(err, ModelError::ImpossibleCount { ref path, .. } if path.ends_with("images.bin")),
        "{err}"
    );
    assert!(err.to_string().contains("truncated"), "{err}");
    // (COLMAP 3.8 itself reads this file without complaint, so it is no oracle here.)
    assert_cli_fails(&dir, "images.bin");
    // A single SIMPLE_PINHOLE camera (24-byte header, three doubles) cut in its
    // third parameter: the count fits, the field does not.
    let cameras = dir.join("cameras.bin");
    let mut bytes = std::fs::read(&cameras).unwrap();
    bytes[..8].copy_from_slice(&1u64.to_le_bytes());
    bytes.truncate(8 + 24 + 20);
    std::fs::write(&cameras, &bytes).unwrap();
    let err = read_model(&dir).unwrap_err();
    assert!(
        matches!(
            err,
            ModelError::Truncated {
                offset: 48,
                needed: 8,
                available: 4,
                ..
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string().contains("cameras.bin")
            && err.to_string().contains("parameters of camera 1"),
        "{err}"
    );
    assert_cli_fails(&dir, "cameras.bin");
}

#[test]
fn garbage_points3d_bin() {
    let root = tempfile::tempdir().unwrap();
    let dir = good_model(root.path(), ModelFormat::Binary);
    let mut rng = tiepoint::util::rng::Rng::new(11);
    let garbage: Vec<u8> = (0..5000).map(|_| rng.below(256) as u8).collect();
    std::fs::write(dir.join("points3D.bin"), garbage).unwrap();
    let err = read_model(&dir).unwrap_err();
    assert!(err.to_string().contains("points3D.bin"), "{err}");
    assert!(
        matches!(
            err,
            ModelError::ImpossibleCount { .. }
                | ModelError::Truncated { .. }
                | ModelError::Invalid { .. }
        ),
        "{err}"
    );
    assert_cli_fails(&dir, "points3D.bin");
}

#[test]
fn impossible_count_is_refused_before_allocating() {
    let root = tempfile::tempdir().unwrap();
    let dir = good_model(root.path(), ModelFormat::Binary);
    let path = dir.join("cameras.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let err = read_model(&dir).unwrap_err();
    assert!(
        matches!(
            err,
            ModelError::ImpossibleCount {
                count: u64::MAX,
                ..
            }
        ),
        "{err}"
    );
    assert_cli_fails(&dir, "cameras.bin");
    // A huge 2D point count inside images.bin: id u32, 7 doubles, camera u32, name.
    let dir2 = good_model(&root.path().join("second"), ModelFormat::Binary);
    let path = dir2.join("images.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    let name_end = 8
        + 4
        + 56
        + 4
        + bytes[8 + 4 + 56 + 4..]
            .iter()
            .position(|&b| b == 0)
            .unwrap()
        + 1;
    bytes[name_end..name_end + 8].copy_from_slice(&(1u64 << 60).to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let err = read_model(&dir2).unwrap_err();
    assert!(
        matches!(err, ModelError::ImpossibleCount { count, .. } if count == 1 << 60),
        "{err}"
    );
}

#[test]
fn unknown_camera_model_id_and_name() {
    let root = tempfile::tempdir().unwrap();
    let dir = good_model(root.path(), ModelFormat::Binary);
    let path = dir.join("cameras.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    // First camera record: u64 count, then u32 camera_id, then i32 model_id.
    bytes[12..16].copy_from_slice(&99i32.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let err = read_model(&dir).unwrap_err();
    assert!(
        matches!(err, ModelError::UnknownCameraModel { camera_id: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("99"), "{err}");
    assert_cli_fails(&dir, "cameras.bin");
    assert_colmap_rejects(&dir);

    let txt_root = root.path().join("txt");
    let dir = good_model(&txt_root, ModelFormat::Text);
    let path = dir.join("cameras.txt");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("SIMPLE_RADIAL", "SIMPLE_RADIAL_X");
    std::fs::write(&path, text).unwrap();
    let err = read_model(&dir).unwrap_err();
    assert!(
        matches!(err, ModelError::UnknownCameraModel { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("SIMPLE_RADIAL_X"), "{err}");
    assert_cli_fails(&dir, "cameras.txt");
}

#[test]
fn bad_number_in_points3d_txt_names_the_line() {
    let root = tempfile::tempdir().unwrap();
    let dir = good_model(root.path(), ModelFormat::Text);
    let path = dir.join("points3D.txt");
    let mut lines: Vec<String> = std::fs::read_to_string(&path)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    lines[5] = lines[5].replacen(' ', " x1.5", 1);
    std::fs::write(&path, lines.join("\n")).unwrap();
    let err = read_model(&dir).unwrap_err();
    assert!(matches!(err, ModelError::Parse { line: 6, .. }), "{err}");
    assert_cli_fails(&dir, "points3D.txt");
}

#[test]
fn missing_files() {
    let root = tempfile::tempdir().unwrap();
    let dir = good_model(root.path(), ModelFormat::Binary);
    std::fs::remove_file(dir.join("points3D.bin")).unwrap();
    let err = read_model(&dir).unwrap_err();
    match &err {
        ModelError::MissingFiles { missing, .. } => assert_eq!(missing, "points3D.bin"),
        other => panic!("{other}"),
    }
    assert_cli_fails(&dir, "points3D.bin");
    assert_colmap_rejects(&dir);
    let nowhere = root.path().join("does_not_exist");
    let res = tiepoint(&["model_stats", "--input_path", path_str(&nowhere)]);
    assert_eq!(res.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&res.stderr).contains("does_not_exist"));
}

#[test]
fn existing_output_is_never_damaged() {
    let root = tempfile::tempdir().unwrap();
    let dir = good_model(root.path(), ModelFormat::Binary);
    let out = root.path().join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.md"), b"mine").unwrap();
    let args = [
        "model_convert",
        "--input_path",
        path_str(&dir),
        "--output_path",
        path_str(&out),
        "--output_type",
        "TXT",
    ];
    let res = tiepoint(&args);
    assert_eq!(res.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&res.stderr).contains("--overwrite"));
    // Even with --overwrite a folder holding a non-model file is refused.
    let mut with_overwrite = args.to_vec();
    with_overwrite.push("--overwrite");
    let res = tiepoint(&with_overwrite);
    assert_eq!(res.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&res.stderr).contains("notes.md"));
    assert_eq!(std::fs::read(out.join("notes.md")).unwrap(), b"mine");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1);
    // A folder with only model files is replaced with --overwrite, refused without.
    std::fs::remove_file(out.join("notes.md")).unwrap();
    assert!(tiepoint(&args).status.success(), "empty folder is fine");
    assert_eq!(tiepoint(&args).status.code(), Some(2));
    let res = tiepoint(&with_overwrite);
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert_eq!(read_model(&out).unwrap(), read_model(&dir).unwrap());
    // Nothing but `model` and `out` is in the parent: no temporary siblings.
    let mut names: Vec<_> = std::fs::read_dir(root.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["model", "out"]);
}
