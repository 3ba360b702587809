//! Recall of `--pairs retrieval:N` against the pairs that truly overlap
//! (docs/decisions/191-retrieval-pairs.md).
//!
//! `counts DB SEED [SCENE W H]`: for every verified pair of DB (an exhaustive `tiepoint
//! match` of the rendered city scene of SEED at 800x600, or of SCENE `city` or
//! `city_large` at WxH), the matches correct by the scene's exact geometry
//! (`eval::rendered_matches::gt_correct`) and all of them, one
//! `image1 image2 correct inliers` line per pair.
//!
//! `recall IMAGES COUNTS MIN N[,N…] [STORE]`: the retrieval pairs of the images under
//! IMAGES (features at 256 px, cached in STORE when given: the exhaustive run's match
//! store reuses its feature maps) against the pairs of COUNTS with at least MIN correct
//! matches; prints, per N, the pairs chosen, the overlapping pairs found and the recall
//! (with TIEPOINT_RETRIEVAL_VARIANTS set, also for other codebook sizes and without
//! the mean removed).
//!
//! `scores COUNTS MIN N[,N…] SCORES COLUMN [SHORT_COLUMN M]`: the same for pairs
//! chosen from a file of per-pair scores (`image1 image2 score…` lines over every
//! pair, as `examples/lowres_scores` writes them): each image's N best by the score in
//! COLUMN (1-based; ties by name); with SHORT_COLUMN, the N best of its M best by
//! that column (a shortlist reranked).
//!
//! Usage: `cargo run --release --example retrieval_recall -- counts ex0.db 0 > c0.txt`,
//! then `… -- recall scene0/images c0.txt 100 5,10,20 ex0.db.tiepoint`.
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use tiepoint::colmap::database::Database;
use tiepoint::eval::rendered_matches::{gt_correct, pair_matches, GT_MATCH_TOLERANCE_PX};
use tiepoint::matcher::options::DEFAULT_SCORING_IMAGE_SIZE;
use tiepoint::matcher::retrieval::{
    describe_with, similarity_matrix, top_pairs_of, DescriptorParams, FeatureRetriever,
};
use tiepoint::synthetic::export::{SceneKind, SceneSpec};
use tiepoint::synthetic::render::RenderScene;
use tiepoint::util::image_files::find_images;

#[path = "common/cpu_features.rs"]
mod cpu_features;
use cpu_features::cpu_features;

fn counts(db_path: &str, seed: u64, kind: SceneKind, (w, h): (u32, u32)) -> anyhow::Result<()> {
    let SceneSpec::City(options) = SceneSpec::scaled(kind, w, h, seed) else {
        bail!("the city scene");
    };
    let scene = RenderScene::generate(&options)?;
    let db = Database::open_read_only(Path::new(db_path))?;
    let names: std::collections::BTreeMap<u32, String> = db
        .images()?
        .into_iter()
        .map(|i| (i.image_id, i.name))
        .collect();
    let camera = |name: &str| {
        scene
            .cameras
            .iter()
            .find(|c| name.ends_with(&c.name) || c.name.ends_with(name))
    };
    for ((a, b), _) in db.all_two_view_geometries()? {
        let (na, nb) = (&names[&a], &names[&b]);
        let (Some(ca), Some(cb)) = (camera(na), camera(nb)) else {
            bail!("no scene camera for {na} or {nb}");
        };
        let matches = pair_matches(&db, na, nb)?;
        let correct = matches
            .iter()
            .filter(|(pa, pb)| gt_correct(&scene, ca, cb, *pa, *pb, GT_MATCH_TOLERANCE_PX))
            .count();
        println!("{na} {nb} {correct} {}", matches.len());
    }
    Ok(())
}

