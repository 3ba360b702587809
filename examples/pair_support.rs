//! A trial of per-pair support statistics (docs/decisions/190-view-graph-check.md): for
//! every pair of a database with raw matches, one line `image1 image2 matches n1 n2 n0`:
//! the inliers of the best F (seven-point RANSAC, Sampson, THRESHOLD px, default 1.0 as
//! the verification), of the best F on the matches left after removing those, and of the
//! best F on the matches with B's side permuted (chance support for these keypoints).
//! Usage: `cargo run --release --example pair_support -- DB [THRESHOLD]`.
use nalgebra::Vector2;
use std::collections::BTreeMap;
use tiepoint::colmap::database::{image_ids_to_pair_id, Database};
use tiepoint::geometry::two_view::{estimate_fundamental_ransac, EpipolarDistance, RansacOptions};
use tiepoint::geometry::verify::VerifyOptions;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let db = Database::open_read_only(&args[1])?;
    let thr: f64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1.0);
    // The verification's sampling settings, so n1 is the verified pairs' support.
    let verify = VerifyOptions::default();
    let images = db.images()?;
    let names: BTreeMap<u32, String> = images
        .iter()
        .map(|i| (i.image_id, i.name.clone()))
        .collect();
    let mut kps = BTreeMap::new();
    for i in &images {
        kps.insert(i.image_id, db.keypoints(i.image_id)?.unwrap());
    }
    for ((a, b), m) in db.all_matches()? {
        let xy = |id: u32, k: u32| {
            let p = kps[&id].xy(k as usize).unwrap();
            Vector2::new(f64::from(p[0]), f64::from(p[1]))
        };
        let x1: Vec<_> = m.iter().map(|q| xy(a, q[0])).collect();
        let x2: Vec<_> = m.iter().map(|q| xy(b, q[1])).collect();
        let opts = RansacOptions {
            max_error: thr,
            confidence: verify.confidence,
            max_iterations: verify.max_iterations,
            seed: verify.seed ^ image_ids_to_pair_id(a, b),
        };
        let run = |x1: &[Vector2<f64>], x2: &[Vector2<f64>]| {
            estimate_fundamental_ransac(x1, x2, &opts, EpipolarDistance::Sampson).unwrap()
        };
        let e1 = run(&x1, &x2);
        let n1 = e1.as_ref().map_or(0, |e| e.num_inliers);
        let (r1, r2): (Vec<_>, Vec<_>) = match &e1 {
            Some(e) => x1
                .iter()
                .zip(&x2)
                .zip(&e.inlier_mask)
                .filter(|(_, &i)| !i)
                .map(|((p, q), _)| (*p, *q))
                .unzip(),
            None => (x1.clone(), x2.clone()),
        };
        let n2 = run(&r1, &r2).map_or(0, |e| e.num_inliers);
        // A fixed permutation (a stride coprime with n) of B's side.
        let n = x2.len();
        let mut stride = (n as f64 * 0.618) as usize | 1;
        while n > 1 && gcd(stride, n) != 1 {
            stride += 2;
        }
        let xs: Vec<_> = (0..n).map(|i| x2[(i * stride + 7) % n.max(1)]).collect();
        let n0 = run(&x1, &xs).map_or(0, |e| e.num_inliers);
        println!(
            "{} {} {} {} {} {}",
            names[&a],
            names[&b],
            m.len(),
            n1,
            n2,
            n0
        );
    }
    Ok(())
}
fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}
