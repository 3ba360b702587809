//! The demo's comparison table (Markdown, also printed) and `report.md`.
use std::path::Path;

use super::evaluate::{registered_split, Evaluated};
use super::figures::DrawnPair;
use super::workflow::{options_text, MethodRun, PIPELINE_MAPPER_OPTIONS};
use crate::eval::rendered_matches::{aerial_ground_correctness, GT_MATCH_TOLERANCE_PX};
use crate::synthetic::render::RenderScene;

/// The comparison table (Markdown).
pub fn comparison_table(runs: &[&MethodRun], scene: &RenderScene) -> String {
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
    markdown_table(runs, rows)
}

fn markdown_table(runs: &[&MethodRun], rows: Vec<(String, Vec<String>)>) -> String {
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

/// How many aerial-ground inlier matches of each labelled database are right by the
/// ground truth, as the line appended to the table (empty when none could be read).
pub fn aerial_ground_line(databases: &[(&str, &Path)], scene: &RenderScene) -> String {
    let mut ag = String::new();
    for (label, db) in databases {
        if let Ok((total, correct)) = aerial_ground_correctness(db, scene) {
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
    if ag.is_empty() {
        return ag;
    }
    format!("\nAerial-ground inlier matches: {ag}.\n")
}

/// What `report.md` states.
pub struct DemoReport<'a> {
    /// The workspace and seed of the demo command.
    pub workspace_path: &'a Path,
    pub seed: u64,
    /// The extra `tiepoint match` arguments given after `--`.
    pub match_args: &'a [String],
    pub scene: &'a RenderScene,
    /// [`comparison_table`] with the [`aerial_ground_line`].
    pub table: &'a str,
    /// The pair drawn in matches.png, if drawn.
    pub pair: Option<&'a DrawnPair>,
    /// The error magnification of cameras_top.png.
    pub magnification: f64,
    /// Wall times (s) of the rendering and of the whole demo.
    pub render_s: f64,
    pub total_s: f64,
    pub runs: &'a [&'a MethodRun],
}

impl DemoReport<'_> {
    /// The Markdown of `report.md`.
    pub fn markdown(&self) -> String {
        let mut md = String::new();
        md.push_str("# tiepoint demo: rendered aerial-ground scene\n\n");
        md.push_str(&self.scene_paragraph());
        md.push_str(&methods_paragraph());
        md.push_str(self.table);
        md.push_str(&format!(
            "\nDemo wall time (rendering included): {:.1} s.\n\n",
            self.total_s
        ));
        for r in self.runs {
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
        md.push_str(&commands_section(self.runs));
        md.push_str("## Pictures\n\n");
        md.push_str(&self.pictures());
        md
    }

    fn scene_paragraph(&self) -> String {
        let scene = self.scene;
        let o = &scene.options;
        format!(
            "Command: `tiepoint demo --workspace_path {} --seed {}{}`. Scene: {} oblique aerial images \
             (tilt {}° from nadir, altitude about {} m, focal {} px, rolled up to ±{}° about the optical axis) \
             and {} street-level images (height {} m, focal {} px) of {}x{} px, {} buildings, \
             rendered with {}x{} supersampling in {:.1} s. Ground truth: `scene/gt/` (COLMAP text model, \
             first pixel centre at 0.5) and `scene/gt_surface.ply`.\n\n",
            self.workspace_path.display(),
            self.seed,
            if self.match_args.is_empty() {
                String::new()
            } else {
                format!(" -- {}", self.match_args.join(" "))
            },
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
            self.render_s
        )
    }

    fn pictures(&self) -> String {
        let mut md = String::new();
        match self.pair {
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
        let vectors = if self.magnification.is_finite() {
            format!(
                "orange: the position error vector magnified {:.2}x (both panels)",
                self.magnification
            )
        } else {
            "no error vectors (neither panel has a model)".to_string()
        };
        md.push_str(&format!(
            "![cameras](cameras_top.png)\n\n`cameras_top.png`: top view, north up. Left: COLMAP SIFT; \
             right: tiepoint (refined). Grey: building footprints. Blue circles: ground truth aerial \
             camera centres; green circles: ground truth street-level centres; red crosses: estimated \
             centres after the similarity alignment; {vectors}. A circle without a cross is an image \
             the method did not register.\n"
        ));
        md
    }
}

/// The paragraph on what both methods ran, with tiepoint's mapper options.
fn methods_paragraph() -> String {
    format!(
        "Both methods: the same images, one camera per folder (aerial, ground; SIMPLE_RADIAL, \
         focal prior 1.2·max(w, h)), exhaustive pairs, COLMAP 3.8 `mapper`. \
         SIFT: `colmap feature_extractor` + `exhaustive_matcher` (CPU) + `mapper` with its defaults. \
         tiepoint: the README's pipeline, as `colmap_scripts/pipeline.sh` runs it: \
         `tiepoint match --single_camera_per_folder` (XFeat, rotation and scale search, track \
         connection, verification) + one `colmap mapper` pass with `{mapper}` + `tiepoint refine` \
         of its largest model. \
         The largest model of each run is evaluated; camera centres are aligned to the ground \
         truth by a least-squares similarity. The commands are listed below the table.\n\n",
        mapper = options_text(&PIPELINE_MAPPER_OPTIONS),
    )
}

/// The "Commands" section: each run's command lines in order; a run whose commands
/// begin a later run's (the mapper run of the refined one) is not listed twice.
fn commands_section(runs: &[&MethodRun]) -> String {
    let mut md = String::from("## Commands\n\n");
    for (i, r) in runs.iter().enumerate() {
        let repeated = runs[i + 1..]
            .iter()
            .any(|later| later.commands.starts_with(&r.commands));
        if repeated || r.commands.is_empty() {
            continue;
        }
        md.push_str(&format!("{}:\n\n```sh\n", r.label));
        for c in &r.commands {
            md.push_str(c);
            md.push('\n');
        }
        md.push_str("```\n\n");
    }
    md
}