fn recall(
    images: &str,
    counts: &str,
    min: usize,
    ns: &str,
    store: Option<&str>,
) -> anyhow::Result<()> {
    let image_path = PathBuf::from(images);
    let names = find_images(&image_path)?;
    let overlapping = overlapping_pairs(counts, min, &names)
        .with_context(|| format!("the images under {images}"))?;
    let setup = cpu_features(&image_path, &names, store.map(Path::new))?;
    let extractor = setup.extractor();
    let retriever = FeatureRetriever::new(&extractor, DEFAULT_SCORING_IMAGE_SIZE);
    let all = names.len() * (names.len() - 1) / 2;
    println!(
        "{} images, {all} pairs, {} with at least {min} correct matches",
        names.len(),
        overlapping.len()
    );
    let ns: Vec<usize> = ns.split(',').map(str::parse).collect::<Result<_, _>>()?;
    let (cells, _) = retriever.cells();
    // The defaults first (what `--pairs retrieval:N` runs), then the variants measured
    // against them when TIEPOINT_RETRIEVAL_VARIANTS is set.
    let mut variants = vec![DescriptorParams::default()];
    if std::env::var_os("TIEPOINT_RETRIEVAL_VARIANTS").is_some() {
        for words in [16, 32, 64, 128] {
            for subtract_mean in [true, false] {
                variants.push(DescriptorParams {
                    words,
                    subtract_mean,
                });
            }
        }
    }
    println!("words | mean removed | turns | N | pairs | overlapping found | recall | aerial-aerial | aerial-ground | ground-ground");
    // Turns kept: 8 (the default), or 1: the image as it is.
    let mut runs: Vec<(DescriptorParams, usize)> = variants.iter().map(|&v| (v, 8)).collect();
    runs.insert(1, (DescriptorParams::default(), 1));
    for (params, turns) in runs {
        let started = std::time::Instant::now();
        let mut descriptors = describe_with(&cells, params);
        for d in descriptors.iter_mut().flatten() {
            d.turns.truncate(turns);
        }
        let scores = similarity_matrix(&descriptors);
        let seconds = started.elapsed().as_secs_f64();
        for &n in &ns {
            let pairs = top_pairs_of(&scores, names.len(), n);
            println!(
                "{} | {} | {turns} | {n} | {}",
                params.words,
                params.subtract_mean,
                found_row(&names, &overlapping, &pairs)
            );
            if params == DescriptorParams::default() && turns == 8 && n == ns[0] {
                let chosen: BTreeSet<_> = pairs.into_iter().collect();
                for p in overlapping.difference(&chosen) {
                    eprintln!("missed at N = {n}: {} {}", names[p.0], names[p.1]);
                }
            }
        }
        eprintln!("{params:?}: descriptors and similarities {seconds:.1} s");
    }
    Ok(())
}

/// `pairs | found of all | recall | aerial-aerial | aerial-ground | ground-ground` of
/// a pair list against the overlapping pairs.
fn found_row(
    names: &[String],
    overlapping: &BTreeSet<(usize, usize)>,
    pairs: &[(usize, usize)],
) -> String {
    let kind = |p: &(usize, usize)| {
        let aerial = |i: usize| names[i].starts_with("aerial");
        usize::from(!aerial(p.0)) + usize::from(!aerial(p.1))
    };
    let found = pairs.iter().filter(|p| overlapping.contains(p)).count();
    let by_kind: Vec<String> = (0..3)
        .map(|k| {
            let of = overlapping.iter().filter(|p| kind(p) == k).count();
            let hit = pairs
                .iter()
                .filter(|p| kind(p) == k && overlapping.contains(p))
                .count();
            format!("{hit}/{of}")
        })
        .collect();
    format!(
        "{} | {found} of {} | {:.3} | {}",
        pairs.len(),
        overlapping.len(),
        found as f64 / overlapping.len().max(1) as f64,
        by_kind.join(" | ")
    )
}

/// The overlapping pairs of COUNTS (at least `min` correct matches) as indices into
/// `names`.
fn overlapping_pairs(
    counts: &str,
    min: usize,
    names: &[String],
) -> anyhow::Result<BTreeSet<(usize, usize)>> {
    let index = |n: &str| names.iter().position(|m| m == n);
    let mut overlapping = BTreeSet::new();
    let text = std::fs::read_to_string(counts).with_context(|| counts.to_string())?;
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        let (Some(i), Some(j)) = (index(w[0]), index(w[1])) else {
            bail!("{counts}: {line}: an image the scores do not hold");
        };
        if w[2].parse::<usize>()? >= min {
            overlapping.insert((i.min(j), i.max(j)));
        }
    }
    Ok(overlapping)
}

