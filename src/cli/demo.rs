//! `tiepoint demo`: the aerial-ground comparison in one command.
//!
//! Steps (progress on stderr, one line per step):
//! 1. render the seeded scene ([`crate::synthetic::render`]) into `WS/scene/`;
//! 2. COLMAP SIFT: `feature_extractor` (one camera per folder, i.e. one for the aerial
//!    and one for the ground images, CPU), `exhaustive_matcher`, `mapper`, in `WS/sift/`;
//! 3. tiepoint: the database gets the same two cameras (SIMPLE_RADIAL, focal
//!    1.2·max(w, h), principal point at the centre — what `feature_extractor` creates
//!    without EXIF), then `tiepoint match` (exhaustive pairs, `--max_image_size` = the
//!    image size), a first `colmap mapper` pass on the strongest pairs
//!    ([`STRONG_PASS_OPTIONS`], into `WS/tiepoint/strong/`), `tiepoint prune_pairs`
//!    against its models (into `WS/tiepoint/pruned.db`), `colmap mapper` on the pruned
//!    copy (into `WS/tiepoint/second/`), `tiepoint prune_pairs --reverify_max_error 2`
//!    against that model (into `WS/tiepoint/reverified.db`), `colmap mapper` on the
//!    re-verified copy (into `WS/tiepoint/sparse/`), `tiepoint refine`, in
//!    `WS/tiepoint/`;
//! 4. both methods' largest models evaluated against the ground truth (camera centres
//!    aligned by a similarity, position and rotation errors, cloud-to-cloud distance
//!    to `gt_surface.ply`), one table on stdout, `WS/report.md`, `WS/matches.png` and
//!    `WS/cameras_top.png`.
//!
//! Decisions: both methods get the same images and the same camera grouping. SIFT's
//! `mapper` runs with COLMAP's defaults (the baseline). tiepoint maps three times.
//! - Dense matching gives wrong pairs (windows of one facade matched to the next, one
//!   bay off) a few hundred verified matches: with COLMAP's defaults, tiepoint's 276
//!   pairs on seed 0 included about 200 wrong ones with 15–195 verified matches each,
//!   and the mapper built one model of 23 images with most poses wrong.
//! - First pass, [`STRONG_PASS_OPTIONS`]: only pairs of 300 or more verified matches.
//!   On seeds 0 and 1 none of those is wrong, and the first-pass models are right.
//! - `tiepoint prune_pairs` drops the pairs whose verified matches lie more than 4 px
//!   (median) off the epipolar lines of a first-pass model (seed 1: 54 of the 100
//!   pairs it could check).
//! - Second pass on the pruned copy, [`TIEPOINT_MAPPER_OPTIONS`], thresholds for dense
//!   sub-pixel matches: a pair needs 100 verified matches to count (SIFT's default is
//!   15, for pairs of a few hundred matches), an image 60 pose inliers (30) within 4 px
//!   (12), and observations above 2 px (4) are filtered. SIFT with these options
//!   builds no model (its pairs have too few matches).
//! - `tiepoint prune_pairs --reverify_max_error` ([`REVERIFY_MAX_ERROR`], 2 px) on the
//!   second pass's model: every pair of two of its images that the model contradicts
//!   (median over 4 px), or that has no verified matches, gets its raw matches within
//!   2 px of the model's epipolar lines instead (at least 15, else none). On seed 0
//!   it checked 216 pairs, dropped 138 and re-verified 28 of them (889 matches, 3
//!   wrong by the ground truth): g00–g07, for example, had been verified on a wrong
//!   fundamental matrix (125 matches, 11 right) and now has its 102 right ones.
//! - Third pass on the re-verified copy, [`REVERIFIED_PASS_OPTIONS`]: as the second,
//!   with COLMAP's default of 30 pose inliers. Every pair among the second pass's
//!   images now agrees with its model, so only the pairs of images it lacks can still
//!   be wrong. With 60, seed 0's g02 stays out (its 2D–3D matches: 56 right ones,
//!   from g00); 50, 40 and 30 give the same 24-image model. The 30 in the second pass
//!   instead registers all 24 images of seed 0 with g01 wrong (99°): its unchecked
//!   wrong pairs place it.
//! - Measured: with the second pass alone, seed 0 gave 23 images (median 0.071 m
//!   refined) and seed 1 an aerial-only model and a wrong street-level one (13 images,
//!   19 m off); with the first two passes, seed 0 gave 23 images (g02 out, 0.058 m)
//!   and seed 1 all 24 in one model (0.058 m, max 0.10 m); with all three, seed 0
//!   gives all 24 in one model (0.060 m, max 0.23 m) and seed 1 too (0.061 m, max
//!   0.11 m; on seed 1 the re-verification checked 245 pairs over the two models,
//!   dropped 134 and re-verified 30, with 18 of their 1,009 matches wrong). Seed 2:
//!   24 images (0.082 m; COLMAP SIFT 13). Seed 3 fails: the second pass places g00
//!   wrongly (35 m, 83°) from its unchecked wrong pairs (g00 is not in the first-pass
//!   model), the re-verification then trusts that pose, and the third pass gives 20
//!   images with g00 still wrong (SIFT: the 10 aerial images). A stricter second pass
//!   (100 pose inliers, or pairs of 200 matches) keeps 17 right images, but the third
//!   pass then adds wrong ones (21 images, median 6 m). The sign is there to check:
//!   g00's strongest pair (g00–g01, 1,982 verified matches, right) contradicts the
//!   second-pass model. Acting on it as tried so far does not help: keeping only the
//!   pairs of 300 or more matches of g00 and g01 in the re-verified copy gave a right
//!   model of 18 images and a wrong one of 21 (median 11.8 m).
//! - Tried and not kept: merging seed 1's two one-pass models through their 3D–3D
//!   correspondences (the street-level one was itself wrong), and the true focal
//!   lengths as priors (seed 0: 22 images, 4.8 m off; seed 1: 10.7 m off). Street
//!   views 8 m apart see few of the points their predecessors triangulated (61–442
//!   when registered), so tracks are short (2.5).
//!
//! The report
//! states both runs' options. Wall times are measured per step on this machine, in
//! this run. An existing non-empty workspace
//! is refused unless `--overwrite`, which replaces only what the demo writes.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context};
use nalgebra::Vector3;

