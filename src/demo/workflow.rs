//! The demo's steps: the workspace layout, the programs it runs (each logged and
//! timed), the mapper options of tiepoint's three passes, and the cameras of the
//! tiepoint database. See the module docs of [`crate::demo`] for the decisions.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use super::evaluate::{evaluate, evaluate_read, Evaluated, Truth};
use super::{error_chain, io_error, DemoError};
use crate::colmap::database::{CameraRecord, Database, ImageRecord};
use crate::colmap::model::read_model;
use crate::colmap::{CameraModel, Reconstruction};
use crate::refine::prune::model_folders;
use crate::synthetic::render::RenderScene;

/// What the demo writes into the workspace (all of it replaced by --overwrite).
pub const OUTPUTS: &[&str] = &[
    "scene",
    "sift",
    "tiepoint",
    "report.md",
    "matches.png",
    "cameras_top.png",
];

/// Options of the first mapper pass (COLMAP's defaults otherwise): only pairs of 300
/// or more verified matches (see `docs/decisions/300-demo-three-mapper-passes.md`).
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

/// The paths of a demo workspace.
#[derive(Debug, Clone)]
pub struct Workspace {
    pub root: PathBuf,
    /// The rendered scene (`images/`, `gt/`, `gt_surface.ply`).
    pub scene: PathBuf,
    pub images: PathBuf,
    pub gt: PathBuf,
    pub surface: PathBuf,
    /// COLMAP SIFT's folder, database and log.
    pub sift: PathBuf,
    pub sift_db: PathBuf,
    pub sift_log: PathBuf,
    /// tiepoint's folder, database and log.
    pub tiepoint: PathBuf,
    pub tiepoint_db: PathBuf,
    pub tiepoint_log: PathBuf,
    /// The Markdown report.
    pub report: PathBuf,
}

impl Workspace {
    pub fn new(root: &Path) -> Self {
        let scene = root.join("scene");
        let sift = root.join("sift");
        let tiepoint = root.join("tiepoint");
        Workspace {
            root: root.to_path_buf(),
            images: root.join("scene/images"),
            gt: root.join("scene/gt"),
            surface: root.join("scene/gt_surface.ply"),
            scene,
            sift_db: sift.join("database.db"),
            sift_log: sift.join("colmap.log"),
            sift,
            tiepoint_db: tiepoint.join("database.db"),
            tiepoint_log: tiepoint.join("tiepoint.log"),
            tiepoint,
            report: root.join("report.md"),
        }
    }
}

/// The programs the demo runs.
#[derive(Debug, Clone)]
pub struct Tools {
    /// The colmap binary.
    pub colmap: PathBuf,
    /// The tiepoint binary.
    pub tiepoint: PathBuf,
    /// XFeat weights passed to `tiepoint match`, if given.
    pub weights: Option<PathBuf>,
    /// Where the progress lines of the steps go (the CLI: stderr).
    pub progress: fn(&str),
}

/// One method's run.
#[derive(Debug)]
pub struct MethodRun {
    pub label: &'static str,
    /// Models the mapper wrote.
    pub num_models: usize,
    /// Step names and wall times (s).
    pub times: Vec<(&'static str, f64)>,
    pub evaluated: Option<Evaluated>,
    pub failure: Option<String>,
}

impl MethodRun {
    /// A run with no step done yet.
    pub fn new(label: &'static str) -> Self {
        MethodRun {
            label,
            num_models: 0,
            times: Vec::new(),
            evaluated: None,
            failure: None,
        }
    }

    /// Runs one step (`prog args`, output appended to `log`) and records its wall
    /// time, or its failure (both also told to `progress`); returns whether it
    /// succeeded.
    pub fn run_step(
        &mut self,
        progress: fn(&str),
        name: &'static str,
        prog: &Path,
        args: &[String],
        log: &Path,
    ) -> bool {
        match run_logged(prog, args, log) {
            Ok(s) => {
                progress(&format!("      {name}: {s:.1} s"));
                self.times.push((name, s));
                true
            }
            Err(e) => {
                progress(&format!("      {name} failed: {}", error_chain(&e)));
                self.failure = Some(format!("{name} failed (see {})", log.display()));
                false
            }
        }
    }