fn recall_scores(
    counts: &str,
    min: usize,
    ns: &str,
    scores_path: &str,
    column: usize,
    shortlist: Option<(usize, usize)>,
) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(scores_path).with_context(|| scores_path.to_string())?;
    let mut rows = Vec::new();
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        let value = |c: usize| -> anyhow::Result<f64> {
            match w.get(c.wrapping_sub(1)) {
                Some(v) if c > 2 => Ok(v.parse()?),
                _ => bail!("{scores_path}: {line}: no score column {c}"),
            }
        };
        let short = shortlist.map(|(c, _)| value(c)).transpose()?;
        rows.push((w[0].to_owned(), w[1].to_owned(), value(column)?, short));
    }
    let mut names: Vec<String> = rows
        .iter()
        .flat_map(|r| [r.0.clone(), r.1.clone()])
        .collect();
    names.sort();
    names.dedup();
    let len = names.len();
    let index = |n: &str| {
        names
            .binary_search_by(|m| m.as_str().cmp(n))
            .expect("a name of the file")
    };
    let (mut score, mut short) = (vec![f64::NAN; len * len], vec![f64::NAN; len * len]);
    for (a, b, v, s) in &rows {
        let (i, j) = (index(a), index(b));
        for (x, y) in [(i, j), (j, i)] {
            score[x * len + y] = *v;
            short[x * len + y] = s.unwrap_or(f64::NAN);
        }
    }
    let overlapping = overlapping_pairs(counts, min, &names)?;
    println!(
        "{len} images, {} scored pairs, {} with at least {min} correct matches",
        rows.len(),
        overlapping.len()
    );
    println!(
        "N | pairs | overlapping found | recall | aerial-aerial | aerial-ground | ground-ground"
    );
    // Highest first, ties by name (index).
    let best = |values: &[f64], i: usize, of: Vec<usize>, n: usize| {
        let mut of = of;
        of.sort_by(|&x, &y| {
            values[i * len + y]
                .total_cmp(&values[i * len + x])
                .then(x.cmp(&y))
        });
        of.truncate(n);
        of
    };
    for n in ns.split(',').map(str::parse::<usize>) {
        let n = n?;
        let mut pairs = Vec::new();
        for i in 0..len {
            let mut others: Vec<usize> = (0..len)
                .filter(|&j| j != i && !score[i * len + j].is_nan())
                .collect();
            if let Some((_, m)) = shortlist {
                others = best(&short, i, others, m);
            }
            pairs.extend(
                best(&score, i, others, n)
                    .into_iter()
                    .map(|j| (i.min(j), i.max(j))),
            );
        }
        pairs.sort();
        pairs.dedup();
        println!("{n} | {}", found_row(&names, &overlapping, &pairs));
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("counts") if args.len() == 4 => {
            counts(&args[2], args[3].parse()?, SceneKind::City, (800, 600))
        }
        Some("counts") if args.len() == 7 => {
            let kind = match args[4].as_str() {
                "city" => SceneKind::City,
                "city_large" => SceneKind::CityLarge,
                other => bail!("scene {other}: city or city_large"),
            };
            counts(
                &args[2],
                args[3].parse()?,
                kind,
                (args[5].parse()?, args[6].parse()?),
            )
        }
        Some("recall") if args.len() >= 6 => recall(
            &args[2],
            &args[3],
            args[4].parse()?,
            &args[5],
            args.get(6).map(String::as_str),
        ),
        Some("scores") if args.len() == 7 || args.len() == 9 => recall_scores(
            &args[2],
            args[3].parse()?,
            &args[4],
            &args[5],
            args[6].parse()?,
            match args.get(7) {
                Some(c) => Some((c.parse()?, args[8].parse()?)),
                None => None,
            },
        ),
        _ => bail!(
            "usage: retrieval_recall counts DB SEED [SCENE W H] | recall IMAGES COUNTS MIN N[,N...] [STORE] | scores COUNTS MIN N[,N...] SCORES COLUMN [SHORT_COLUMN M]"
        ),
    }
}