use super::Outcome;
use crate::colmap::database::{CameraRecord, Database, ImageRecord};
use crate::colmap::model::ply::read_ply;
use crate::colmap::model::read_model;
use crate::colmap::{CameraModel, Reconstruction};
use crate::eval::cloud::{cloud_to_cloud, CloudDistance};
use crate::eval::gt::read_ground_truth;
use crate::eval::model::{align_to_ground_truth, evaluate_model, ModelEvalReport};
use crate::geometry::rigid3::Rigid3;
use crate::geometry::similarity::Sim3;
use crate::report::raster::{Canvas, Color};
use crate::synthetic::render::RenderScene;

/// What the demo writes into the workspace (all of it replaced by --overwrite).
const OUTPUTS: &[&str] = &[
    "scene",
    "sift",
    "tiepoint",
    "report.md",
    "matches.png",
    "cameras_top.png",
];

/// Render the aerial-ground scene, reconstruct it with COLMAP SIFT and with tiepoint
/// (match, mapper, refine), and compare both against the ground truth.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Writes WORKSPACE/scene/ (images, gt/, gt_surface.ply), WORKSPACE/sift/ and
WORKSPACE/tiepoint/ (databases, models, logs), WORKSPACE/report.md, matches.png
(one aerial-ground pair, both methods) and cameras_top.png (top view of camera
centres). Needs colmap (COLMAP 3.8) and the XFeat weights.
Exit codes: 0 done; 2 failed.")]
pub struct DemoArgs {
    /// Workspace folder (an existing non-empty one needs --overwrite).
    #[arg(
        long = "workspace_path",
        visible_alias = "workspace-path",
        default_value = "tiepoint-demo"
    )]
    pub workspace_path: PathBuf,
    /// Seed of the rendered scene.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Replace what an earlier demo wrote in the workspace.
    #[arg(long)]
    pub overwrite: bool,
    /// The colmap binary.
    #[arg(
        long = "colmap_path",
        visible_alias = "colmap-path",
        default_value = "colmap"
    )]
    pub colmap_path: PathBuf,
    /// XFeat weights (else $TIEPOINT_WEIGHTS, else $TIEPOINT_CACHE/xfeat.pt).
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

/// One evaluated model.
struct Evaluated {
    /// Folder of the model.
    path: PathBuf,
    model: Reconstruction,
    report: ModelEvalReport,
    cloud: Option<CloudDistance>,
    gt_from_model: Sim3,
}

/// One method's run.
struct MethodRun {
    label: &'static str,
    /// Models the mapper wrote.
    num_models: usize,
    /// Step names and wall times (s).
    times: Vec<(&'static str, f64)>,
    evaluated: Option<Evaluated>,
    failure: Option<String>,
}

impl MethodRun {
    /// Runs one step (`prog args`, output appended to `log`) and records its wall
    /// time, or its failure; returns whether it succeeded.
    fn run_step(&mut self, name: &'static str, prog: &Path, args: &[String], log: &Path) -> bool {
        match run_logged(prog, args, log) {
            Ok(s) => {
                eprintln!("      {name}: {s:.1} s");
                self.times.push((name, s));
                true
            }
            Err(e) => {
                eprintln!("      {name} failed: {e:#}");
                self.failure = Some(format!("{name} failed (see {})", log.display()));
                false
            }
        }
    }

