//! Helpers every test binary may share: the CI rule for missing tools and data,
//! locating `colmap`, `sqlite3` and the XFeat weights, running `colmap` headless and
//! tiepoint's binary, and reading numbers out of `colmap model_analyzer`; and, in
//! submodules, what groups of tests share:
//! - [`ba`]: seeded synthetic scenes, perturbations and camera-centre errors for the
//!   bundle-adjustment and refinement tests;
//! - [`model`]: a seeded hand-made sparse model for the `model_*` tests;
//! - [`pycolmap`]: the cached Python environment with pycolmap 4.2.1 for the
//!   `pycolmap_*` tests;
//! - [`reliability`]: database integrity checks, table dumps, peak memory and
//!   seeded overlapping test images for the `reliability_*` and `gpu_*` tests;
//! - [`texture`]: a smooth value-noise texture with an analytic correspondence for
//!   the matcher tests.
//!
//! The CI rule (docs/conventions.md, "Tests and data"): a test that needs `colmap`,
//! the weights or another tool that is missing FAILS when the environment variable
//! `CI` is `true`; otherwise it prints a notice and checks nothing more. `colmap` is
//! Debian's COLMAP 3.8 and `sqlite3` Debian's CLI (`apt-get install -y colmap
//! sqlite3`); the weights come from `colmap_scripts/setup.sh`.
//!
//! Each test binary that uses it declares `mod support;`.
#![allow(dead_code)]

pub mod ba;
pub mod model;
pub mod pycolmap;
pub mod reliability;
pub mod texture;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Whether `CI` is `true`: missing tools and data are then failures.
pub fn under_ci() -> bool {
    std::env::var("CI").as_deref() == Ok("true")
}

/// Applies the CI rule to something the test needs and does not have: panics under
/// `CI=true`, else prints a notice naming what is missing (and returns).
pub fn missing(what: &str, how_to_get_it: &str) {
    unavailable(&format!("{what} is missing ({how_to_get_it})"));
}

/// The CI rule for a prerequisite that failed for another reason (`why`): panics
/// under `CI=true`, else prints a notice (and returns).
pub fn unavailable(why: &str) {
    if under_ci() {
        panic!("{why}; CI=true requires it");
    }
    eprintln!("notice: {why}; skipping (set CI=true to fail)");
}

/// A program on PATH, or `None` (after [`missing`]'s notice) when it is absent.
pub fn find_program(name: &str) -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|p| p.join(name))
            .find(|p| p.is_file())
    });
    if found.is_none() {
        missing(
            &format!("{name} (not on PATH)"),
            &format!("apt-get install -y {name}"),
        );
    }
    found
}

/// The `colmap` binary, or `None` when it is missing outside CI.
pub fn colmap() -> Option<PathBuf> {
    find_program("colmap")
}

/// The `sqlite3` CLI, or `None` when it is missing outside CI.
pub fn sqlite3() -> Option<PathBuf> {
    find_program("sqlite3")
}

/// Where Debian's `opencv-doc` puts OpenCV's sample images (graf, the chessboard
/// stereo pairs).
pub const OPENCV_DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

/// The folder [`OPENCV_DATA`] when it holds every file of `names`, or `None` (after
/// [`missing`]'s notice).
pub fn opencv_images(names: &[&str]) -> Option<&'static Path> {
    let dir = Path::new(OPENCV_DATA);
    match names.iter().find(|n| !dir.join(n).is_file()) {
        None => Some(dir),
        Some(n) => {
            missing(
                &format!("{OPENCV_DATA}/{n}"),
                "apt-get install -y opencv-doc",
            );
            None
        }
    }
}

/// tiepoint's cache folder: `$TIEPOINT_CACHE`, else `~/.cache/tiepoint` (the
/// temporary folder standing in for a missing `HOME`).
pub fn cache_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("TIEPOINT_CACHE") {
        return PathBuf::from(dir);
    }
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    home.join(".cache").join("tiepoint")
}

/// The XFeat weights as the binary finds them, or `None` when missing outside CI.
pub fn weights() -> Option<PathBuf> {
    match tiepoint::matcher::weights_path::resolve_weights(None) {
        Ok(p) if p.is_file() => Some(p),
        Ok(p) => {
            missing(
                &format!("the XFeat weights ({})", p.display()),
                "colmap_scripts/setup.sh",
            );
            None
        }
        Err(e) => {
            missing(
                &format!("the XFeat weights: {e}"),
                "colmap_scripts/setup.sh",
            );
            None
        }
    }
}

/// stdout and stderr of a finished program, together.
pub fn output_text(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr)
}

