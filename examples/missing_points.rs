//! Trial of a missing-correspondence test for `tiepoint refine`'s image check
//! (docs/decisions/192-image-check.md, "Tried, not kept (continued)"): per
//! image, the model's points it should see by the model (in front, inside the frame,
//! seen by two other images, one of them from within ANGLE degrees (default 30) at
//! 0.5-2 times the distance) and the share of them it observes; and the flatness of
//! the points it observes that two other images observe too (their smallest principal
//! standard deviation over their median distance from it). With GT, each image's
//! error by `trimmed_errors` (built beside this example) is printed too.
//! Usage: `cargo run --release --example missing_points -- MODEL [GT|-] [ANGLE]`.
use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Vector3;
use tiepoint::colmap::model::read_model;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let rec = read_model(Path::new(&args[1]))?;
    let angle: f64 = args.get(3).map(|a| a.parse()).transpose()?.unwrap_or(30.0);
    let gt_err: BTreeMap<String, f64> = if let Some(g) = args.get(2).filter(|g| *g != "-") {
        let beside = std::env::current_exe()?.with_file_name("trimmed_errors");
        let out = std::process::Command::new(beside)
            .arg(&args[1])
            .arg(g)
            .output()?;
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| {
                let f: Vec<&str> = l.split_whitespace().collect();
                Some((f.first()?.to_string(), f.get(1)?.parse().ok()?))
            })
            .collect()
    } else {
        BTreeMap::new()
    };
    let poses: BTreeMap<u32, _> = rec
        .images
        .iter()
        .map(|(&id, im)| (id, im.cam_from_world()))
        .collect();
    let centres: BTreeMap<u32, Vector3<f64>> = poses
        .iter()
        .map(|(&id, p)| (id, p.camera_center_in_world()))
        .collect();
    let cos_max = angle.to_radians().cos();
    for (&j, im) in &rec.images {
        let cam = &rec.cameras[&im.camera_id];
        let (mut expected, mut seen, mut own) = (0usize, 0usize, 0usize);
        let mut placed: Vec<Vector3<f64>> = Vec::new();
        for p in rec.points3d.values() {
            let x = Vector3::new(p.xyz[0], p.xyz[1], p.xyz[2]);
            let observed = p.track.iter().any(|t| t.image_id == j);
            if observed {
                own += 1;
                let mut ids: Vec<u32> = p.track.iter().map(|t| t.image_id).collect();
                ids.sort_unstable();
                ids.dedup();
                if ids.len() >= 3 {
                    placed.push(Vector3::new(p.xyz[0], p.xyz[1], p.xyz[2]));
                }
            }
            let others: Vec<u32> = p
                .track
                .iter()
                .map(|t| t.image_id)
                .filter(|&k| k != j)
                .collect();
            if others.len() < 2 {
                continue;
            }
            let xc = poses[&j].transform_point(&x);
            if xc.z <= 0.0 {
                continue;
            }
            let Some(uv) = cam.model.project(&cam.params, [xc.x, xc.y, xc.z]) else {
                continue;
            };
            if uv[0] < 0.0 || uv[1] < 0.0 || uv[0] >= cam.width as f64 || uv[1] >= cam.height as f64
            {
                continue;
            }
            let dj = x - centres[&j];
            let near = others.iter().any(|k| {
                let dk = x - centres[k];
                let r = dj.norm() / dk.norm();
                (0.5..=2.0).contains(&r) && dj.dot(&dk) / (dj.norm() * dk.norm()) >= cos_max
            });
            if !near {
                continue;
            }
            expected += 1;
            if observed {
                seen += 1;
            }
        }
        // Flatness of the points placed without the image: the spread off their best
        // plane (smallest principal standard deviation) over their median distance.
        let flat = if placed.len() >= 3 {
            let n = placed.len() as f64;
            let mean = placed.iter().sum::<Vector3<f64>>() / n;
            let cov = placed
                .iter()
                .map(|x| (x - mean) * (x - mean).transpose())
                .sum::<nalgebra::Matrix3<f64>>()
                / n;
            let low = cov.symmetric_eigenvalues().min().max(0.0).sqrt();
            let mut d: Vec<f64> = placed.iter().map(|x| (x - centres[&j]).norm()).collect();
            d.sort_by(f64::total_cmp);
            low / d[d.len() / 2]
        } else {
            f64::NAN
        };
        let err = gt_err
            .get(&im.name)
            .map(|e| format!("{e:.2}"))
            .unwrap_or("-".into());
        println!(
            "{} own {} expected {} seen {} share {:.3} flat {:.3} err {}",
            im.name,
            own,
            expected,
            seen,
            seen as f64 / expected.max(1) as f64,
            flat,
            err
        );
    }
    Ok(())
}