    fn total_time(&self) -> f64 {
        self.times.iter().map(|(_, t)| t).sum()
    }
}

pub fn run(args: DemoArgs) -> anyhow::Result<Outcome> {
    let start = Instant::now();
    let ws = args.workspace_path.clone();
    prepare_workspace(&ws, args.overwrite)?;
    let colmap = args.colmap_path.clone();
    check_colmap(&colmap)?;
    let exe = std::env::current_exe().context("locating the tiepoint binary")?;

    // 1. Scene.
    eprintln!(
        "[1/5] rendering the scene (seed {}) into {}",
        args.seed,
        ws.join("scene").display()
    );
    let t = Instant::now();
    let scene = super::synth::render_scene_to(&ws.join("scene"), args.seed, 3, false)?;
    let render_s = t.elapsed().as_secs_f64();
    eprintln!("      {} images in {render_s:.1} s", scene.cameras.len());
    let images = ws.join("scene/images");
    let gt_path = ws.join("scene/gt");
    let gt =
        read_ground_truth(&gt_path).with_context(|| format!("reading {}", gt_path.display()))?;
    let surface_path = ws.join("scene/gt_surface.ply");
    let surface =
        read_ply(&surface_path).with_context(|| format!("reading {}", surface_path.display()))?;

    // 2. COLMAP SIFT.
    let sift_dir = ws.join("sift");
    std::fs::create_dir_all(sift_dir.join("sparse"))
        .with_context(|| format!("creating {}", sift_dir.display()))?;
    let sift_db = sift_dir.join("database.db");
    let sift_log = sift_dir.join("colmap.log");
    let mut sift = MethodRun {
        label: "COLMAP SIFT",
        num_models: 0,
        times: Vec::new(),
        evaluated: None,
        failure: None,
    };
    eprintln!(
        "[2/5] COLMAP SIFT: feature_extractor, exhaustive_matcher, mapper (log {})",
        sift_log.display()
    );
    let steps: [(&'static str, Vec<String>); 3] = [
        (
            "feature_extractor",
            vec![
                "feature_extractor".into(),
                "--database_path".into(),
                p(&sift_db),
                "--image_path".into(),
                p(&images),
                "--ImageReader.single_camera_per_folder".into(),
                "1".into(),
                "--SiftExtraction.use_gpu".into(),
                "0".into(),
            ],
        ),
        (
            "exhaustive_matcher",
            vec![
                "exhaustive_matcher".into(),
                "--database_path".into(),
                p(&sift_db),
                "--SiftMatching.use_gpu".into(),
                "0".into(),
            ],
        ),
        (
            "mapper",
            mapper_args(&sift_db, &images, &sift_dir.join("sparse"), &[]),
        ),
    ];
    for (name, step_args) in &steps {
        if !sift.run_step(name, &colmap, step_args, &sift_log) {
            break;
        }
    }
    if sift.failure.is_none() {
        finish_method(&mut sift, &sift_dir.join("sparse"), &gt, &surface.points);
    }

    // 3. tiepoint.
    let tp_dir = ws.join("tiepoint");
    std::fs::create_dir_all(tp_dir.join("sparse"))
        .with_context(|| format!("creating {}", tp_dir.display()))?;
    let tp_db = tp_dir.join("database.db");
    let tp_log = tp_dir.join("tiepoint.log");
    create_cameras(&tp_db, &scene)?;
    let mut tp_mapper = MethodRun {
        label: "tiepoint (mapper)",
        num_models: 0,
        times: Vec::new(),
        evaluated: None,
        failure: None,
    };
    eprintln!(
        "[3/5] tiepoint: match, colmap mapper (strong pairs), prune_pairs, colmap mapper, prune_pairs (re-verify), colmap mapper, refine (log {})",
        tp_log.display()
    );
    let mut match_args = vec![
        "match".to_string(),
        "--database_path".into(),
        p(&tp_db),
        "--image_path".into(),
        p(&images),
        "--max_image_size".into(),
        scene.options.width.max(scene.options.height).to_string(),
    ];
    if let Some(w) = &args.weights {
        match_args.push("--weights".into());
        match_args.push(p(w));
    }
    // A first mapper pass on the strongest pairs only; the pairs its models
    // contradict are dropped from a copy of the database (`tiepoint prune_pairs`),
    // and the real pass runs on that copy.
    let strong_dir = tp_dir.join("strong");
    std::fs::create_dir_all(&strong_dir)
        .with_context(|| format!("creating {}", strong_dir.display()))?;
    let pruned_db = tp_dir.join("pruned.db");
    let strong_args = mapper_args(&tp_db, &images, &strong_dir, &STRONG_PASS_OPTIONS);
    let prune_args = prune_pairs_args(&tp_db, &strong_dir, &pruned_db, &[]);
    let mut ok = tp_mapper.run_step("tiepoint match", &exe, &match_args, &tp_log)
        && tp_mapper.run_step("mapper (strong pairs)", &colmap, &strong_args, &tp_log);
    // Without a first-pass model there is nothing to check the pairs against.
    let mut mapper_db = tp_db.clone();
    if ok && !super::prune_pairs::model_folders(&strong_dir).is_empty() {
        ok = tp_mapper.run_step("tiepoint prune_pairs", &exe, &prune_args, &tp_log);
        if ok {
            mapper_db = pruned_db.clone();
        }
    } else if ok {
        eprintln!("      mapper (strong pairs) built no model: no pairs pruned");
    }
    // The second pass; its model re-verifies the pairs among its images, and the
    // third pass maps from those.
    let second_dir = tp_dir.join("second");
    std::fs::create_dir_all(&second_dir)
        .with_context(|| format!("creating {}", second_dir.display()))?;
    let second_args = mapper_args(&mapper_db, &images, &second_dir, &TIEPOINT_MAPPER_OPTIONS);
    ok = ok && tp_mapper.run_step("mapper", &colmap, &second_args, &tp_log);
    let mut final_dir = second_dir.clone();
    if ok && !super::prune_pairs::model_folders(&second_dir).is_empty() {
        let reverified_db = tp_dir.join("reverified.db");
        let reverify_args = prune_pairs_args(
            &mapper_db,
            &second_dir,
            &reverified_db,
            &[("--reverify_max_error", REVERIFY_MAX_ERROR)],
        );
        let third_args = mapper_args(
            &reverified_db,
            &images,
            &tp_dir.join("sparse"),
            &REVERIFIED_PASS_OPTIONS,
        );
        ok = tp_mapper.run_step(
            "tiepoint prune_pairs (re-verify)",
            &exe,
            &reverify_args,
            &tp_log,
        ) && tp_mapper.run_step("mapper (re-verified)", &colmap, &third_args, &tp_log);
        if ok {
            mapper_db = reverified_db;
            final_dir = tp_dir.join("sparse");
        }
    } else if ok {
        eprintln!("      mapper built no model: no pairs re-verified");
    }
    if ok {
        finish_method(&mut tp_mapper, &final_dir, &gt, &surface.points);
    }
    let mut tp_refined = MethodRun {
        label: "tiepoint (refined)",
        num_models: tp_mapper.num_models,
        times: tp_mapper.times.clone(),
        evaluated: None,
        failure: tp_mapper.failure.clone(),
    };
    if let Some(e) = &tp_mapper.evaluated {
        let refined = tp_dir.join("refined");
        let refine_args = vec![
            "refine".to_string(),
            "--database_path".into(),
            p(&mapper_db),
            "--image_path".into(),
            p(&images),
            "--input_path".into(),
            p(&e.path),
            "--output_path".into(),
            p(&refined),
        ];
        match run_logged(&exe, &refine_args, &tp_log) {
            Ok(s) => {
                eprintln!("      tiepoint refine: {s:.1} s");
                tp_refined.times.push(("tiepoint refine", s));
                match evaluate(&refined, &gt, &surface.points) {
                    Ok(ev) => tp_refined.evaluated = Some(ev),
                    Err(err) => tp_refined.failure = Some(format!("evaluation failed: {err:#}")),
                }
            }
            Err(err) => {
                eprintln!("      tiepoint refine failed: {err:#}");
                tp_refined.failure = Some(format!("refine failed (see {})", tp_log.display()));
            }
        }
    }

    // 4. Pictures.
    eprintln!("[4/5] pictures: matches.png, cameras_top.png");
    let runs = [&sift, &tp_mapper, &tp_refined];
    let pair = draw_matches(&ws.join("matches.png"), &images, &tp_db, &sift_db, &scene)
        .unwrap_or_else(|e| {
            eprintln!("      match picture failed: {e:#}");
            None
        });
    let magnification =
        match draw_top_view(&ws.join("cameras_top.png"), &scene, &[&sift, &tp_refined]) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("      camera picture failed: {e:#}");
                f64::NAN
            }
        };

