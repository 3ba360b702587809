//! Per-image camera error of a model against ground truth after a trimmed similarity
//! alignment: the similarity is fitted again on the images within three times the
//! median error (at least 0.5 GT units) until the set is stable, so a group of wrong
//! images does not spread its error over the right ones (`tiepoint eval model` fits on
//! every image). One line per image: `name position_error rotation_error_deg`.
//! Usage: `cargo run --release --example trimmed_errors -- MODEL GT`.
use std::path::Path;

use nalgebra::Vector3;
use tiepoint::colmap::model::read_model;
use tiepoint::eval::gt::read_ground_truth;
use tiepoint::geometry::rigid3::rotation_angle_between_deg;
use tiepoint::geometry::similarity::umeyama;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let rec = read_model(Path::new(&args[1]))?;
    let gt = read_ground_truth(Path::new(&args[2]))?;
    let mut rows = Vec::new();
    for image in rec.images.values() {
        if let Some(g) = gt.cameras.get(&image.name) {
            rows.push((image, g));
        }
    }
    let centres: Vec<(Vector3<f64>, Vector3<f64>)> = rows
        .iter()
        .map(|(i, g)| {
            (
                i.cam_from_world().camera_center_in_world(),
                g.center_in_world(),
            )
        })
        .collect();
    let mut keep = vec![true; rows.len()];
    let mut sim = None;
    for _ in 0..20 {
        let (src, dst): (Vec<_>, Vec<_>) = centres
            .iter()
            .zip(&keep)
            .filter(|(_, &k)| k)
            .map(|(c, _)| *c)
            .unzip();
        let s = umeyama(&src, &dst)?;
        let errors: Vec<f64> = centres
            .iter()
            .map(|(m, g)| (s.transform_point(m) - g).norm())
            .collect();
        let mut kept: Vec<f64> = errors
            .iter()
            .zip(&keep)
            .filter(|(_, &k)| k)
            .map(|(e, _)| *e)
            .collect();
        kept.sort_by(f64::total_cmp);
        let limit = (3.0 * kept[kept.len() / 2]).max(0.5);
        let next: Vec<bool> = errors.iter().map(|&e| e < limit).collect();
        sim = Some(s);
        if next == keep || next.iter().filter(|&&k| k).count() < 3 {
            break;
        }
        keep = next;
    }
    let s = sim.expect("one fit");
    for ((image, g), (m, c)) in rows.iter().zip(&centres) {
        let r = image.cam_from_world().rotation_matrix() * s.rotation.transpose();
        println!(
            "{} {:.3} {:.2}",
            image.name,
            (s.transform_point(m) - c).norm(),
            rotation_angle_between_deg(&r, &g.cam_from_world.rotation_matrix())
        );
    }
    Ok(())
}
