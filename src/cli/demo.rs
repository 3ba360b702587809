//! `tiepoint demo`: the aerial-ground comparison in one command, as a list of steps
//! over [`crate::demo`] (the workflow and its decisions, the pictures and the
//! report). Progress goes to stderr, one line per step; the table to
//! stdout.
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

use super::Outcome;
use crate::demo::evaluate::Truth;
use crate::demo::figures::{draw_matches, draw_top_view, DrawnPair};
use crate::demo::report::{aerial_ground_line, comparison_table, DemoReport};
use crate::demo::workflow::{
    check_colmap, create_method_dir, prepare_workspace, run_refine, run_sift, run_tiepoint,
    MethodRun, Tools, Workspace,
};
use crate::synthetic::export::write_rendered_scene;
use crate::synthetic::render::{RenderOptions, RenderScene};

/// Render the aerial-ground scene, reconstruct it with COLMAP SIFT and with tiepoint
/// (the README's pipeline: match, mapper, refine), and compare both against the
/// ground truth.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
tiepoint runs: tiepoint match --single_camera_per_folder [-- ARGS], one colmap
mapper pass with colmap_scripts/pipeline.sh's options (--Mapper.min_num_matches 15
--Mapper.tri_ignore_two_view_tracks 1 --Mapper.ba_refine_principal_point 0
--Mapper.extract_colors 0), tiepoint refine of the mapper's largest model.
COLMAP SIFT: feature_extractor (one camera per folder), exhaustive_matcher, mapper
with COLMAP's defaults.

Examples:
  tiepoint demo --workspace_path demo --seed 1
  tiepoint demo --workspace_path demo-vg-none -- --view_graph none

Writes WORKSPACE/scene/ (images, gt/, gt_surface.ply), WORKSPACE/sift/ and
WORKSPACE/tiepoint/ (databases, models, logs), WORKSPACE/report.md (with the
commands run), matches.png (one aerial-ground pair, both methods) and
cameras_top.png (top view of camera centres). Needs colmap (COLMAP 3.8) and the
XFeat weights.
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
    /// Extra arguments for `tiepoint match`, after `--` (as colmap_scripts/pipeline.sh
    /// takes them), e.g. `-- --view_graph none`.
    #[arg(last = true, value_name = "MATCH ARGS")]
    pub match_args: Vec<String>,
}

pub fn run(args: DemoArgs) -> anyhow::Result<Outcome> {
    let start = Instant::now();
    let ws = Workspace::new(&args.workspace_path);
    prepare_workspace(&ws.root, args.overwrite)?;
    check_colmap(&args.colmap_path)?;
    let tools = Tools {
        colmap: args.colmap_path.clone(),
        tiepoint: std::env::current_exe().context("locating the tiepoint binary")?,
        weights: args.weights.clone(),
        match_args: args.match_args.clone(),
        progress: |line| eprintln!("{line}"),
    };

    // 1. Scene.
    eprintln!(
        "[1/5] rendering the scene (seed {}) into {}",
        args.seed,
        ws.scene.display()
    );
    let t = Instant::now();
    let scene = render_scene(&ws, args.seed)?;
    let render_s = t.elapsed().as_secs_f64();
    eprintln!("      {} images in {render_s:.1} s", scene.cameras.len());
    let truth = Truth::read(&ws)?;

    // 2. COLMAP SIFT.
    create_method_dir(&ws.sift)?;
    eprintln!(
        "[2/5] COLMAP SIFT: feature_extractor, exhaustive_matcher, mapper (log {})",
        ws.sift_log.display()
    );
    let sift = run_sift(&ws, &tools, &truth);

    // 3. tiepoint.
    create_method_dir(&ws.tiepoint)?;
    eprintln!(
        "[3/5] tiepoint: match, colmap mapper, refine (log {})",
        ws.tiepoint_log.display()
    );
    let tiepoint = run_tiepoint(&ws, &tools, &truth);
    let refined = run_refine(&ws, &tools, &tiepoint, &truth);

    // 4. Pictures.
    eprintln!("[4/5] pictures: matches.png, cameras_top.png");
    let runs = [&sift, &tiepoint.mapper, &refined];
    let (pair, magnification) = draw_pictures(&ws, &scene, &sift, &refined);

    // 5. Table and report.
    eprintln!("[5/5] report: {}", ws.report.display());
    let mut table = comparison_table(&runs, &scene);
    table.push_str(&aerial_ground_line(
        &[("COLMAP SIFT", &ws.sift_db), ("tiepoint", &ws.tiepoint_db)],
        &scene,
    ));
    println!("{table}");
    let total_s = start.elapsed().as_secs_f64();
    println!("demo wall time: {total_s:.1} s (rendering {render_s:.1} s)");
    let report = DemoReport {
        workspace_path: &args.workspace_path,
        seed: args.seed,
        match_args: &args.match_args,
        scene: &scene,
        table: &table,
        pair: pair.as_ref(),
        magnification,
        render_s,
        total_s,
        runs: &runs,
    };
    std::fs::write(&ws.report, report.markdown())
        .with_context(|| format!("writing {}", ws.report.display()))?;
    eprintln!("done: {}", ws.root.display());
    Ok(Outcome::Done)
}

/// Renders the scene of `seed` into `WS/scene/`, with per-image progress.
fn render_scene(ws: &Workspace, seed: u64) -> anyhow::Result<RenderScene> {
    let options = RenderOptions {
        seed,
        supersampling: 3,
        ..RenderOptions::default()
    };
    Ok(write_rendered_scene(
        &ws.scene,
        &options,
        false,
        |i, total, name| {
            eprintln!("rendering {}/{total}: {name}", i + 1);
        },
    )?)
}

/// matches.png and cameras_top.png; a picture that fails is named on stderr and
/// left out. Returns the pair drawn and the error magnification (NaN when none).
fn draw_pictures(
    ws: &Workspace,
    scene: &RenderScene,
    sift: &MethodRun,
    refined: &MethodRun,
) -> (Option<DrawnPair>, f64) {
    let pair = draw_matches(
        &ws.root.join("matches.png"),
        &ws.images,
        &ws.tiepoint_db,
        &ws.sift_db,
        scene,
    )
    .unwrap_or_else(|e| {
        eprintln!("      match picture failed: {:#}", anyhow::Error::from(e));
        None
    });
    let magnification =
        match draw_top_view(&ws.root.join("cameras_top.png"), scene, &[sift, refined]) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("      camera picture failed: {:#}", anyhow::Error::from(e));
                f64::NAN
            }
        };
    (pair, magnification)
}