    // 5. Table and report.
    eprintln!("[5/5] report: {}", ws.join("report.md").display());
    let mut table = comparison_table(&runs, &scene);
    // How many aerial-ground inlier matches are right, by the ground truth.
    let mut ag = String::new();
    for (label, db) in [("COLMAP SIFT", &sift_db), ("tiepoint", &tp_db)] {
        if let Ok((total, correct)) = aerial_ground_correctness(db, &scene) {
            ag.push_str(&format!(
                "{}{label} {total} ({correct} within {GT_MATCH_TOLERANCE_PX:.0} px of the ground truth{})",
                if ag.is_empty() { "" } else { "; " },
                if total > 0 {
                    format!(", {:.0} %", 100.0 * correct as f64 / total as f64)
                } else {
                    String::new()
                }
            ));
        }
    }
    if !ag.is_empty() {
        table.push_str(&format!("\nAerial-ground inlier matches: {ag}.\n"));
    }
    println!("{table}");
    let total_s = start.elapsed().as_secs_f64();
    println!("demo wall time: {total_s:.1} s (rendering {render_s:.1} s)");
    let report = report_markdown(
        &args,
        &scene,
        &table,
        pair.as_ref(),
        magnification,
        render_s,
        total_s,
        &runs,
    );
    std::fs::write(ws.join("report.md"), report)
        .with_context(|| format!("writing {}", ws.join("report.md").display()))?;
    eprintln!("done: {}", ws.display());
    Ok(Outcome::Done)
}

/// `colmap mapper` arguments: database, images, output folder, then `options`.
fn mapper_args(db: &Path, images: &Path, output: &Path, options: &[(&str, &str)]) -> Vec<String> {
    let mut args = vec![
        "mapper".to_string(),
        "--database_path".into(),
        p(db),
        "--image_path".into(),
        p(images),
        "--output_path".into(),
        p(output),
    ];
    push_options(&mut args, options);
    args
}

/// Appends `--option value` for each of `options`.
fn push_options(args: &mut Vec<String>, options: &[(&str, &str)]) {
    for (option, value) in options {
        args.push(option.to_string());
        args.push(value.to_string());
    }
}

/// `options` as they stand on a command line, for the report.
fn options_text(options: &[(&str, &str)]) -> String {
    let mut args = Vec::new();
    push_options(&mut args, options);
    args.join(" ")
}

/// `tiepoint prune_pairs` of `db` against the models in `models` into `output`.
fn prune_pairs_args(
    db: &Path,
    models: &Path,
    output: &Path,
    extra: &[(&str, &str)],
) -> Vec<String> {
    let mut args = vec![
        "prune_pairs".to_string(),
        "--database_path".into(),
        p(db),
        "--input_path".into(),
        p(models),
        "--output_path".into(),
        p(output),
        "--overwrite".into(),
    ];
    push_options(&mut args, extra);
    args
}

fn p(path: &Path) -> String {
    path.display().to_string()
}

/// Refuses a non-empty workspace without `overwrite`; with it, removes what an
/// earlier demo wrote (and nothing else).
fn prepare_workspace(ws: &Path, overwrite: bool) -> anyhow::Result<()> {
    if ws.exists() {
        if !ws.is_dir() {
            bail!("{}: exists and is not a folder", ws.display());
        }
        let entries: Vec<_> = std::fs::read_dir(ws)
            .with_context(|| format!("reading {}", ws.display()))?
            .filter_map(|e| e.ok())
            .collect();
        if !entries.is_empty() {
            if !overwrite {
                bail!("{}: exists and is not empty; pass --overwrite to replace an earlier demo's outputs", ws.display());
            }
            for name in OUTPUTS {
                let path = ws.join(name);
                if path.is_dir() {
                    std::fs::remove_dir_all(&path)
                        .with_context(|| format!("removing {}", path.display()))?;
                } else if path.exists() {
                    std::fs::remove_file(&path)
                        .with_context(|| format!("removing {}", path.display()))?;
                }
            }
        }
    }
    std::fs::create_dir_all(ws).with_context(|| format!("creating {}", ws.display()))?;
    Ok(())
}

fn check_colmap(colmap: &Path) -> anyhow::Result<()> {
    let out = Command::new(colmap)
        .arg("-h")
        .env("QT_QPA_PLATFORM", "offscreen")
        .output();
    match out {
        Ok(_) => Ok(()),
        Err(e) => bail!("cannot run colmap ({}): {e}; install it (apt-get install -y colmap) or pass --colmap_path", colmap.display()),
    }
}

/// Options of the first mapper pass (COLMAP's defaults otherwise): only pairs of 300
/// or more verified matches. On seeds 0 and 1 none of those is wrong, and the models
/// built from them are right (median position errors 0.05-0.3 m).
pub const STRONG_PASS_OPTIONS: [(&str, &str); 1] = [("--Mapper.min_num_matches", "300")];

/// `colmap mapper` options of tiepoint's second pass (see the module docs).
pub const TIEPOINT_MAPPER_OPTIONS: [(&str, &str); 4] = [
    ("--Mapper.min_num_matches", "100"),
    ("--Mapper.abs_pose_min_num_inliers", "60"),
    ("--Mapper.abs_pose_max_error", "4"),
    ("--Mapper.filter_max_reproj_error", "2"),
];

/// Largest symmetric epipolar distance (pixels) of a raw match kept when the
/// second-pass model re-verifies a pair (`prune_pairs --reverify_max_error`).
pub const REVERIFY_MAX_ERROR: &str = "2";

/// `colmap mapper` options of the third pass, on the re-verified copy: as
/// [`TIEPOINT_MAPPER_OPTIONS`] but with COLMAP's default of 30 pose inliers. Every
/// pair among the second-pass images now agrees with that model, so the stricter 60
/// guarded against nothing but the pairs of images the model lacks.
pub const REVERIFIED_PASS_OPTIONS: [(&str, &str); 3] = [
    ("--Mapper.min_num_matches", "100"),
    ("--Mapper.abs_pose_max_error", "4"),
    ("--Mapper.filter_max_reproj_error", "2"),
];

/// Runs `prog args`, appending stdout and stderr to `log`; returns the wall time (s).
fn run_logged(prog: &Path, args: &[String], log: &Path) -> anyhow::Result<f64> {
    use std::io::Write;
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    writeln!(file, "$ {} {}", prog.display(), args.join(" "))
        .with_context(|| format!("writing {}", log.display()))?;
    let err_file = file
        .try_clone()
        .with_context(|| format!("opening {}", log.display()))?;
    let t = Instant::now();
    let status = Command::new(prog)
        .args(args)
        .env("QT_QPA_PLATFORM", "offscreen")
        .stdout(file)
        .stderr(err_file)
        .status()
        .with_context(|| format!("starting {}", prog.display()))?;
    let s = t.elapsed().as_secs_f64();
    // tiepoint's exit code 1 means finished with some inputs skipped.
    if !(status.success()
        || status.code() == Some(1) && prog.file_name() != Some("colmap".as_ref()))
    {
        bail!(
            "{} {} exited with {status}; see {}",
            prog.display(),
            args.first().map(String::as_str).unwrap_or(""),
            log.display()
        );
    }
    Ok(s)
}

