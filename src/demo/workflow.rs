//! The demo's steps: the workspace layout, the programs it runs (each logged, timed
//! and recorded as a command line for the report) and the mapper options of
//! tiepoint's run. See the module docs of [`crate::demo`] for the decisions.
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use super::evaluate::{evaluate, evaluate_read, Evaluated, Truth};
use super::{error_chain, io_error, DemoError};
use crate::colmap::model::read_model;
use crate::colmap::Reconstruction;
use crate::refine::prune::model_folders;

/// What the demo writes into the workspace (all of it replaced by --overwrite).
pub const OUTPUTS: &[&str] = &[
    "scene",
    "sift",
    "tiepoint",
    "report.md",
    "matches.png",
    "cameras_top.png",
];

/// `colmap mapper` options of tiepoint's run: the four `colmap_scripts/pipeline.sh`
/// states for every data set (COLMAP's defaults otherwise), so that the demo maps as
/// the README's pipeline does (see `docs/decisions/310-demo-runs-the-readme-pipeline.md`).
pub const PIPELINE_MAPPER_OPTIONS: [(&str, &str); 4] = [
    ("--Mapper.min_num_matches", "15"),
    ("--Mapper.tri_ignore_two_view_tracks", "1"),
    ("--Mapper.ba_refine_principal_point", "0"),
    ("--Mapper.extract_colors", "0"),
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
    /// Extra arguments appended to `tiepoint match` (the demo's `-- ARGS`).
    pub match_args: Vec<String>,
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
    /// The command line of each step run, in order (for the report).
    pub commands: Vec<String>,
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
            commands: Vec::new(),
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
        self.commands.push(command_line(prog, args));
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

/// `prog args` as a shell command line (arguments with spaces or quotes quoted).
pub fn command_line(prog: &Path, args: &[String]) -> String {
    let mut line = prog.display().to_string();
    for arg in args {
        line.push(' ');
        if !arg.is_empty() && !arg.contains(|c: char| c.is_whitespace() || "'\"\\$`".contains(c)) {
            line.push_str(arg);
        } else {
            line.push_str(&format!("'{}'", arg.replace('\'', "'\\''")));
        }
    }
    line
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
    writeln!(file, "$ {}", command_line(prog, args)).map_err(io_error("writing", log))?;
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

/// Counts the mapper's models and evaluates the one with most registered images
/// (ties: the lowest index, as `colmap_scripts/largest_model.sh` chooses).
pub fn finish_method(run: &mut MethodRun, sparse: &Path, truth: &Truth) {
    // The largest model is kept as read, not read again for the evaluation.
    let mut best: Option<(PathBuf, Reconstruction)> = None;
    let mut dirs = model_folders(sparse);
    // The mapper's folders 0, 1, ..., 10 in numeric order (model_folders sorts names).
    dirs.sort_by_key(|d| {
        let index = d.file_name().and_then(|n| n.to_str()?.parse::<u64>().ok());
        (index.unwrap_or(u64::MAX), d.clone())
    });
    for dir in dirs {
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

/// tiepoint's run up to its mapper.
#[derive(Debug)]
pub struct TiepointRun {
    /// The steps and the evaluated (largest) model of the mapper.
    pub mapper: MethodRun,
    /// The database the mapper read (what `tiepoint refine` reads).
    pub mapper_db: PathBuf,
}

/// `tiepoint match` arguments: the README's plain pipeline on the rendered image folder
/// (`--single_camera_per_folder`: one camera for `aerial/`, one for `ground/`, as
/// SIFT's `feature_extractor` gets), the weights if given, then the extra arguments.
pub fn match_args(ws: &Workspace, tools: &Tools) -> Vec<String> {
    let mut args = vec![
        "match".to_string(),
        "--database_path".into(),
        p(&ws.tiepoint_db),
        "--image_path".into(),
        p(&ws.images),
        "--single_camera_per_folder".into(),
    ];
    if let Some(w) = &tools.weights {
        args.push("--weights".into());
        args.push(p(w));
    }
    args.extend(tools.match_args.iter().cloned());
    args
}

/// tiepoint as the README's pipeline runs it: `tiepoint match`, one `colmap mapper`
/// pass with [`PIPELINE_MAPPER_OPTIONS`] into `WS/tiepoint/sparse`, then the
/// evaluation of its largest model (which [`run_refine`] refines). `WS/tiepoint/sparse`
/// must exist ([`create_method_dir`]).
pub fn run_tiepoint(ws: &Workspace, tools: &Tools, truth: &Truth) -> TiepointRun {
    let mut run = MethodRun::new("tiepoint (mapper)");
    let log = &ws.tiepoint_log;
    let sparse = ws.tiepoint.join("sparse");
    let mapper = mapper_args(
        &ws.tiepoint_db,
        &ws.images,
        &sparse,
        &PIPELINE_MAPPER_OPTIONS,
    );
    let ok = run.run_step(
        tools.progress,
        "tiepoint match",
        &tools.tiepoint,
        &match_args(ws, tools),
        log,
    ) && run.run_step(tools.progress, "mapper", &tools.colmap, &mapper, log);
    if ok {
        finish_method(&mut run, &sparse, truth);
    }
    TiepointRun {
        mapper: run,
        mapper_db: ws.tiepoint_db.clone(),
    }
}

/// `tiepoint refine` of the mapper run's evaluated model into `WS/tiepoint/refined`,
/// and its evaluation; the run carries the mapper run's steps before its own.
pub fn run_refine(ws: &Workspace, tools: &Tools, tp: &TiepointRun, truth: &Truth) -> MethodRun {
    let mapper = &tp.mapper;
    let mut refined_run = MethodRun {
        label: "tiepoint (refined)",
        num_models: mapper.num_models,
        times: mapper.times.clone(),
        commands: mapper.commands.clone(),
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
        // A mapper's model, converged by its bundle adjustment: the measured threshold
        // holds (decision 192), as in pipeline.sh.
        "--image_check_max_error".into(),
        "auto".into(),
    ];
    refined_run
        .commands
        .push(command_line(&tools.tiepoint, &refine_args));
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The demo maps as `colmap_scripts/pipeline.sh` does: each of its mapper options
    /// with the value that script states.
    #[test]
    fn mapper_options_are_the_pipeline_scripts() {
        let script = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("colmap_scripts/pipeline.sh"),
        )
        .unwrap();
        for (option, value) in PIPELINE_MAPPER_OPTIONS {
            let stated = format!("\"{option} {value}\"");
            assert!(
                script.contains(&stated),
                "pipeline.sh does not pass {stated}"
            );
        }
    }

    #[test]
    fn command_lines_quote_what_a_shell_would_split() {
        let args: Vec<String> = ["match", "--image_path", "a b", "it's", ""]
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert_eq!(
            command_line(Path::new("/bin/tiepoint"), &args),
            "/bin/tiepoint match --image_path 'a b' 'it'\\''s' ''"
        );
    }
}