    pub fn total_time(&self) -> f64 {
        self.times.iter().map(|(_, t)| t).sum()
    }
}

/// `colmap mapper` arguments: database, images, output folder, then `options`.
pub fn mapper_args(
    db: &Path,
    images: &Path,
    output: &Path,
    options: &[(&str, &str)],
) -> Vec<String> {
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
pub fn options_text(options: &[(&str, &str)]) -> String {
    let mut args = Vec::new();
    push_options(&mut args, options);
    args.join(" ")
}

/// `tiepoint prune_pairs` of `db` against the models in `models` into `output`.
pub fn prune_pairs_args(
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
pub fn prepare_workspace(ws: &Path, overwrite: bool) -> Result<(), DemoError> {
    if ws.exists() {
        if !ws.is_dir() {
            return Err(DemoError::NotAFolder(ws.to_path_buf()));
        }
        let entries: Vec<_> = std::fs::read_dir(ws)
            .map_err(io_error("reading", ws))?
            .filter_map(|e| e.ok())
            .collect();
        if !entries.is_empty() {
            if !overwrite {
                return Err(DemoError::NotEmpty(ws.to_path_buf()));
            }
            for name in OUTPUTS {
                let path = ws.join(name);
                if path.is_dir() {
                    std::fs::remove_dir_all(&path).map_err(io_error("removing", &path))?;
                } else if path.exists() {
                    std::fs::remove_file(&path).map_err(io_error("removing", &path))?;
                }
            }
        }
    }
    std::fs::create_dir_all(ws).map_err(io_error("creating", ws))?;
    Ok(())
}

/// Whether `colmap` can be started at all.
pub fn check_colmap(colmap: &Path) -> Result<(), DemoError> {
    let out = Command::new(colmap)
        .arg("-h")
        .env("QT_QPA_PLATFORM", "offscreen")
        .output();
    match out {
        Ok(_) => Ok(()),
        Err(error) => Err(DemoError::NoColmap {
            path: colmap.to_path_buf(),
            error,
        }),
    }
}

/// Runs `prog args`, appending stdout and stderr to `log`; returns the wall time (s).
pub fn run_logged(prog: &Path, args: &[String], log: &Path) -> Result<f64, DemoError> {
    use std::io::Write;
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(io_error("opening", log))?;
    writeln!(file, "$ {} {}", prog.display(), args.join(" ")).map_err(io_error("writing", log))?;
    let err_file = file.try_clone().map_err(io_error("opening", log))?;
    let t = Instant::now();
    let status = Command::new(prog)
        .args(args)
        .env("QT_QPA_PLATFORM", "offscreen")
        .stdout(file)
        .stderr(err_file)
        .status()
        .map_err(io_error("starting", prog))?;
    let s = t.elapsed().as_secs_f64();
    // tiepoint's exit code 1 means finished with some inputs skipped.
    if !(status.success()
        || status.code() == Some(1) && prog.file_name() != Some("colmap".as_ref()))
    {
        return Err(DemoError::StepFailed {
            program: prog.to_path_buf(),
            step: args.first().cloned().unwrap_or_default(),
            status,
            log: log.to_path_buf(),
        });
    }
    Ok(s)
}

/// Creates `dir/sparse` (an error names `dir`).
pub fn create_method_dir(dir: &Path) -> Result<(), DemoError> {
    std::fs::create_dir_all(dir.join("sparse")).map_err(io_error("creating", dir))
}

/// The database of the tiepoint run gets one camera per image folder, as
/// `colmap feature_extractor --ImageReader.single_camera_per_folder 1` creates them.
pub fn create_cameras(db_path: &Path, scene: &RenderScene) -> Result<(), DemoError> {
    let mut db = Database::create(db_path).map_err(|source| DemoError::CreateDatabase {
        path: db_path.to_path_buf(),
        source,
    })?;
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
                        crate::colmap::default_focal_length(
                            u64::from(cam.width),
                            u64::from(cam.height),
                        ),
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
pub fn finish_method(run: &mut MethodRun, sparse: &Path, truth: &Truth) {
    // The largest model is kept as read, not read again for the evaluation.
    let mut best: Option<(PathBuf, Reconstruction)> = None;
    for dir in model_folders(sparse) {
        if let Ok(model) = read_model(&dir) {
            run.num_models += 1;
            let n = model.images.len();
            if best.as_ref().is_none_or(|(_, m)| n > m.images.len()) {
                best = Some((dir, model));
            }
        }
    }
    let Some((dir, model)) = best else {
        run.failure = Some("the mapper wrote no model".into());
        return;
    };
    match evaluate_read(&dir, model, truth) {
        Ok(e) => run.evaluated = Some(e),
        Err(err) => run.failure = Some(format!("evaluation failed: {}", error_chain(&err))),
    }
}

/// COLMAP SIFT: `feature_extractor`, `exhaustive_matcher`, `mapper` with its defaults
/// into `WS/sift/sparse`, then the evaluation of its largest model. `WS/sift/sparse`
/// must exist ([`create_method_dir`]).
pub fn run_sift(ws: &Workspace, tools: &Tools, truth: &Truth) -> MethodRun {
    let mut sift = MethodRun::new("COLMAP SIFT");
    let steps: [(&'static str, Vec<String>); 3] = [
        (
            "feature_extractor",
            vec![
                "feature_extractor".into(),
                "--database_path".into(),
                p(&ws.sift_db),
                "--image_path".into(),
                p(&ws.images),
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
                p(&ws.sift_db),
                "--SiftMatching.use_gpu".into(),
                "0".into(),
            ],
        ),
        (
            "mapper",
            mapper_args(&ws.sift_db, &ws.images, &ws.sift.join("sparse"), &[]),
        ),
    ];
    for (name, step_args) in &steps {
        if !sift.run_step(tools.progress, name, &tools.colmap, step_args, &ws.sift_log) {
            break;
        }
    }
    if sift.failure.is_none() {
        finish_method(&mut sift, &ws.sift.join("sparse"), truth);
    }
    sift
}

/// tiepoint's run up to its final mapper pass.
#[derive(Debug)]
pub struct TiepointRun {
    /// The steps and the evaluated model of the final mapper pass.
    pub mapper: MethodRun,
    /// The database the final pass mapped from (what `tiepoint refine` reads).
    pub mapper_db: PathBuf,
}

/// tiepoint: `tiepoint match`, the three mapper passes with `prune_pairs` between
/// them (see the module docs), then the evaluation of the final pass's largest model.
/// The tiepoint database must hold the cameras ([`create_cameras`]).
pub fn run_tiepoint(
    ws: &Workspace,
    tools: &Tools,
    scene: &RenderScene,
    truth: &Truth,
) -> Result<TiepointRun, DemoError> {
    let mut run = MethodRun::new("tiepoint (mapper)");
    let (mut ok, mut mapper_db) = match_and_prune(&mut run, ws, tools, scene)?;
    // The second pass; its model re-verifies the pairs among its images, and the
    // third pass maps from those.
    let (tp_dir, log) = (&ws.tiepoint, &ws.tiepoint_log);
    let second_dir = tp_dir.join("second");
    std::fs::create_dir_all(&second_dir).map_err(io_error("creating", &second_dir))?;
    let second_args = mapper_args(
        &mapper_db,
        &ws.images,
        &second_dir,
        &TIEPOINT_MAPPER_OPTIONS,
    );
    ok = ok && run.run_step(tools.progress, "mapper", &tools.colmap, &second_args, log);
    let mut final_dir = second_dir.clone();
    if ok && !model_folders(&second_dir).is_empty() {
        let reverified_db = tp_dir.join("reverified.db");
        let reverify_args = prune_pairs_args(
            &mapper_db,
            &second_dir,
            &reverified_db,
            &[("--reverify_max_error", REVERIFY_MAX_ERROR)],
        );
        let third_args = mapper_args(
            &reverified_db,
            &ws.images,
            &tp_dir.join("sparse"),
            &REVERIFIED_PASS_OPTIONS,
        );
        ok = run.run_step(
            tools.progress,
            "tiepoint prune_pairs (re-verify)",
            &tools.tiepoint,
            &reverify_args,
            log,
        ) && run.run_step(
            tools.progress,
            "mapper (re-verified)",
            &tools.colmap,
            &third_args,
            log,
        );
        if ok {
            mapper_db = reverified_db;
            final_dir = tp_dir.join("sparse");
        }
    } else if ok {
        (tools.progress)("      mapper built no model: no pairs re-verified");
    }
    if ok {
        finish_method(&mut run, &final_dir, truth);
    }
    Ok(TiepointRun {
        mapper: run,
        mapper_db,
    })
}

/// `tiepoint match`, a first mapper pass on the strongest pairs only, and
/// `tiepoint prune_pairs` of the pairs its models contradict into a copy of the
/// database. Returns whether every step succeeded and the database to map next.
fn match_and_prune(
    run: &mut MethodRun,
    ws: &Workspace,
    tools: &Tools,
    scene: &RenderScene,
) -> Result<(bool, PathBuf), DemoError> {
    let (tp_dir, tp_db, log) = (&ws.tiepoint, &ws.tiepoint_db, &ws.tiepoint_log);
    let mut match_args = vec![
        "match".to_string(),
        "--database_path".into(),
        p(tp_db),
        "--image_path".into(),
        p(&ws.images),
        "--max_image_size".into(),
        scene.options.width.max(scene.options.height).to_string(),
    ];
    if let Some(w) = &tools.weights {
        match_args.push("--weights".into());
        match_args.push(p(w));
    }
    let strong_dir = tp_dir.join("strong");
    std::fs::create_dir_all(&strong_dir).map_err(io_error("creating", &strong_dir))?;
    let pruned_db = tp_dir.join("pruned.db");
    let strong_args = mapper_args(tp_db, &ws.images, &strong_dir, &STRONG_PASS_OPTIONS);
    let prune_args = prune_pairs_args(tp_db, &strong_dir, &pruned_db, &[]);
    let mut ok = run.run_step(
        tools.progress,
        "tiepoint match",
        &tools.tiepoint,
        &match_args,
        log,
    ) && run.run_step(
        tools.progress,
        "mapper (strong pairs)",
        &tools.colmap,
        &strong_args,
        log,
    );
    // Without a first-pass model there is nothing to check the pairs against.
    let mut mapper_db = tp_db.clone();
    if ok && !model_folders(&strong_dir).is_empty() {
        ok = run.run_step(
            tools.progress,
            "tiepoint prune_pairs",
            &tools.tiepoint,
            &prune_args,
            log,
        );
        if ok {
            mapper_db = pruned_db;
        }
    } else if ok {
        (tools.progress)("      mapper (strong pairs) built no model: no pairs pruned");
    }
    Ok((ok, mapper_db))
}

/// `tiepoint refine` of the mapper run's evaluated model into `WS/tiepoint/refined`,
/// and its evaluation; the run carries the mapper run's steps before its own.
pub fn run_refine(ws: &Workspace, tools: &Tools, tp: &TiepointRun, truth: &Truth) -> MethodRun {
    let mapper = &tp.mapper;
    let mut refined_run = MethodRun {
        label: "tiepoint (refined)",
        num_models: mapper.num_models,
        times: mapper.times.clone(),
        evaluated: None,
        failure: mapper.failure.clone(),
    };
    let Some(e) = &mapper.evaluated else {
        return refined_run;
    };
    let log = &ws.tiepoint_log;
    let refined = ws.tiepoint.join("refined");
    let refine_args = vec![
        "refine".to_string(),
        "--database_path".into(),
        p(&tp.mapper_db),
        "--image_path".into(),
        p(&ws.images),
        "--input_path".into(),
        p(&e.path),
        "--output_path".into(),
        p(&refined),
    ];
    match run_logged(&tools.tiepoint, &refine_args, log) {
        Ok(s) => {
            (tools.progress)(&format!("      tiepoint refine: {s:.1} s"));
            refined_run.times.push(("tiepoint refine", s));
            match evaluate(&refined, truth) {
                Ok(ev) => refined_run.evaluated = Some(ev),
                Err(err) => {
                    refined_run.failure = Some(format!("evaluation failed: {}", error_chain(&err)))
                }
            }
        }
        Err(err) => {
            (tools.progress)(&format!(
                "      tiepoint refine failed: {}",
                error_chain(&err)
            ));
            refined_run.failure = Some(format!("refine failed (see {})", log.display()));
        }
    }
    refined_run
}