/// The database of the tiepoint run gets one camera per image folder, as
/// `colmap feature_extractor --ImageReader.single_camera_per_folder 1` creates them.
fn create_cameras(db_path: &Path, scene: &RenderScene) -> anyhow::Result<()> {
    let mut db =
        Database::create(db_path).with_context(|| format!("creating {}", db_path.display()))?;
    let mut writer = db.writer(false)?;
    let mut folder_camera: BTreeMap<bool, u32> = BTreeMap::new();
    for cam in &scene.cameras {
        let camera_id = match folder_camera.get(&cam.aerial) {
            Some(id) => *id,
            None => {
                let (w, h) = (f64::from(cam.width), f64::from(cam.height));
                let id = writer.add_camera(&CameraRecord {
                    camera_id: 0,
                    model: CameraModel::SimpleRadial,
                    width: u64::from(cam.width),
                    height: u64::from(cam.height),
                    params: vec![
                        crate::colmap::default_focal_length(u64::from(cam.width), u64::from(cam.height)),
                        0.5 * w,
                        0.5 * h,
                        0.0,
                    ],
                    prior_focal_length: false,
                })?;
                folder_camera.insert(cam.aerial, id);
                id
            }
        };
        writer.add_image(&ImageRecord {
            image_id: 0,
            name: cam.name.clone(),
            camera_id,
            priors: None,
        })?;
    }
    writer.commit()?;
    Ok(())
}

/// Counts the mapper's models and evaluates the one with most registered images.
fn finish_method(
    run: &mut MethodRun,
    sparse: &Path,
    gt: &crate::eval::gt::GroundTruth,
    surface: &[[f64; 3]],
) {
    let mut best: Option<(usize, PathBuf)> = None;
    for dir in super::prune_pairs::model_folders(sparse) {
        if let Ok(model) = read_model(&dir) {
            run.num_models += 1;
            let n = model.images.len();
            if best.as_ref().is_none_or(|(m, _)| n > *m) {
                best = Some((n, dir));
            }
        }
    }
    let Some((_, dir)) = best else {
        run.failure = Some("the mapper wrote no model".into());
        return;
    };
    match evaluate(&dir, gt, surface) {
        Ok(e) => run.evaluated = Some(e),
        Err(err) => run.failure = Some(format!("evaluation failed: {err:#}")),
    }
}

fn evaluate(
    dir: &Path,
    gt: &crate::eval::gt::GroundTruth,
    surface: &[[f64; 3]],
) -> anyhow::Result<Evaluated> {
    let model = read_model(dir).with_context(|| format!("reading {}", dir.display()))?;
    let report =
        evaluate_model(&model, gt).with_context(|| format!("evaluating {}", dir.display()))?;
    let gt_from_model = align_to_ground_truth(&model, gt)?;
    let points: Vec<[f64; 3]> = model
        .points3d
        .values()
        .map(|pt| {
            let q = gt_from_model.transform_point(&Vector3::from(pt.xyz));
            [q.x, q.y, q.z]
        })
        .collect();
    let cloud = cloud_to_cloud(&points, surface).ok();
    Ok(Evaluated {
        path: dir.to_path_buf(),
        model,
        report,
        cloud,
        gt_from_model,
    })
}

fn registered_split(e: &Evaluated, scene: &RenderScene) -> (usize, usize) {
    let names: Vec<&str> = e.model.images.values().map(|i| i.name.as_str()).collect();
    let aerial = scene
        .cameras
        .iter()
        .filter(|c| c.aerial && names.contains(&c.name.as_str()))
        .count();
    let ground = scene
        .cameras
        .iter()
        .filter(|c| !c.aerial && names.contains(&c.name.as_str()))
        .count();
    (aerial, ground)
}

/// The comparison table (Markdown).
fn comparison_table(runs: &[&MethodRun], scene: &RenderScene) -> String {
    let n_aerial = scene.cameras.iter().filter(|c| c.aerial).count();
    let n_ground = scene.cameras.len() - n_aerial;
    let mut rows: Vec<(String, Vec<String>)> = Vec::new();
    let mut row = |name: &str, f: &dyn Fn(&MethodRun) -> String| {
        rows.push((name.to_string(), runs.iter().map(|r| f(r)).collect()));
    };
    let ev = |r: &MethodRun, f: &dyn Fn(&Evaluated) -> String| match &r.evaluated {
        Some(e) => f(e),
        None => r.failure.clone().unwrap_or_else(|| "-".into()),
    };
    row("models written by the mapper", &|r| {
        r.num_models.to_string()
    });
    row(
        &format!("registered images (of {})", scene.cameras.len()),
        &|r| {
            ev(r, &|e| {
                e.report.statistics.num_registered_images.to_string()
            })
        },
    );
    row(
        &format!("aerial / ground registered (of {n_aerial} / {n_ground})"),
        &|r| {
            ev(r, &|e| {
                let (a, g) = registered_split(e, scene);
                format!("{a} / {g}")
            })
        },
    );
    row("3D points", &|r| {
        ev(r, &|e| e.report.statistics.num_points3d.to_string())
    });
    row("mean track length", &|r| {
        ev(r, &|e| {
            format!("{:.2}", e.report.statistics.mean_track_length)
        })
    });
    row("mean reprojection error (px)", &|r| {
        ev(r, &|e| {
            format!("{:.3}", e.report.statistics.mean_reprojection_error)
        })
    });
    row("camera position error mean / median / max (m)", &|r| {
        ev(r, &|e| {
            let s = &e.report.position_error;
            format!("{:.3} / {:.3} / {:.3}", s.mean, s.median, s.max)
        })
    });
    row("camera rotation error mean / median / max (deg)", &|r| {
        ev(r, &|e| {
            let s = &e.report.rotation_error_deg;
            format!("{:.3} / {:.3} / {:.3}", s.mean, s.median, s.max)
        })
    });
    row("cloud-to-surface distance mean / std (m)", &|r| {
        ev(r, &|e| match &e.cloud {
            Some(c) => format!("{:.3} / {:.3}", c.mean, c.std),
            None => "-".into(),
        })
    });
    row("wall time (s)", &|r| {
        let parts: Vec<String> = r.times.iter().map(|(n, t)| format!("{n} {t:.0}")).collect();
        format!("{:.0} ({})", r.total_time(), parts.join(" + "))
    });
    let mut out = String::new();
    out.push_str("| metric |");
    for r in runs {
        out.push_str(&format!(" {} |", r.label));
    }
    out.push_str("\n|---|");
    for _ in runs {
        out.push_str("---|");
    }
    out.push('\n');
    for (name, cells) in rows {
        out.push_str(&format!("| {name} |"));
        for c in cells {
            out.push_str(&format!(" {c} |"));
        }
        out.push('\n');
    }
    out
}

