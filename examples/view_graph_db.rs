//! Runs the view-graph check on the verified pairs of an existing COLMAP database and
//! prints each pair's verdict as JSON lines (`image1 image2 kept triangles judged
//! consistent best`): the development loop of `geometry::view_graph` without
//! rematching. Usage: `cargo run --release --example view_graph_db -- DB [agreement
//! neighbourhood min_chains max_disagreement]`.
use std::collections::BTreeMap;

use tiepoint::colmap::database::Database;
use tiepoint::geometry::view_graph::{check_view_graph, PairPoints, ViewGraphOptions};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let db = Database::open_read_only(&args[1])?;
    let mut options = ViewGraphOptions::default();
    let get = |k: usize| args.get(k).map(|s| s.parse::<f64>()).transpose();
    if let Some(v) = get(2)? {
        options.agreement = v;
    }
    if let Some(v) = get(3)? {
        options.neighbourhood = v;
    }
    if let Some(v) = get(4)? {
        options.min_chains = v as usize;
    }
    if let Some(v) = get(5)? {
        options.max_disagreement = v;
    }
    let images = db.images()?;
    let cameras: BTreeMap<u32, [u32; 2]> = db
        .cameras()?
        .into_iter()
        .map(|c| (c.camera_id, [c.width as u32, c.height as u32]))
        .collect();
    let names: BTreeMap<u32, String> = images
        .iter()
        .map(|i| (i.image_id, i.name.clone()))
        .collect();
    let sizes: BTreeMap<u32, [u32; 2]> = images
        .iter()
        .map(|i| (i.image_id, cameras[&i.camera_id]))
        .collect();
    let mut keypoints = BTreeMap::new();
    for i in &images {
        keypoints.insert(
            i.image_id,
            db.keypoints(i.image_id)?
                .unwrap_or_else(|| tiepoint::colmap::database::Keypoints::from_xy(&[])),
        );
    }
    let mut pairs = Vec::new();
    for ((a, b), g) in db.all_two_view_geometries()? {
        let xy = |id: u32, k: u32| {
            let p = keypoints[&id].xy(k as usize).expect("keypoint");
            [f64::from(p[0]), f64::from(p[1])]
        };
        pairs.push(PairPoints {
            image_id1: a,
            image_id2: b,
            points1: g.inlier_matches.iter().map(|m| xy(a, m[0])).collect(),
            points2: g.inlier_matches.iter().map(|m| xy(b, m[1])).collect(),
        });
    }
    let started = std::time::Instant::now();
    let report = check_view_graph(&pairs, &sizes, &options)?;
    eprintln!(
        "{} triangles, {} judged, {} consistent; {} pairs checked, {} dropped; {:.2} s",
        report.triangles,
        report.judged_triangles,
        report.consistent_triangles,
        report.pairs.len(),
        report.dropped().count(),
        started.elapsed().as_secs_f64()
    );
    for v in &report.pairs {
        println!(
            "{}",
            serde_json::json!({
                "image1": names[&v.image_id1], "image2": names[&v.image_id2], "kept": v.kept,
                "triangles": v.triangles, "judged": v.judged, "consistent": v.consistent, "votes": [v.confirming, v.contradicting],
                "best": v.best.map(|b| (names[&b.third_image_id].clone(), b.agreeing, b.closed)),
            })
        );
    }
    // OUT=copy.db: a copy of the database with the dropped pairs' geometries
    // DEGENERATE without inliers (KEEP=a file of `name1 name2` lines overrides the
    // verdicts: only those pairs are kept).
    if let Ok(out) = std::env::var("OUT") {
        let keep: Option<std::collections::BTreeSet<(String, String)>> = match std::env::var("KEEP")
        {
            Ok(f) => Some(
                std::fs::read_to_string(f)?
                    .lines()
                    .filter_map(|l| l.split_once(' '))
                    .map(|(a, b)| (a.to_string(), b.to_string()))
                    .collect(),
            ),
            Err(_) => None,
        };
        db.copy_to(std::path::Path::new(&out))?;
        let mut copy = Database::open(&out)?;
        let mut writer = copy.writer(true)?;
        let degenerate = tiepoint::colmap::database::TwoViewGeometry::from_inliers(
            tiepoint::colmap::database::TwoViewConfig::Degenerate,
            Vec::new(),
        );
        for v in &report.pairs {
            let (a, b) = (names[&v.image_id1].clone(), names[&v.image_id2].clone());
            let kept = match &keep {
                Some(k) => k.contains(&(a.clone(), b.clone())) || k.contains(&(b, a)),
                None => v.kept,
            };
            if !kept {
                writer.write_two_view_geometry(v.image_id1, v.image_id2, &degenerate)?;
            }
        }
        writer.commit()?;
    }
    if let Ok(path) = std::env::var("TRIANGLES") {
        let mut out = String::new();
        for (t, c) in &report.triangle_chains {
            out += &format!(
                "{} {} {} {} {}\n",
                names[&t[0]], names[&t[1]], names[&t[2]], c.closed, c.agreeing
            );
        }
        std::fs::write(path, out)?;
    }
    Ok(())
}
