//! Scores to choose pairs by, for every pair of a folder of images
//! (docs/decisions/191-retrieval-pairs.md, "Pairs by low-resolution matching").
//!
//! `lowres_scores IMAGES STORE > scores.txt`: one line `image1 image2 vlad lowres` per
//! pair: the similarity `--pairs retrieval:N` ranks by and the score `--pairs
//! lowres:N` ranks by (the library's own computations; features read from STORE when
//! there, computed and kept there otherwise).
//!
//! `lowres_scores IMAGES STORE geometric > scores.txt`: the variant measured against
//! it, one line `image1 image2 best_k mutual_0..mutual_7 geometric`: A upright against
//! B under its eight 45° turns at 256 px, `mutual_k` the coarse mutual-match count
//! against turn k and `geometric` the geometric score (matches consistent with one
//! fundamental matrix) at the best turn.
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::bail;
use rayon::prelude::*;
use tiepoint::matcher::coarse::{match_coarse, CoarseOptions};
use tiepoint::matcher::network::DESC_DIM;
use tiepoint::matcher::options::DEFAULT_SCORING_IMAGE_SIZE;
use tiepoint::matcher::retrieval::{similarity_matrix, FeatureRetriever};
use tiepoint::matcher::scoring::{best_orientation, geometric_score};
use tiepoint::util::image_files::find_images;

#[path = "common/cpu_features.rs"]
mod cpu_features;
use cpu_features::cpu_features;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let geometric = match args.get(3).map(String::as_str) {
        _ if args.len() < 3 || args.len() > 4 => None,
        None => Some(false),
        Some("geometric") => Some(true),
        Some(_) => None,
    };
    let Some(geometric) = geometric else {
        bail!("usage: lowres_scores IMAGES STORE [geometric] > scores.txt");
    };
    let image_path = PathBuf::from(&args[1]);
    let names = find_images(&image_path)?;
    let setup = cpu_features(&image_path, &names, Some(Path::new(&args[2])))?;
    let extractor = setup.extractor();
    if !geometric {
        let retriever = FeatureRetriever::new(&extractor, DEFAULT_SCORING_IMAGE_SIZE);
        let (descriptors, _) = retriever.descriptors();
        let vlad = similarity_matrix(&descriptors);
        let (lowres, _) = retriever.lowres_scores()?;
        let n = names.len();
        let mut out = std::io::stdout().lock();
        for i in 0..n {
            for j in i + 1..n {
                writeln!(
                    out,
                    "{} {} {} {}",
                    names[i],
                    names[j],
                    vlad[i * n + j],
                    lowres[i * n + j]
                )?;
            }
        }
        return Ok(());
    }
    let started = std::time::Instant::now();
    let ks: Vec<u8> = (0..8).collect();
    let features: Vec<_> = (0..names.len())
        .map(|i| extractor.features_many(i, DEFAULT_SCORING_IMAGE_SIZE, 1, &ks))
        .collect::<Result<_, _>>()?;
    eprintln!(
        "features of {} images: {:.1} s",
        names.len(),
        started.elapsed().as_secs_f64()
    );
    let pairs: Vec<(usize, usize)> = (0..names.len())
        .flat_map(|i| (i + 1..names.len()).map(move |j| (i, j)))
        .collect();
    let options = CoarseOptions::default();
    let started = std::time::Instant::now();
    let lines: Vec<String> = pairs
        .par_iter()
        .map(|&(a, b)| -> anyhow::Result<String> {
            let fa = &features[a][0];
            let mut mutual = Vec::with_capacity(8);
            let mut matches = Vec::with_capacity(8);
            for fb in &features[b] {
                let m = match_coarse(&fa.desc, &fb.desc, DESC_DIM, &options)?;
                mutual.push(m.len());
                matches.push(m);
            }
            let k = best_orientation(&mutual) as usize;
            let geometric = geometric_score(fa, &features[b][k], &matches[k]);
            let counts: Vec<String> = mutual.iter().map(|c| c.to_string()).collect();
            Ok(format!(
                "{} {} {k} {} {geometric}",
                names[a],
                names[b],
                counts.join(" ")
            ))
        })
        .collect::<Result<_, _>>()?;
    eprintln!(
        "{} pairs at {} px: {:.1} s",
        pairs.len(),
        DEFAULT_SCORING_IMAGE_SIZE,
        started.elapsed().as_secs_f64()
    );
    let mut out = std::io::stdout().lock();
    for l in lines {
        writeln!(out, "{l}")?;
    }
    Ok(())
}
