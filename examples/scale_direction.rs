//! A trial for the scale search (docs/decisions/101-scale-search.md): can a small
//! match choose which image to magnify, so that only one magnified candidate is matched
//! at full size? For every pair of a match store whose scale search ran (three
//! `scale_scores` at full size: as left by the rotation search, A magnified, B
//! magnified), the geometric scores of A magnified and of B magnified at SIZE px (B at
//! the orientation the pair kept), one JSON line per pair.
//! Usage: `cargo run --release --example scale_direction -- IMAGES STORE SIZE`.
use std::path::Path;

use tiepoint::matcher::coarse::CoarseOptions;
use tiepoint::matcher::device::{self, Device};
use tiepoint::matcher::features::{Extractor, ImageSource};
use tiepoint::matcher::network::xfeat::XFeat;
use tiepoint::matcher::network::StateDict;
use tiepoint::matcher::scoring::geometric_score;
use tiepoint::util::image_files::find_images;

#[path = "common/scale_searched.rs"]
mod scale_searched;
use scale_searched::scale_searched_pairs;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (images, store, size) = (&args[1], &args[2], args[3].parse::<u32>()?);
    let names = find_images(Path::new(images))?;
    let weights = tiepoint::matcher::weights_path::resolve_weights(None)?;
    let state_dict = StateDict::load(&weights)?;
    let net = XFeat::from_state_dict(&state_dict)?;
    let device = device::open(Device::Cpu, net, &state_dict)?;
    let sources = names
        .iter()
        .map(|n| ImageSource {
            name: n.clone(),
            path: Path::new(images).join(n),
        })
        .collect();
    let extractor = Extractor::new(device.backend(), sources, None);
    let opts = CoarseOptions::default();
    for p in scale_searched_pairs(Path::new(store), &names)? {
        let (j, a, b, full) = (&p.record, p.a, p.b, &p.scores);
        let (n1, n2) = (&names[a], &names[b]);
        let k = (j["rotation_of_image2_deg"].as_f64().unwrap_or(0.0) / 45.0).round() as u8 % 8;
        let score = |ua: u32, ub: u32| -> anyhow::Result<usize> {
            let fa = extractor.features_scaled(a, size, ua, 0)?;
            let fb = extractor.features_scaled(b, size, ub, k)?;
            let m = extractor
                .compute()
                .coarse_matches(&fa.desc, &fb.desc, &opts)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(geometric_score(&fa, &fb, &m))
        };
        let (sa, sb) = (score(2, 1)?, score(1, 2)?);
        println!(
            "{}",
            serde_json::json!({"image1": n1, "image2": n2, "full": full, "small": [sa, sb],
                "kept": [j["upscale_image1"], j["upscale_image2"]]})
        );
    }
    Ok(())
}
