//! Coarse and fine matching settings measured on real descriptors: XFeat (Rust) on
//! `../shared/data/strecha/Herz-Jesus-P8`, judged by the ground-truth epipolar geometry.
//!
//! A measurement program, slow and data-bound: `cargo bench --bench coarse_real_data`
//! (`TIEPOINT_MAX_IMAGE_SIZE`, default 1024). Needs the data and the XFeat weights
//! (`$TIEPOINT_WEIGHTS`/`$TIEPOINT_CACHE/xfeat.pt`); when either is missing it
//! fails under `CI=true` and otherwise prints a notice and returns.
//!
//! Per setting it prints the coarse match count and the share of matches whose points
//! lie within one cell (8 network px, in original pixels) of the GT epipolar lines; for
//! the fine stage, the median symmetric epipolar distance per decoding and window origin.
//! It ends with the check that the default setting gives many consistent matches on the
//! adjacent pair and the paper's τ far fewer (a failed check exits non-zero). What it
//! gave: docs/decisions/140-coarse-normalised-temperature.md, 142 and 143.
use nalgebra::{Matrix3, Vector3};
use std::path::{Path, PathBuf};
use tiepoint::matcher::coarse::{match_coarse, CoarseMatch, CoarseOptions};
use tiepoint::matcher::fine::{
    refine_bidirectional, FineMatch, FineOptions, GridGeometry, OffsetDecoding, WindowOrigin,
};
use tiepoint::matcher::network::xfeat::{XFeat, CELL};
use tiepoint::matcher::preprocess::{load_and_prepare, Prepared};
use tiepoint::matcher::weights_path::resolve_weights;

const DIM: usize = 64;

fn missing(what: &str) {
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("CI=true and {what} is missing");
    }
    eprintln!("notice: {what} is missing; coarse_real_data measured nothing");
}

/// Strecha camera: K, then R (camera-to-world), then the centre C, then the size.
/// Its pixel centres are at integer coordinates.
struct GtCamera {
    k: Matrix3<f64>,
    r_world_from_cam: Matrix3<f64>,
    center_in_world: Vector3<f64>,
}

fn read_camera(path: &Path) -> GtCamera {
    let text = std::fs::read_to_string(path).unwrap();
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    let m = |o: usize| Matrix3::from_row_slice(&v[o..o + 9]);
    GtCamera {
        k: m(0),
        r_world_from_cam: m(12),
        center_in_world: Vector3::new(v[21], v[22], v[23]),
    }
}

/// F with `x_b^T F x_a = 0` in Strecha pixels (centres at integers).
fn fundamental_b_from_a(a: &GtCamera, b: &GtCamera) -> Matrix3<f64> {
    let r_b_from_a = b.r_world_from_cam.transpose() * a.r_world_from_cam;
    let t_b_from_a = b.r_world_from_cam.transpose() * (a.center_in_world - b.center_in_world);
    let tx = Matrix3::new(
        0.0,
        -t_b_from_a.z,
        t_b_from_a.y,
        t_b_from_a.z,
        0.0,
        -t_b_from_a.x,
        -t_b_from_a.y,
        t_b_from_a.x,
        0.0,
    );
    let e = tx * r_b_from_a;
    b.k.try_inverse().unwrap().transpose() * e * a.k.try_inverse().unwrap()
}

/// Mean of the two point-to-epipolar-line distances, COLMAP pixels in.
fn epipolar_px(f: &Matrix3<f64>, pa: [f64; 2], pb: [f64; 2]) -> f64 {
    let xa = Vector3::new(pa[0] - 0.5, pa[1] - 0.5, 1.0);
    let xb = Vector3::new(pb[0] - 0.5, pb[1] - 0.5, 1.0);
    let la = f * xa;
    let lb = f.transpose() * xb;
    let r = xb.dot(&la);
    0.5 * (r.abs() / la.x.hypot(la.y) + r.abs() / lb.x.hypot(lb.y))
}

struct View {
    prepared: Prepared,
    w8: usize,
    desc: Vec<f32>,
    camera: GtCamera,
}

fn geometry(v: &View) -> GridGeometry {
    GridGeometry {
        network_width: v.prepared.image.width,
        network_height: v.prepared.image.height,
        original_width: v.prepared.original_width,
        original_height: v.prepared.original_height,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    settings_on_herz_jesus();
}

fn settings_on_herz_jesus() {
    let root = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/strecha/Herz-Jesus-P8"
    ));
    if !root.join("images/0000.jpg").exists() {
        return missing("../shared/data/strecha/Herz-Jesus-P8");
    }
    let weights = match resolve_weights(None) {
        Ok(p) if p.exists() => p,
        _ => return missing("the XFeat weights"),
    };
    let max_size: u32 = std::env::var("TIEPOINT_MAX_IMAGE_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1024);
    let net = XFeat::load(&weights).unwrap();
    let views = load_views(&root, max_size, &net);
    let (default_stats, paper_count) = coarse_settings(&views);
    fine_stage(&net, &views, &default_stats);
    // The default setting must give many geometrically consistent matches on the
    // adjacent pair, and the paper's τ = 0.1 on normalised descriptors far fewer.
    let (_, _, m01, share01) = &default_stats[0];
    assert!(m01.len() > 1_000, "default: {} matches on 0-1", m01.len());
    assert!(*share01 > 0.8, "default: {share01:.3} consistent on 0-1");
    assert!(
        paper_count * 4 < m01.len(),
        "τ = 0.1 normalised kept {paper_count}, default {}",
        m01.len()
    );
}

