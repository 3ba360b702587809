//! The fine head's window convention measured on a real photo under a known warp.
//!
//! A measurement program (slow, needs the data and the XFeat weights):
//! `cargo bench --bench fine_real_data`.
//! When data or weights are missing it fails under `CI=true`, else prints a notice.
//!
//! Herz-Jesus-P8 image 0000 at 1024 px is warped by a known similarity H (bilinear,
//! network pixels with centres at integers), both go through XFeat, coarse matches are
//! decoded, and the decoded point is compared with the exact one: for `MLP(fA, fB)`
//! B's grid point `u_B` is held and A's true point is `H⁻¹ u_B`; for `MLP(fB, fA)` A's
//! grid point is held and B's true point is `H u_A`; the held point is where each
//! [`WindowOrigin`] puts it. Printed per decoding and origin: the median residual
//! (true − decoded) per axis and the median error length. Asserted: the default origin's
//! residual medians are under 0.5 px and its median error is below the wheel's (a failed
//! check exits non-zero). What it gave: docs/decisions/142-fine-window-origin.md, 143.
use nalgebra::{Matrix3, Vector3};
use std::path::PathBuf;
use tiepoint::matcher::coarse::{match_coarse, CoarseOptions};
use tiepoint::matcher::fine::{decode_offset, FineOptions, OffsetDecoding, WindowOrigin};
use tiepoint::matcher::network::xfeat::{XFeat, CELL};
use tiepoint::matcher::preprocess::{load_and_prepare, GrayImage32};
use tiepoint::matcher::weights_path::resolve_weights;

const DIM: usize = 64;

fn missing(what: &str) {
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("CI=true and {what} is missing");
    }
    eprintln!("notice: {what} is missing; fine_real_data measured nothing");
}

/// `out(x) = img(H⁻¹ x)`, bilinear, zero outside.
fn warp(img: &GrayImage32, b_from_a: &Matrix3<f64>) -> GrayImage32 {
    let a_from_b = b_from_a.try_inverse().unwrap();
    let (w, h) = (img.width as usize, img.height as usize);
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let p = a_from_b * Vector3::new(x as f64, y as f64, 1.0);
            let (u, v) = (p.x / p.z, p.y / p.z);
            if u < 0.0 || v < 0.0 || u > (w - 1) as f64 || v > (h - 1) as f64 {
                continue;
            }
            let (u0, v0) = (u.floor() as usize, v.floor() as usize);
            let (u1, v1) = ((u0 + 1).min(w - 1), (v0 + 1).min(h - 1));
            let (fu, fv) = ((u - u0 as f64) as f32, (v - v0 as f64) as f32);
            let at = |xx: usize, yy: usize| img.data[yy * w + xx];
            out[y * w + x] = (1.0 - fv) * ((1.0 - fu) * at(u0, v0) + fu * at(u1, v0))
                + fv * ((1.0 - fu) * at(u0, v1) + fu * at(u1, v1));
        }
    }
    GrayImage32::new(img.width, img.height, out).unwrap()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn apply(h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    let q = h * Vector3::new(p[0], p[1], 1.0);
    [q.x / q.z, q.y / q.z]
}

/// Rotation-scale about the centre of a `w × h` image, then a translation: B from A.
fn similarity(
    angle_deg: f64,
    scale: f64,
    (tx, ty): (f64, f64),
    (w, h): (f64, f64),
) -> Matrix3<f64> {
    let (c, s) = (
        angle_deg.to_radians().cos() * scale,
        angle_deg.to_radians().sin() * scale,
    );
    let (cx, cy) = (w / 2.0, h / 2.0);
    Matrix3::new(
        c,
        -s,
        cx - c * cx + s * cy + tx,
        s,
        c,
        cy - s * cx - c * cy + ty,
        0.0,
        0.0,
        1.0,
    )
}

fn main() {
    window_convention_under_a_known_warp();
}