/// The aerial-ground pair drawn in matches.png with each method's inlier count.
struct DrawnPair {
    aerial: String,
    ground: String,
    tiepoint_inliers: usize,
    sift_inliers: usize,
    /// Of the inliers, those within [`GT_MATCH_TOLERANCE_PX`] of the ground truth.
    tiepoint_correct: usize,
    sift_correct: usize,
}

/// A match is correct when the ground truth correspondence of its first point lies
/// within this many pixels of its second point.
const GT_MATCH_TOLERANCE_PX: f64 = 4.0;

/// Whether `pa` in camera `a` and `pb` in camera `b` see the same surface point: the
/// ray through `pa` hits the scene, the hit is visible from `b` (the first surface
/// along `b`'s ray to it, within 2 %), and projects within `tolerance` px of `pb`.
fn gt_correct(
    scene: &RenderScene,
    a: &crate::synthetic::render::RenderCamera,
    b: &crate::synthetic::render::RenderCamera,
    pa: [f32; 2],
    pb: [f32; 2],
    tolerance: f64,
) -> bool {
    let origin = a.center_in_world();
    let Some(hit) = scene.cast(&origin, &a.ray_in_world(f64::from(pa[0]), f64::from(pa[1]))) else {
        return false;
    };
    let x = hit.point_in_world;
    let cb = b.center_in_world();
    let to_x = x - cb;
    let dist = to_x.norm();
    match scene.cast(&cb, &(to_x / dist)) {
        Some(h) if h.t > 0.98 * dist => {}
        _ => return false,
    }
    let Some(q) = b.project(&x) else {
        return false;
    };
    (q[0] - f64::from(pb[0])).hypot(q[1] - f64::from(pb[1])) <= tolerance
}

/// Over all aerial-ground pairs of a database: inlier matches and those correct by
/// [`gt_correct`].
fn aerial_ground_correctness(
    db_path: &Path,
    scene: &RenderScene,
) -> anyhow::Result<(usize, usize)> {
    let db = Database::open_read_only(db_path)?;
    let (mut total, mut correct) = (0usize, 0usize);
    for a in scene.cameras.iter().filter(|c| c.aerial) {
        for g in scene.cameras.iter().filter(|c| !c.aerial) {
            for (pa, pg) in pair_matches(&db, &a.name, &g.name)? {
                total += 1;
                if gt_correct(scene, a, g, pa, pg, GT_MATCH_TOLERANCE_PX) {
                    correct += 1;
                }
            }
        }
    }
    Ok((total, correct))
}

/// Inlier matches of the pair (by image name) as keypoint coordinates.
fn pair_matches(db: &Database, a: &str, b: &str) -> anyhow::Result<Vec<([f32; 2], [f32; 2])>> {
    let (Some(ia), Some(ib)) = (db.image_by_name(a)?, db.image_by_name(b)?) else {
        return Ok(Vec::new());
    };
    let Some(g) = db.two_view_geometry(ia.image_id, ib.image_id)? else {
        return Ok(Vec::new());
    };
    let (Some(ka), Some(kb)) = (db.keypoints(ia.image_id)?, db.keypoints(ib.image_id)?) else {
        return Ok(Vec::new());
    };
    Ok(g.inlier_matches
        .iter()
        .filter_map(|m| Some((ka.xy(m[0] as usize)?, kb.xy(m[1] as usize)?)))
        .collect())
}