/// Images 0–3 through the network, with their ground-truth cameras.
fn load_views(root: &Path, max_size: u32, net: &XFeat) -> Vec<View> {
    (0..4)
        .map(|k| {
            let name = format!("{k:04}.jpg");
            let prepared = load_and_prepare(&root.join("images").join(&name), max_size).unwrap();
            let feats = net.dense_features(&prepared.image).unwrap();
            View {
                w8: feats.w8,
                desc: feats.desc,
                camera: read_camera(&root.join("gt_dense_cameras").join(format!("{name}.camera"))),
                prepared,
            }
        })
        .collect()
}

/// The coarse matches of the default setting per pair, with their consistent share.
type DefaultStats = Vec<(usize, usize, Vec<CoarseMatch>, f64)>;

/// Every coarse setting on every pair, printed; the default's matches and the paper
/// setting's count on pair 0-1 come back.
fn coarse_settings(views: &[View]) -> (DefaultStats, usize) {
    let raw = |t: f32| CoarseOptions {
        temperature: t,
        ..CoarseOptions::raw_as_trained()
    };
    let normalised = |t: f32| CoarseOptions {
        temperature: t,
        ..CoarseOptions::default()
    };
    let settings: Vec<(&str, CoarseOptions)> = vec![
        ("normalised τ=0.02 (default)", CoarseOptions::default()),
        ("normalised τ=0.1 (paper)", normalised(0.1)),
        ("normalised τ=0.05", normalised(0.05)),
        ("normalised τ=0.03", normalised(0.03)),
        ("normalised τ=0.015", normalised(0.015)),
        ("raw τ=10", raw(10.0)),
        ("raw τ=5 (XFeat training)", CoarseOptions::raw_as_trained()),
        ("raw τ=2", raw(2.0)),
    ];
    let pairs = [(0usize, 1usize), (1, 2), (0, 2), (1, 3)];
    let mut default_stats = Vec::new();
    let mut paper_count = 0usize;
    for (name, opts) in &settings {
        for &(ia, ib) in &pairs {
            let (va, vb) = (&views[ia], &views[ib]);
            let f = fundamental_b_from_a(&va.camera, &vb.camera);
            let t0 = std::time::Instant::now();
            let m = match_coarse(&va.desc, &vb.desc, DIM, opts).unwrap();
            let secs = t0.elapsed().as_secs_f64();
            // A's cell centre, B's cell corner: within one cell of the true geometry.
            let tol = CELL as f64 * va.prepared.scale_x.max(vb.prepared.scale_x);
            let good = m
                .iter()
                .filter(|c| {
                    let (ra, ca) = (c.idx_a as usize / va.w8, c.idx_a as usize % va.w8);
                    let (rb, cb) = (c.idx_b as usize / vb.w8, c.idx_b as usize % vb.w8);
                    let cell = CELL as f64;
                    let pa = va
                        .prepared
                        .net_to_colmap(cell * ca as f64 + 3.5, cell * ra as f64 + 3.5);
                    let pb = vb
                        .prepared
                        .net_to_colmap(cell * cb as f64, cell * rb as f64);
                    epipolar_px(&f, [pa.0, pa.1], [pb.0, pb.1]) < tol
                })
                .count();
            let share = good as f64 / m.len().max(1) as f64;
            eprintln!(
                "{name:<28} pair {ia}-{ib}: {:>6} coarse matches, {:.3} within one cell of GT \
                 epipolar lines ({secs:.2} s, {} × {} cells)",
                m.len(),
                share,
                va.desc.len() / DIM,
                vb.desc.len() / DIM
            );
            if name.contains("paper") && (ia, ib) == (0, 1) {
                paper_count = m.len();
            }
            if name.ends_with("(default)") {
                default_stats.push((ia, ib, m, share));
            }
        }
    }
    (default_stats, paper_count)
}

/// Fine stage on the default coarse matches: both head directions, every decoding.
fn fine_stage(net: &XFeat, views: &[View], default_stats: &DefaultStats) {
    for (ia, ib, m, _) in default_stats {
        let (va, vb) = (&views[*ia], &views[*ib]);
        let f = fundamental_b_from_a(&va.camera, &vb.camera);
        let gather = |v: &View, idx: &mut dyn Iterator<Item = usize>| -> Vec<f32> {
            idx.flat_map(|i| v.desc[i * DIM..(i + 1) * DIM].iter().copied())
                .collect()
        };
        let fa = gather(va, &mut m.iter().map(|c| c.idx_a as usize));
        let fb = gather(vb, &mut m.iter().map(|c| c.idx_b as usize));
        let logits_ab = net.fine_logits(&fa, &fb, m.len()).unwrap();
        let logits_ba = net.fine_logits(&fb, &fa, m.len()).unwrap();
        for origin in [WindowOrigin::CentreHeld, WindowOrigin::WheelCentred] {
            for decoding in [
                OffsetDecoding::SoftArgmax,
                OffsetDecoding::Argmax,
                OffsetDecoding::LocalSoftArgmax,
            ] {
                for threshold in [0.25f32, 0.1] {
                    let opts = FineOptions {
                        decoding,
                        origin,
                        threshold,
                        ..FineOptions::default()
                    };
                    let fine: Vec<FineMatch> = refine_bidirectional(
                        m,
                        &logits_ab,
                        &logits_ba,
                        &geometry(va),
                        &geometry(vb),
                        &opts,
                    )
                    .unwrap();
                    let errs: Vec<f64> = fine
                        .iter()
                        .map(|x| epipolar_px(&f, x.point_a, x.point_b))
                        .collect();
                    let within = errs.iter().filter(|&&e| e < 3.0).count();
                    eprintln!(
                        "fine pair {ia}-{ib} {origin:?} {decoding:?} P_f > {threshold}: {:>6} \
                         matches, median epipolar {:.2} px, {:.3} within 3 px",
                        fine.len(),
                        median(errs),
                        within as f64 / fine.len().max(1) as f64
                    );
                }
            }
        }
    }
}