fn window_convention_under_a_known_warp() {
    let path = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/strecha/Herz-Jesus-P8/images/0000.jpg"
    ));
    if !path.exists() {
        return missing("../shared/data/strecha/Herz-Jesus-P8");
    }
    let weights = match resolve_weights(None) {
        Ok(p) if p.exists() => p,
        _ => return missing("the XFeat weights"),
    };
    let net = XFeat::load(&weights).unwrap();
    let a_img = load_and_prepare(&path, 1024).unwrap().image;
    let (w, h) = (f64::from(a_img.width), f64::from(a_img.height));
    let mut all_ok = true;
    for (angle_deg, scale, tx, ty) in [(4.0f64, 1.06f64, 13.3f64, -7.6f64), (-7.0, 0.93, -5.2, 9.7)]
    {
        let b_from_a = similarity(angle_deg, scale, (tx, ty), (w, h));
        let a_from_b = b_from_a.try_inverse().unwrap();
        let b_img = warp(&a_img, &b_from_a);
        let fa_all = net.dense_features(&a_img).unwrap();
        let fb_all = net.dense_features(&b_img).unwrap();
        let m = match_coarse(&fa_all.desc, &fb_all.desc, DIM, &CoarseOptions::default()).unwrap();
        let corner = |idx: u32, w8: usize| {
            let (r, c) = (idx as usize / w8, idx as usize % w8);
            [(CELL * c) as f64, (CELL * r) as f64]
        };
        // Coarse matches whose exact counterpart lies in the matched cell's window region.
        let fa: Vec<f32> = m
            .iter()
            .flat_map(|x| fa_all.desc[x.idx_a as usize * DIM..][..DIM].to_vec())
            .collect();
        let fb: Vec<f32> = m
            .iter()
            .flat_map(|x| fb_all.desc[x.idx_b as usize * DIM..][..DIM].to_vec())
            .collect();
        let logits_ab = net.fine_logits(&fa, &fb, m.len()).unwrap();
        let logits_ba = net.fine_logits(&fb, &fa, m.len()).unwrap();
        eprintln!(
            "warp {angle_deg}° ×{scale} + ({tx}, {ty}): {} coarse matches",
            m.len()
        );
        for (dir, logits) in [
            ("MLP(fA,fB) moves A", &logits_ab),
            ("MLP(fB,fA) moves B", &logits_ba),
        ] {
            for decoding in [
                OffsetDecoding::SoftArgmax,
                OffsetDecoding::Argmax,
                OffsetDecoding::LocalSoftArgmax,
            ] {
                let origins = [WindowOrigin::CentreHeld, WindowOrigin::WheelCentred];
                let mut res = [(Vec::new(), Vec::new()), (Vec::new(), Vec::new())];
                let mut err = [Vec::new(), Vec::new()];
                for (k, x) in m.iter().enumerate() {
                    let (ca, cb) = (corner(x.idx_a, fa_all.w8), corner(x.idx_b, fb_all.w8));
                    for (o_i, origin) in origins.into_iter().enumerate() {
                        let held = origin.held_offset();
                        let (moving_first, truth) = if dir.ends_with('A') {
                            (ca, apply(&a_from_b, [cb[0] + held, cb[1] + held]))
                        } else {
                            (cb, apply(&b_from_a, [ca[0] + held, ca[1] + held]))
                        };
                        // Only correct coarse matches: the truth within 12 px of the cell.
                        let d = (truth[0] - moving_first[0] - 3.5)
                            .hypot(truth[1] - moving_first[1] - 3.5);
                        if d > 12.0 {
                            continue;
                        }
                        let opts = FineOptions {
                            decoding,
                            origin,
                            ..FineOptions::default()
                        };
                        let o = decode_offset(&logits[k * 64..(k + 1) * 64], &opts).unwrap();
                        if o.confidence <= opts.threshold {
                            continue;
                        }
                        let (rx, ry) = (
                            truth[0] - (moving_first[0] + o.dx),
                            truth[1] - (moving_first[1] + o.dy),
                        );
                        res[o_i].0.push(rx);
                        res[o_i].1.push(ry);
                        err[o_i].push(rx.hypot(ry));
                    }
                }
                let n = res[0].0.len();
                let med = |v: &Vec<f64>| median(v.clone());
                let (mx, my) = (med(&res[0].0), med(&res[0].1));
                let (wx, wy) = (med(&res[1].0), med(&res[1].1));
                let (e_ours, e_wheel) = (med(&err[0]), med(&err[1]));
                eprintln!(
                    "  {dir} {decoding:?}: {n} kept; residual median CentreHeld ({mx:.2}, {my:.2}) px, \
                     WheelCentred ({wx:.2}, {wy:.2}) px; median error {e_ours:.2} vs {e_wheel:.2} px"
                );
                all_ok &= mx.abs() < 0.5 && my.abs() < 0.5 && e_ours < e_wheel;
                all_ok &= n > 100;
            }
        }
    }
    assert!(
        all_ok,
        "the default window origin does not fit the known warps (see above)"
    );
}
