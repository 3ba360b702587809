//! The demo's pictures: `matches.png` (one aerial-ground pair, both methods' inlier
//! matches coloured by the ground truth) and `cameras_top.png` (top view of the
//! camera centres and their error vectors).
use std::path::Path;

use nalgebra::Vector3;

use super::workflow::MethodRun;
use crate::colmap::database::{Database, DatabaseError};
use crate::eval::rendered_matches::{gt_correct, pair_matches, GT_MATCH_TOLERANCE_PX};
use crate::geometry::rigid3::Rigid3;
use crate::report::raster::{Canvas, Color, RasterError};
use crate::synthetic::render::RenderScene;

/// What can go wrong drawing a picture.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error(transparent)]
    Database(#[from] DatabaseError),
    #[error("reading {name}")]
    ReadImage {
        name: String,
        #[source]
        source: image::ImageError,
    },
    #[error(transparent)]
    Raster(#[from] RasterError),
}

/// The aerial-ground pair drawn in matches.png with each method's inlier count.
#[derive(Debug, Clone)]
pub struct DrawnPair {
    pub aerial: String,
    pub ground: String,
    pub tiepoint_inliers: usize,
    pub sift_inliers: usize,
    /// Of the inliers, those within [`GT_MATCH_TOLERANCE_PX`] of the ground truth.
    pub tiepoint_correct: usize,
    pub sift_correct: usize,
}

type Matches = Vec<([f32; 2], [f32; 2])>;

/// The aerial-ground pair (by image name) with most inlier matches in `db`.
fn strongest_aerial_ground_pair(
    db: &Database,
    scene: &RenderScene,
) -> Result<Option<(String, String)>, DatabaseError> {
    let mut best: Option<(usize, String, String)> = None;
    for a in scene.cameras.iter().filter(|c| c.aerial) {
        for g in scene.cameras.iter().filter(|c| !c.aerial) {
            let n = pair_matches(db, &a.name, &g.name)?.len();
            if best.as_ref().is_none_or(|(m, _, _)| n > *m) {
                best = Some((n, a.name.clone(), g.name.clone()));
            }
        }
    }
    Ok(best.map(|(_, a, g)| (a, g)))
}

fn read_rgb(images: &Path, name: &str) -> Result<image::RgbImage, FigureError> {
    Ok(image::open(images.join(name))
        .map_err(|source| FigureError::ReadImage {
            name: name.to_string(),
            source,
        })?
        .to_rgb8())
}

/// matches.png: the aerial-ground pair with most tiepoint inliers, aerial image left,
/// ground image right; top row tiepoint's inlier matches, bottom row SIFT's, at most
/// 200 lines each (evenly subsampled). Keypoints are in COLMAP pixels, drawn in the
/// pixel `floor(x), floor(y)` (first pixel centre at 0.5).
pub fn draw_matches(
    out: &Path,
    images: &Path,
    tp_db: &Path,
    sift_db: &Path,
    scene: &RenderScene,
) -> Result<Option<DrawnPair>, FigureError> {
    let tp = Database::open_read_only(tp_db)?;
    let Some((a, g)) = strongest_aerial_ground_pair(&tp, scene)? else {
        return Ok(None);
    };
    let sift_matches = match Database::open_read_only(sift_db) {
        Ok(db) => pair_matches(&db, &a, &g)?,
        Err(_) => Vec::new(),
    };
    let tp_matches = pair_matches(&tp, &a, &g)?;
    let img_a = read_rgb(images, &a)?;
    let img_g = read_rgb(images, &g)?;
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
        draw_match_row(&mut canvas, (&img_a, &img_g), y0, matches, ok, label);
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

/// One row of matches.png at height `y0`: both images, the matches (green when
/// right by the ground truth, red when not), and the label.
fn draw_match_row(
    canvas: &mut Canvas,
    (img_a, img_g): (&image::RgbImage, &image::RgbImage),
    y0: i64,
    matches: &Matches,
    ok: &[bool],
    label: &str,
) {
    let (w, h) = (img_a.width(), img_a.height());
    canvas.set_clip(Some([0, y0, 2 * i64::from(w), y0 + i64::from(h)]));
    canvas.blit(img_a, 0, y0);
    canvas.blit(img_g, i64::from(w), y0);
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

/// The geometry of the top view's panels.
struct TopView {
    panel: u32,
    gap: u32,
    /// Half the side of the shown square (m).
    extent: f64,
    /// Pixels per metre.
    s: f64,
}

impl TopView {
    fn to_px(&self, k: usize, v: &Vector3<f64>) -> [f64; 2] {
        let x0 = f64::from(k as u32 * (self.panel + self.gap));
        [
            x0 + (v.x + self.extent) * self.s,
            (self.extent - v.y) * self.s,
        ]
    }
}

/// cameras_top.png: one panel per run (left SIFT, right tiepoint refined), north up:
/// building footprints grey, GT aerial centres blue circles, GT ground centres green
/// circles, each registered camera's aligned estimate a red cross with its error
/// vector in orange, magnified so that the largest is 60 px (the factor is returned;
/// NaN when no panel has a registered image).
pub fn draw_top_view(
    out: &Path,
    scene: &RenderScene,
    runs: &[&MethodRun],
) -> Result<f64, FigureError> {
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
    let view = TopView {
        panel,
        gap,
        extent,
        s,
    };
    // One magnification for all panels: the largest error vector is 60 px long.
    let mut max_err: f64 = 1e-9;
    let mut drawn = false;
    for run in runs {
        if let Some(e) = &run.evaluated {
            drawn |= !e.report.images.is_empty();
            for im in &e.report.images {
                max_err = max_err.max(im.position_error);
            }
        }
    }
    let magnification = (60.0 / (max_err * s)).min(1000.0);
    for (k, run) in runs.iter().enumerate() {
        draw_top_panel(&mut canvas, &view, k, scene, run, magnification);
    }
    // Labels, drawn last over everything: the method and what the panel holds.
    for (k, run) in runs.iter().enumerate() {
        draw_top_label(&mut canvas, &view, k, scene, run, magnification);
    }
    canvas.set_clip(None);
    canvas.save_png(out)?;
    // No panel with a registered image draws no vector: no factor to report.
    Ok(if drawn { magnification } else { f64::NAN })
}

/// Panel `k` of the top view: frame, footprints, GT centres, estimates and errors.
fn draw_top_panel(
    canvas: &mut Canvas,
    view: &TopView,
    k: usize,
    scene: &RenderScene,
    run: &MethodRun,
    magnification: f64,
) {
    let panel = view.panel;
    let x0 = f64::from(k as u32 * (panel + view.gap));
    let to_px = |v: &Vector3<f64>| view.to_px(k, v);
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
        return;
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

/// The label and legend of panel `k`.
fn draw_top_label(
    canvas: &mut Canvas,
    view: &TopView,
    k: usize,
    scene: &RenderScene,
    run: &MethodRun,
    magnification: f64,
) {
    let panel = view.panel;
    let x0 = i64::from(k as u32 * (panel + view.gap));
    canvas.set_clip(Some([x0, 0, x0 + i64::from(panel), i64::from(panel)]));
    let registered = run.evaluated.as_ref().map_or(0, |e| e.model.images.len());
    let line2 = if registered == 0 {
        format!("0/{} registered", scene.cameras.len())
    } else {
        format!(
            "{registered}/{} registered, errors x{magnification:.2}",
            scene.cameras.len()
        )
    };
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
