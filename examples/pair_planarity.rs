//! A trial (docs/decisions/192-image-check.md): for each verified pair, the share of its
//! verified matches one homography explains (RANSAC over 2,000 samples, 4-point DLT,
//! THRESHOLD px transfer error in image 2, default 4) and the mean height of the
//! matches in each image (a fraction of its height), one line
//! `image1 image2 verified homography_inliers share mean_y1 mean_y2`.
//! Usage: `cargo run --release --example pair_planarity -- DB [THRESHOLD]`.
use nalgebra::{DMatrix, Matrix3, Vector2, Vector3};
use std::collections::BTreeMap;
use tiepoint::colmap::database::Database;

fn dlt(p: &[Vector2<f64>], q: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let n = p.len();
    let mut a = DMatrix::<f64>::zeros(2 * n, 9);
    for i in 0..n {
        let (x, y, u, v) = (p[i].x, p[i].y, q[i].x, q[i].y);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for j in 0..9 {
            a[(2 * i, j)] = r1[j];
            a[(2 * i + 1, j)] = r2[j];
        }
    }
    let ata = a.transpose() * &a;
    let eig = ata.symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = eig.eigenvectors.column(k);
    Some(Matrix3::new(
        h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8],
    ))
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let db = Database::open_read_only(&args[1])?;
    let thr: f64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(4.0);
    let images = db.images()?;
    let names: BTreeMap<u32, String> = images
        .iter()
        .map(|i| (i.image_id, i.name.clone()))
        .collect();
    let cams = db.cameras()?;
    let size: BTreeMap<u32, (f64, f64)> = images
        .iter()
        .map(|i| {
            let c = cams.iter().find(|c| c.camera_id == i.camera_id).unwrap();
            (i.image_id, (c.width as f64, c.height as f64))
        })
        .collect();
    let mut kps = BTreeMap::new();
    for i in &images {
        kps.insert(i.image_id, db.keypoints(i.image_id)?.unwrap());
    }
    let mut rng: u64 = 0x9e3779b97f4a7c15;
    let mut next = |n: usize| {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng % n as u64) as usize
    };
    for ((a, b), g) in db.all_two_view_geometries()? {
        let m = &g.inlier_matches;
        if m.len() < 8 {
            continue;
        }
        let xy = |id: u32, k: u32| {
            let p = kps[&id].xy(k as usize).unwrap();
            Vector2::new(f64::from(p[0]), f64::from(p[1]))
        };
        let x1: Vec<_> = m.iter().map(|q| xy(a, q[0])).collect();
        let x2: Vec<_> = m.iter().map(|q| xy(b, q[1])).collect();
        let mut best = 0;
        for _ in 0..2000 {
            let s: Vec<usize> = (0..4).map(|_| next(x1.len())).collect();
            if s[0] == s[1]
                || s[0] == s[2]
                || s[0] == s[3]
                || s[1] == s[2]
                || s[1] == s[3]
                || s[2] == s[3]
            {
                continue;
            }
            let p: Vec<_> = s.iter().map(|&i| x1[i]).collect();
            let q: Vec<_> = s.iter().map(|&i| x2[i]).collect();
            let Some(h) = dlt(&p, &q) else { continue };
            let n = x1
                .iter()
                .zip(&x2)
                .filter(|(p, q)| {
                    let w = h * Vector3::new(p.x, p.y, 1.0);
                    if w.z.abs() < 1e-12 {
                        return false;
                    }
                    let d1 = (Vector2::new(w.x / w.z, w.y / w.z) - *q).norm();
                    d1 <= thr
                })
                .count();
            best = best.max(n);
        }
        let h2 = size[&b].1;
        let h1 = size[&a].1;
        let my2 = x2.iter().map(|p| p.y / h2).sum::<f64>() / x2.len() as f64;
        let my1 = x1.iter().map(|p| p.y / h1).sum::<f64>() / x1.len() as f64;
        println!(
            "{} {} {} {} {:.3} {:.3} {:.3}",
            names[&a],
            names[&b],
            m.len(),
            best,
            best as f64 / m.len() as f64,
            my1,
            my2
        );
    }
    Ok(())
}
