//! `tiepoint match --device`: the GPU path through the whole command against the CPU
//! path, and what a build without the `gpu` feature does with the option.
//!
//! With the feature (`cargo test --release --features gpu --test gpu_match_cli`, on
//! Mesa's software Vulkan where no GPU exists: `apt-get install -y mesa-vulkan-drivers`
//! and a writable `XDG_RUNTIME_DIR`), the same images are matched with `--device cpu`
//! and `--device gpu` into two databases. Tolerances (the backbone and fine head
//! agree within 1e-3 of the output's magnitude, coarse match sets but for ties, see
//! `tests/gpu_matcher.rs`):
//! - cameras and images: identical rows;
//! - per pair: match and verified-inlier counts within 2 % (+2) of the CPU's;
//! - keypoints: every GPU keypoint of an image within 0.05 px of a CPU keypoint of
//!   the same image, for at least 98 % of them (a coarse tie can move a match to a
//!   neighbouring cell, 8 px away).
//! Measured on lavapipe (4 images, rotation search): identical keypoint, match and
//! inlier counts, every keypoint within 0.05 px. A run that finds no adapter fails (`--device gpu` is an error then); the test prints
//! the adapter line the command printed.
//!
//! Both runs match the images as they are (`--rotation none --scale none`): the
//! searches only add matches of the same kernels on other canvases, at a cost
//! software Vulkan pays many times over.
//!
//! Without the feature: `--device gpu` exits 2 naming the missing feature, and
//! `--device auto` runs on the CPU and says so.
//!
//! Needs the XFeat weights; missing, the tests fail under `CI=true`, else print a
//! notice and return.
mod support;

use std::path::Path;
use std::process::{Command, Output};

use support::reliability::scene_crops;

fn images(dir: &Path, count: usize) -> std::path::PathBuf {
    let images = dir.join("images");
    std::fs::create_dir(&images).unwrap();
    for (k, c) in scene_crops(31, count).iter().enumerate() {
        c.save(images.join(format!("im_{k:02}.png"))).unwrap();
    }
    images
}

fn run_match(db: &Path, images: &Path, device: &str) -> Output {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let dir = std::env::temp_dir().join("tiepoint-xdg-runtime");
        std::fs::create_dir_all(&dir).unwrap();
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
    Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .arg("match")
        .arg("--database_path")
        .arg(db)
        .arg("--image_path")
        .arg(images)
        .args([
            "--max_image_size",
            "256",
            "--rotation",
            "none",
            "--scale",
            "none",
            "--device",
            device,
        ])
        .output()
        .expect("spawning tiepoint")
}

#[cfg(not(feature = "gpu"))]
#[test]
fn without_the_gpu_feature_gpu_is_an_error_and_auto_is_the_cpu() {
    if support::weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = images(dir.path(), 2);
    let db = dir.path().join("gpu.db");
    let out = run_match(&db, &images, "gpu");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--device gpu") && stderr.contains("--features gpu"),
        "{stderr}"
    );
    assert!(
        !db.exists(),
        "a failed --device gpu run created {}",
        db.display()
    );

    let db = dir.path().join("auto.db");
    let out = run_match(&db, &images, "auto");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(
        stderr.lines().any(|l| l == "device: CPU"),
        "no device line: {stderr}"
    );
}

#[cfg(feature = "gpu")]
#[test]
fn device_gpu_writes_what_device_cpu_writes() {
    use tiepoint::colmap::database::Database;

    if support::weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = images(dir.path(), 3);
    let cpu_db = dir.path().join("cpu.db");
    let gpu_db = dir.path().join("gpu.db");
    let out = run_match(&cpu_db, &images, "cpu");
    let cpu_log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(0), "{cpu_log}");
    assert!(cpu_log.lines().any(|l| l == "device: CPU"), "{cpu_log}");
    let t = std::time::Instant::now();
    let out = run_match(&gpu_db, &images, "gpu");
    let gpu_log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(0),
        "--device gpu failed (no adapter? install mesa-vulkan-drivers): {gpu_log}"
    );
    let device_line = gpu_log
        .lines()
        .find(|l| l.starts_with("device: GPU"))
        .unwrap_or_else(|| panic!("no GPU device line: {gpu_log}"));
    eprintln!("{device_line} ({:.1} s)", t.elapsed().as_secs_f64());

    let (cpu, gpu) = (
        Database::open_read_only(&cpu_db).unwrap(),
        Database::open_read_only(&gpu_db).unwrap(),
    );
    assert_eq!(cpu.cameras().unwrap(), gpu.cameras().unwrap(), "cameras");
    let cpu_images = cpu.images().unwrap();
    assert_eq!(cpu_images, gpu.images().unwrap(), "images");
    assert_eq!(cpu_images.len(), 3);

    let (mut near, mut total) = (0usize, 0usize);
    for im in &cpu_images {
        let kc = cpu.keypoints(im.image_id).unwrap().expect("cpu keypoints");
        let kg = gpu.keypoints(im.image_id).unwrap().expect("gpu keypoints");
        let xy = |k: &tiepoint::colmap::database::Keypoints| -> Vec<[f32; 2]> {
            (0..k.rows()).filter_map(|i| k.xy(i)).collect()
        };
        let (pc, pg) = (xy(&kc), xy(&kg));
        for p in &pg {
            total += 1;
            let d = pc
                .iter()
                .map(|q| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt())
                .fold(f32::INFINITY, f32::min);
            if d <= 0.05 {
                near += 1;
            }
        }
        eprintln!("{}: {} CPU, {} GPU keypoints", im.name, pc.len(), pg.len());
    }
    eprintln!("GPU keypoints within 0.05 px of a CPU keypoint: {near} of {total}");
    assert!(total > 0);
    assert!(
        near as f64 >= 0.98 * total as f64,
        "only {near} of {total} GPU keypoints within 0.05 px of a CPU keypoint"
    );

    let within = |c: usize, g: usize| (c as f64 - g as f64).abs() <= 0.02 * c as f64 + 2.0;
    let cpu_geo = cpu.all_two_view_geometries().unwrap();
    let gpu_geo = gpu.all_two_view_geometries().unwrap();
    assert_eq!(
        cpu_geo.iter().map(|(p, _)| *p).collect::<Vec<_>>(),
        gpu_geo.iter().map(|(p, _)| *p).collect::<Vec<_>>(),
        "verified pairs"
    );
    assert_eq!(cpu_geo.len(), 3);
    for ((pair, gc), (_, gg)) in cpu_geo.iter().zip(&gpu_geo) {
        let mc = cpu.matches(pair.0, pair.1).unwrap().map_or(0, |m| m.len());
        let mg = gpu.matches(pair.0, pair.1).unwrap().map_or(0, |m| m.len());
        let (ic, ig) = (gc.inlier_matches.len(), gg.inlier_matches.len());
        eprintln!("pair {pair:?}: matches {mc} CPU / {mg} GPU, inliers {ic} / {ig}");
        assert!(
            within(mc, mg),
            "pair {pair:?}: {mc} CPU vs {mg} GPU matches"
        );
        assert!(
            within(ic, ig),
            "pair {pair:?}: {ic} CPU vs {ig} GPU inliers"
        );
        assert_eq!(gc.config, gg.config, "pair {pair:?}: configuration");
    }
}
