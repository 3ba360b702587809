//! The image check of `tiepoint refine` (docs/decisions/192-image-check.md) on a model
//! and its database, without refining: one line per verified pair of two registered
//! images (`PAIR image1 image2 verified_matches median_epipolar_px`), then one line per
//! image the check removes, in order (`REMOVE name agree M (P) contradict M (P) group
//! NAMES REASON observations N`; the counts of a group are over the pairs across its
//! boundary).
//! The threshold is measured as `tiepoint refine` does unless MAX_ERROR_PX is given;
//! the first line names it (`THRESHOLD px [verification px + model px]`).
//! Usage: `cargo run --release --example model_conflicts -- DB MODEL [MAX_ERROR_PX]`.
use std::collections::BTreeMap;
use std::path::Path;

use tiepoint::colmap::database::Database;
use tiepoint::colmap::model::read_model;
use tiepoint::refine::image_check::{contradicted_images, measure_max_error, DEFAULT_MAX_ERROR_PX};
use tiepoint::refine::pair_check::check_pairs;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let db = Database::open_read_only(&args[1])?;
    let rec = read_model(Path::new(&args[2]))?;
    let geometries = db.all_two_view_geometries()?;
    let mut keypoints = BTreeMap::new();
    for &id in rec.images.keys() {
        if let Some(k) = db.keypoints(id)? {
            keypoints.insert(id, k);
        }
    }
    let max_error: f64 = match args.get(3) {
        Some(s) => {
            println!("THRESHOLD {s}");
            s.parse()?
        }
        None => match measure_max_error(&rec, &geometries, &keypoints)? {
            Some(m) => {
                println!(
                    "THRESHOLD {:.3} verification {:.3} ({} pairs) model {:.3} ({} matches)",
                    m.max_error_px,
                    m.verification_px,
                    m.verification_pairs,
                    m.model_px,
                    m.model_matches
                );
                m.max_error_px
            }
            None => {
                println!("THRESHOLD {DEFAULT_MAX_ERROR_PX} (not measurable)");
                DEFAULT_MAX_ERROR_PX
            }
        },
    };
    for c in check_pairs(&rec, &geometries, &keypoints)? {
        println!(
            "PAIR {} {} {} {:.2}",
            rec.images[&c.image_id1].name,
            rec.images[&c.image_id2].name,
            c.num_matches,
            c.median_error_px
        );
    }
    for r in contradicted_images(&rec, &geometries, &keypoints, max_error)? {
        println!(
            "REMOVE {} agree {} ({}) contradict {} ({}) group {} {:?} observations {}",
            r.name,
            r.agreeing_matches,
            r.agreeing_pairs,
            r.contradicting_matches,
            r.contradicting_pairs,
            r.group.join(","),
            r.reason,
            r.observations
        );
    }
    Ok(())
}
