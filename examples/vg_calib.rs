//! A trial of view-graph calibration (docs/decisions/190-view-graph-check.md): one
//! focal length per image folder fitted to the verified pairs' F (grid over 0.25–4x
//! COLMAP's prior 1.2·max(w, h), robust cost: mean of the smaller half of the pairs'
//! calibration errors), then every pair's calibration error `(σ1 − σ2)/(σ1 + σ2)` of
//! `K2ᵀ F K1`, one `image1 image2 inliers error` line per pair.
//! Usage: `cargo run --release --example vg_calib -- DB [FOCAL_FOLDER1 FOCAL_FOLDER2]`
//! (given focals, e.g. the ground truth's, replace the fitted ones). At most two folders.
use nalgebra::Matrix3;
use std::collections::BTreeMap;
use tiepoint::colmap::database::Database;

fn calib_err(f: &Matrix3<f64>, k1: &Matrix3<f64>, k2: &Matrix3<f64>) -> f64 {
    let e = k2.transpose() * f * k1;
    let s = e.svd(false, false).singular_values;
    let mut v = [s[0], s[1], s[2]];
    v.sort_by(|a, b| b.partial_cmp(a).unwrap());
    (v[0] - v[1]) / (v[0] + v[1])
}
fn kmat(f: f64, w: f64, h: f64) -> Matrix3<f64> {
    Matrix3::new(f, 0.0, w / 2.0, 0.0, f, h / 2.0, 0.0, 0.0, 1.0)
}
fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let db = Database::open_read_only(&args[1])?;
    let images = db.images()?;
    let cams: BTreeMap<u32, _> = db
        .cameras()?
        .into_iter()
        .map(|c| (c.camera_id, c))
        .collect();
    let group = |name: &str| name.split('/').next().unwrap().to_string();
    let info: BTreeMap<u32, (String, String, f64, f64)> = images
        .iter()
        .map(|i| {
            let c = &cams[&i.camera_id];
            (
                i.image_id,
                (
                    i.name.clone(),
                    group(&i.name),
                    c.width as f64,
                    c.height as f64,
                ),
            )
        })
        .collect();
    let groups: Vec<String> = {
        let mut g: Vec<_> = info.values().map(|v| v.1.clone()).collect();
        g.sort();
        g.dedup();
        g
    };
    let mut pairs = vec![];
    for ((a, b), g) in db.all_two_view_geometries()? {
        let Some(f) = g.f else { continue };
        let fm = Matrix3::from_row_slice(&f);
        pairs.push((a, b, fm, g.inlier_matches.len()));
    }
    let prior = 1.2
        * cams
            .values()
            .map(|c| c.width.max(c.height) as f64)
            .fold(0.0, f64::max);
    let steps: Vec<f64> = (-40..=40)
        .map(|k| prior * 2f64.powf(k as f64 / 20.0))
        .collect();
    // joint grid over two groups
    assert!(groups.len() <= 2);
    let mut best = (f64::MAX, 0.0, 0.0);
    for &fa in &steps {
        for &fb in &steps {
            let foc = |gname: &str| if *gname == groups[0] { fa } else { fb };
            let mut errs: Vec<f64> = pairs
                .iter()
                .map(|(a, b, f, _)| {
                    let (ia, ib) = (&info[a], &info[b]);
                    calib_err(
                        f,
                        &kmat(foc(&ia.1), ia.2, ia.3),
                        &kmat(foc(&ib.1), ib.2, ib.3),
                    )
                })
                .collect();
            errs.sort_by(|a, b| a.partial_cmp(b).unwrap());
            // robust: mean of the smallest half
            let m: f64 = errs[..errs.len() / 2].iter().sum::<f64>() / (errs.len() / 2) as f64;
            if m < best.0 {
                best = (m, fa, fb);
            }
        }
    }
    if let (Some(a), Some(b)) = (args.get(2), args.get(3)) {
        best.1 = a.parse()?;
        best.2 = b.parse()?;
    }
    eprintln!(
        "groups {:?} focal {:.1} {:.1} cost {:.4}",
        groups, best.1, best.2, best.0
    );
    for (a, b, f, n) in &pairs {
        let (ia, ib) = (&info[a], &info[b]);
        let foc = |g: &str| if *g == groups[0] { best.1 } else { best.2 };
        let e = calib_err(
            f,
            &kmat(foc(&ia.1), ia.2, ia.3),
            &kmat(foc(&ib.1), ib.2, ib.3),
        );
        println!("{} {} {} {:.4}", ia.0, ib.0, n, e);
    }
    Ok(())
}
