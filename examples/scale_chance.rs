//! A trial for an early decision before the scale search (docs/decisions/101-scale-search.md):
//! is the unmagnified full-size match of a pair that the scale search later makes right
//! already above chance? For every pair of a match store whose scale search ran with
//! B upright (three `scale_scores`), the unmagnified coarse match is computed again
//! (features from the store), with its `geometric_score` and the scores of PERMS
//! copies with B's side of the matches shuffled (the chance level for as many matches
//! spread as these are), and the pair's correct-match count from COUNTS
//! (`retrieval_recall counts`), one JSON line per pair.
//! Usage: `cargo run --release --example scale_chance -- IMAGES STORE COUNTS [PERMS]`.
use std::collections::BTreeMap;
use std::path::Path;

use tiepoint::matcher::coarse::{CoarseMatch, CoarseOptions};
use tiepoint::matcher::device::{self, Device};
use tiepoint::matcher::features::{Extractor, FeatureCache, ImageSource};
use tiepoint::matcher::network::xfeat::XFeat;
use tiepoint::matcher::network::StateDict;
use tiepoint::matcher::scoring::geometric_score;
use tiepoint::matcher::store::MatchStore;
use tiepoint::util::image_files::find_images;

#[path = "common/scale_searched.rs"]
mod scale_searched;
use scale_searched::scale_searched_pairs;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (images, store, counts) = (&args[1], &args[2], &args[3]);
    let perms: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(19);
    let names = find_images(Path::new(images))?;
    let mut correct: BTreeMap<(String, String), usize> = BTreeMap::new();
    for line in std::fs::read_to_string(counts)?.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        correct.insert((w[0].to_string(), w[1].to_string()), w[2].parse()?);
    }
    let weights = tiepoint::matcher::weights_path::resolve_weights(None)?;
    let bytes = std::fs::read(&weights)?;
    let state_dict = StateDict::load(&weights)?;
    let net = XFeat::from_state_dict(&state_dict)?;
    let device = device::open(Device::Cpu, net, &state_dict)?;
    let cache = MatchStore::open(Path::new(store), tiepoint::util::hash::fnv1a64(&bytes))?;
    let sources = names
        .iter()
        .map(|n| ImageSource {
            name: n.clone(),
            path: Path::new(images).join(n),
        })
        .collect();
    let extractor = Extractor::new(device.backend(), sources, Some(&cache as &dyn FeatureCache));
    let opts = CoarseOptions::default();
    for p in scale_searched_pairs(Path::new(store), &names)? {
        let (j, a, b, full) = (&p.record, p.a, p.b, &p.scores);
        if j["rotation_of_image2_deg"].as_f64() != Some(0.0) {
            continue;
        }
        let (n1, n2) = (names[a].as_str(), names[b].as_str());
        let fa = extractor.features_scaled(a, 1440, 1, 0)?;
        let fb = extractor.features_scaled(b, 1440, 1, 0)?;
        let m = extractor
            .compute()
            .coarse_matches(&fa.desc, &fb.desc, &opts)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let score = geometric_score(&fa, &fb, &m);
        // A fixed-seed shuffle per copy (xorshift), B's side only.
        let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ (a as u64) << 32 ^ b as u64;
        let mut nulls = Vec::with_capacity(perms);
        for _ in 0..perms {
            let mut idx_b: Vec<u32> = m.iter().map(|c| c.idx_b).collect();
            for i in (1..idx_b.len()).rev() {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                idx_b.swap(i, (state % (i as u64 + 1)) as usize);
            }
            let shuffled: Vec<CoarseMatch> = m
                .iter()
                .zip(idx_b)
                .map(|(c, ib)| CoarseMatch { idx_b: ib, ..*c })
                .collect();
            nulls.push(geometric_score(&fa, &fb, &shuffled));
        }
        let key = (n1.to_string(), n2.to_string());
        let rev = (n2.to_string(), n1.to_string());
        let ok = correct.get(&key).or_else(|| correct.get(&rev)).copied();
        println!(
            "{}",
            serde_json::json!({"image1": n1, "image2": n2, "matches": m.len(), "score": score,
                "recorded": full, "nulls": nulls, "correct": ok,
                "kept": [j["upscale_image1"], j["upscale_image2"]]})
        );
    }
    Ok(())
}