/// matches.png: the aerial-ground pair with most tiepoint inliers, aerial image left,
/// ground image right; top row tiepoint's inlier matches, bottom row SIFT's, at most
/// 200 lines each (evenly subsampled). Keypoints are in COLMAP pixels, drawn in the
/// pixel `floor(x), floor(y)` (first pixel centre at 0.5).
fn draw_matches(
    out: &Path,
    images: &Path,
    tp_db: &Path,
    sift_db: &Path,
    scene: &RenderScene,
) -> anyhow::Result<Option<DrawnPair>> {
    let tp = Database::open_read_only(tp_db)?;
    let mut best: Option<(usize, String, String)> = None;
    for a in scene.cameras.iter().filter(|c| c.aerial) {
        for g in scene.cameras.iter().filter(|c| !c.aerial) {
            let n = pair_matches(&tp, &a.name, &g.name)?.len();
            if best.as_ref().is_none_or(|(m, _, _)| n > *m) {
                best = Some((n, a.name.clone(), g.name.clone()));
            }
        }
    }
    let Some((_, a, g)) = best else {
        return Ok(None);
    };
    let sift_matches = match Database::open_read_only(sift_db) {
        Ok(db) => pair_matches(&db, &a, &g)?,
        Err(_) => Vec::new(),
    };
    let tp_matches = pair_matches(&tp, &a, &g)?;
    let img_a = image::open(images.join(&a))
        .with_context(|| format!("reading {a}"))?
        .to_rgb8();
    let img_g = image::open(images.join(&g))
        .with_context(|| format!("reading {g}"))?
        .to_rgb8();
    let (w, h) = (img_a.width(), img_a.height());
    let cam_a = scene.cameras.iter().find(|c| c.name == a);
    let cam_g = scene.cameras.iter().find(|c| c.name == g);
    let correct = |m: &[([f32; 2], [f32; 2])]| -> Vec<bool> {
        m.iter()
            .map(|(pa, pg)| match (cam_a, cam_g) {
                (Some(ca), Some(cg)) => gt_correct(scene, ca, cg, *pa, *pg, GT_MATCH_TOLERANCE_PX),
                _ => false,
            })
            .collect()
    };
    let tp_ok = correct(&tp_matches);
    let sift_ok = correct(&sift_matches);
    let gap = 8;
    let mut canvas = Canvas::new(2 * w, 2 * h + gap, [255, 255, 255]);
    for (row, (matches, ok, label)) in [
        (&tp_matches, &tp_ok, "tiepoint"),
        (&sift_matches, &sift_ok, "COLMAP SIFT"),
    ]
    .iter()
    .enumerate()
    {
        let y0 = (row as u32 * (h + gap)) as i64;
        canvas.set_clip(Some([0, y0, 2 * i64::from(w), y0 + i64::from(h)]));
        canvas.blit(&img_a, 0, y0);
        canvas.blit(&img_g, i64::from(w), y0);
        let step = (matches.len() / 200).max(1);
        for (i, (pa, pg)) in matches
            .iter()
            .enumerate()
            .step_by(step)
            .map(|(k, m)| (k, m))
        {
            let c: Color = if ok[i] { [40, 220, 40] } else { [240, 30, 30] };
            let a_px = [f64::from(pa[0]), f64::from(pa[1]) + y0 as f64];
            let g_px = [
                f64::from(pg[0]) + f64::from(w),
                f64::from(pg[1]) + y0 as f64,
            ];
            canvas.line(a_px, g_px, c);
            canvas.disc(a_px, 2.0, c);
            canvas.disc(g_px, 2.0, c);
        }
        let n_ok = ok.iter().filter(|v| **v).count();
        let text = format!(
            "{label}: {} inliers, {n_ok} within {GT_MATCH_TOLERANCE_PX:.0} px of GT",
            matches.len()
        );
        canvas.fill_rect(0, y0, 12 + 12 * text.len() as i64, y0 + 24, [255, 255, 255]);
        canvas.text(6, y0 + 5, &text, 2, [0, 0, 0]);
    }
    canvas.set_clip(None);
    canvas.save_png(out)?;
    Ok(Some(DrawnPair {
        aerial: a,
        ground: g,
        tiepoint_inliers: tp_matches.len(),
        sift_inliers: sift_matches.len(),
        tiepoint_correct: tp_ok.iter().filter(|v| **v).count(),
        sift_correct: sift_ok.iter().filter(|v| **v).count(),
    }))
}

/// cameras_top.png: one panel per run (left SIFT, right tiepoint refined), north up:
/// building footprints grey, GT aerial centres blue circles, GT ground centres green
/// circles, each registered camera's aligned estimate a red cross with its error
/// vector in orange, magnified so that the largest is 60 px (the factor is returned).
fn draw_top_view(out: &Path, scene: &RenderScene, runs: &[&MethodRun]) -> anyhow::Result<f64> {
    let panel = 600u32;
    let gap = 8u32;
    let mut canvas = Canvas::new(
        panel * runs.len() as u32 + gap * (runs.len() as u32 - 1),
        panel,
        [255, 255, 255],
    );
    let extent = scene
        .cameras
        .iter()
        .map(|c| {
            let x = c.center_in_world();
            x.x.abs().max(x.y.abs())
        })
        .fold(10.0, f64::max)
        * 1.1;
    let s = f64::from(panel) / (2.0 * extent);
    // One magnification for all panels: the largest error vector is 60 px long.
    let mut max_err: f64 = 1e-9;
    for run in runs {
        if let Some(e) = &run.evaluated {
            for im in &e.report.images {
                max_err = max_err.max(im.position_error);
            }
        }
    }
    let magnification = (60.0 / (max_err * s)).min(1000.0);
    for (k, run) in runs.iter().enumerate() {
        let x0 = f64::from(k as u32 * (panel + gap));
        let to_px = |v: &Vector3<f64>| [x0 + (v.x + extent) * s, (extent - v.y) * s];
        // Panel frame.
        let frame: Color = [120, 120, 120];
        let (l, r) = (x0, x0 + f64::from(panel) - 1.0);
        // Everything of this panel stays inside it.
        canvas.set_clip(Some([
            x0 as i64,
            0,
            x0 as i64 + i64::from(panel),
            i64::from(panel),
        ]));
        canvas.line([l, 0.0], [r, 0.0], frame);
        canvas.line(
            [l, f64::from(panel) - 1.0],
            [r, f64::from(panel) - 1.0],
            frame,
        );
        canvas.line([l, 0.0], [l, f64::from(panel) - 1.0], frame);
        canvas.line([r, 0.0], [r, f64::from(panel) - 1.0], frame);
        for b in &scene.buildings {
            let c = b.corners_in_world();
            // Fill by scanning the footprint in building coordinates.
            let [hx, hy] = b.half_size;
            let n = 60;
            for i in 0..=n {
                for j in 0..=n {
                    let local = Vector3::new(
                        -hx + 2.0 * hx * f64::from(i) / f64::from(n),
                        -hy + 2.0 * hy * f64::from(j) / f64::from(n),
                        0.0,
                    );
                    let px = to_px(&b.to_world(&local));
                    canvas.disc(px, 1.0, [200, 200, 200]);
                }
            }
            for e in 0..4 {
                canvas.line(to_px(&c[e]), to_px(&c[(e + 1) % 4]), [90, 90, 90]);
            }
        }
        for cam in &scene.cameras {
            let color = if cam.aerial {
                [30, 80, 220]
            } else {
                [20, 160, 40]
            };
            canvas.circle(to_px(&cam.center_in_world()), 6.0, color);
            canvas.circle(to_px(&cam.center_in_world()), 5.0, color);
        }
        let Some(e) = &run.evaluated else {
            continue;
        };
        for image in e.model.images.values() {
            let Some(cam) = scene.cameras.iter().find(|c| c.name == image.name) else {
                continue;
            };
            let center = Rigid3::from_colmap(image.qvec, image.tvec).camera_center_in_world();
            let est = e.gt_from_model.transform_point(&center);
            let gt_c = cam.center_in_world();
            let magnified = gt_c + (est - gt_c) * magnification;
            canvas.thick_line(to_px(&gt_c), to_px(&magnified), 2, [255, 140, 0]);
            canvas.cross(to_px(&est), 4.0, [220, 20, 20]);
        }
    }
    // Labels, drawn last over everything: the method and what the panel holds.
    for (k, run) in runs.iter().enumerate() {
        let x0 = i64::from(k as u32 * (panel + gap));
        canvas.set_clip(Some([x0, 0, x0 + i64::from(panel), i64::from(panel)]));
        let registered = run.evaluated.as_ref().map_or(0, |e| e.model.images.len());
        let line2 = format!(
            "{registered}/{} registered, errors x{magnification:.2}",
            scene.cameras.len()
        );
        let w = 6 * 2 * run.label.len().max(line2.len()) as i64;
        canvas.fill_rect(x0 + 4, 4, x0 + 12 + w, 42, [255, 255, 255]);
        canvas.text(x0 + 8, 8, run.label, 2, [0, 0, 0]);
        canvas.text(x0 + 8, 26, &line2, 2, [60, 60, 60]);
        let legend: [(&str, Color); 4] = [
            ("GT aerial", [30, 80, 220]),
            ("GT ground", [20, 160, 40]),
            ("estimate", [220, 20, 20]),
            ("error", [255, 140, 0]),
        ];
        let y = i64::from(panel) - 18;
        let mut x = x0 + 8;
        for (name, color) in legend {
            canvas.fill_rect(x, y, x + 10, y + 10, color);
            x += 14 + canvas.text(x + 14, y + 2, name, 1, [40, 40, 40]) + 10;
        }
    }
    canvas.set_clip(None);
    canvas.save_png(out)?;
    Ok(magnification)
}