/// Runs `colmap ARGS` headless (`QT_QPA_PLATFORM=offscreen`); panics with its log
/// when it fails.
pub fn run_colmap(colmap: &Path, args: &[&str]) -> Output {
    let out = Command::new(colmap)
        .args(args)
        .env("QT_QPA_PLATFORM", "offscreen")
        .output()
        .expect("spawning colmap");
    assert!(
        out.status.success(),
        "colmap {args:?} failed ({}):\n{}",
        out.status,
        output_text(&out)
    );
    out
}

/// [`run_colmap`], returning stdout and stderr together.
pub fn run_colmap_text(colmap: &Path, args: &[&str]) -> String {
    output_text(&run_colmap(colmap, args))
}

/// Runs tiepoint's binary with `args` (whatever its exit status).
pub fn tiepoint(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .args(args)
        .output()
        .expect("spawning tiepoint")
}

/// Runs tiepoint's binary with `args`; panics with its log unless it exits 0.
pub fn tiepoint_ok(args: &[&str]) -> String {
    let out = tiepoint(args);
    assert!(
        out.status.success(),
        "tiepoint {args:?} failed ({}):\n{}",
        out.status,
        output_text(&out)
    );
    output_text(&out)
}

/// A test path as `&str` (the temp folders are UTF-8).
pub fn path_str(p: &Path) -> &str {
    p.to_str().expect("UTF-8 test path")
}

/// The number after `label` in `colmap model_analyzer`'s output (e.g. "Mean
/// reprojection error: 0.000015px" with label "Mean reprojection error:").
pub fn analyzer_value(text: &str, label: &str) -> f64 {
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with(label))
        .unwrap_or_else(|| panic!("no `{label}` in model_analyzer output:\n{text}"));
    let value = line[line.find(label).map(|i| i + label.len()).unwrap_or(0)..]
        .trim()
        .trim_end_matches("px");
    value.parse().unwrap_or_else(|e| panic!("`{line}`: {e}"))
}

/// The pair records (`<store>/pairs/*.json`) of a match store, in file-name order.
/// The feature maps a match store holds, as (image name, network size, orientation k,
/// magnification), read from each `features/*.feat` file's key (`src/matcher/store.rs`:
/// magic, key length, key `v<version>\0name\0bytes\0mtime\0size\0k\0weights[\0x<m>]`).
pub fn stored_feature_maps(store: &Path) -> Vec<(String, u32, u8, u32)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(store.join("features")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "feat") {
            continue;
        }
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"TPFEAT01", "{}", path.display());
        let len = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
        let key = std::str::from_utf8(&bytes[12..12 + len]).unwrap();
        let fields: Vec<&str> = key.split('\0').collect();
        let magnification = fields
            .get(7)
            .map_or(1, |m| m.trim_start_matches('x').parse().unwrap());
        out.push((
            fields[1].to_owned(),
            fields[4].parse().unwrap(),
            fields[5].parse().unwrap(),
            magnification,
        ));
    }
    out.sort();
    out
}

pub fn pair_records(store: &Path) -> Vec<serde_json::Value> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(store.join("pairs"))
        .unwrap_or_else(|e| panic!("{}: {e}", store.join("pairs").display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    paths.sort();
    paths
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).unwrap();
            serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        })
        .collect()
}

/// A small rendered aerial-ground scene (`tiepoint synth`, seed 3, one ray a pixel)
/// of `num_aerial` + `num_ground` images of `width`×`height` under `dir/scene`;
/// returns its image folder (subfolders `aerial/` and `ground/`).
pub fn small_city_scene(dir: &Path, size: [u32; 2], num_aerial: u32, num_ground: u32) -> PathBuf {
    let out = dir.join("scene");
    let text = |v: u32| v.to_string();
    tiepoint_ok(&[
        "synth",
        "--output_path",
        path_str(&out),
        "--seed",
        "3",
        "--width",
        &text(size[0]),
        "--height",
        &text(size[1]),
        "--supersampling",
        "1",
        "--num_aerial",
        &text(num_aerial),
        "--num_ground",
        &text(num_ground),
    ]);
    out.join("images")
}

/// The render options of a small aerial-ground scene `colmap mapper` reconstructs
/// from tiepoint's matches in about a minute on 2 cores: 12 aerial views with a
/// wider lens and 2 street-level ones at 480x360.
pub fn mappable_scene_options() -> tiepoint::synthetic::render::RenderOptions {
    tiepoint::synthetic::render::RenderOptions {
        seed: 0,
        width: 480,
        height: 360,
        supersampling: 2,
        num_aerial: 12,
        num_ground: 2,
        aerial_focal: 480.0,
        aerial_tilt_deg: 20.0,
        aerial_max_roll_deg: 10.0,
        min_supported_share: 0.0,
        ..tiepoint::synthetic::render::RenderOptions::default()
    }
}