#[allow(clippy::too_many_arguments)]
fn report_markdown(
    args: &DemoArgs,
    scene: &RenderScene,
    table: &str,
    pair: Option<&DrawnPair>,
    magnification: f64,
    render_s: f64,
    total_s: f64,
    runs: &[&MethodRun],
) -> String {
    let o = &scene.options;
    let mut md = String::new();
    md.push_str("# tiepoint demo: rendered aerial-ground scene\n\n");
    md.push_str(&format!(
        "Command: `tiepoint demo --workspace_path {} --seed {}`. Scene: {} oblique aerial images \
         (tilt {}° from nadir, altitude about {} m, focal {} px, rolled up to ±{}° about the optical axis) \
         and {} street-level images (height {} m, focal {} px) of {}x{} px, {} buildings, \
         rendered with {}x{} supersampling in {:.1} s. Ground truth: `scene/gt/` (COLMAP text model, \
         first pixel centre at 0.5) and `scene/gt_surface.ply`.\n\n",
        args.workspace_path.display(),
        args.seed,
        scene.cameras.iter().filter(|c| c.aerial).count(),
        o.aerial_tilt_deg,
        o.aerial_altitude,
        o.aerial_focal,
        o.aerial_max_roll_deg,
        scene.cameras.iter().filter(|c| !c.aerial).count(),
        o.ground_camera_height,
        o.ground_focal,
        o.width,
        o.height,
        scene.buildings.len(),
        o.supersampling,
        o.supersampling,
        render_s
    ));
    md.push_str(&format!(
        "Both methods: the same images, one camera per folder (aerial, ground; SIMPLE_RADIAL, \
         focal prior 1.2·max(w, h)), exhaustive pairs, COLMAP 3.8 `mapper`. \
         SIFT: `colmap feature_extractor` + `exhaustive_matcher` (CPU) + `mapper` with its defaults. \
         tiepoint: `tiepoint match` (XFeat, rotation and scale search, track connection) + \
         a first `colmap mapper` pass with `{strong}` (the strongest pairs only) + \
         `tiepoint prune_pairs` (drops the pairs whose verified matches lie more than 4 px, \
         median, off the epipolar lines of a first-pass model: repeated facade structure) + \
         `colmap mapper` on the pruned copy with `{second}` (thresholds for dense sub-pixel \
         matches; with them SIFT's matches build no model) + \
         `tiepoint prune_pairs --reverify_max_error {px}` on that model (the pairs among its \
         images it contradicts, or that have no verified matches, get their raw matches within \
         {px} px of its epipolar lines instead) + `colmap mapper` on the re-verified copy with \
         `{third}` + `tiepoint refine`. \
         The largest model of each run is evaluated; camera centres are aligned to the ground \
         truth by a least-squares similarity.\n\n",
        strong = options_text(&STRONG_PASS_OPTIONS),
        second = options_text(&TIEPOINT_MAPPER_OPTIONS),
        px = REVERIFY_MAX_ERROR,
        third = options_text(&REVERIFIED_PASS_OPTIONS),
    ));
    md.push_str(table);
    md.push_str(&format!(
        "\nDemo wall time (rendering included): {total_s:.1} s.\n\n"
    ));
    for r in runs {
        if let Some(e) = &r.evaluated {
            if !e.report.unregistered.is_empty() {
                md.push_str(&format!(
                    "{} did not register: {}.\n\n",
                    r.label,
                    e.report.unregistered.join(", ")
                ));
            }
        }
    }
    md.push_str("## Pictures\n\n");
    match pair {
        Some(pr) => md.push_str(&format!(
            "![matches](matches.png)\n\n`matches.png`: the aerial-ground pair with most tiepoint inliers, \
             {} (left) and {} (right). Top: tiepoint's {} inlier matches ({} correct); bottom: \
             SIFT's {} ({} correct). Green: within {} px of the ground truth correspondence \
             (ray cast through the aerial point, visible from the ground camera); red: not \
             (at most 200 lines drawn each).\n\n",
            pr.aerial,
            pr.ground,
            pr.tiepoint_inliers,
            pr.tiepoint_correct,
            pr.sift_inliers,
            pr.sift_correct,
            GT_MATCH_TOLERANCE_PX
        )),
        None => md.push_str("`matches.png`: not drawn (no aerial-ground pair in the tiepoint database).\n\n"),
    }
    md.push_str(&format!(
        "![cameras](cameras_top.png)\n\n`cameras_top.png`: top view, north up. Left: COLMAP SIFT; \
         right: tiepoint (refined). Grey: building footprints. Blue circles: ground truth aerial \
         camera centres; green circles: ground truth street-level centres; red crosses: estimated \
         centres after the similarity alignment; orange: the position error vector magnified \
         {magnification:.2}x (both panels). A circle without a cross is an image the method did \
         not register.\n",
    ));
    md
}
