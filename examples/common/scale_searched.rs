//! The pair records of a match store whose scale search ran (three `scale_scores` at
//! full size: as left by the rotation search, A magnified, B magnified), in file
//! order; shared by the scale-search trials.
use std::path::Path;

use anyhow::Context;

pub struct SearchedPair {
    /// The store's JSON record of the pair.
    pub record: serde_json::Value,
    /// Indices of image1 and image2 in `names`.
    pub a: usize,
    pub b: usize,
    /// The three full-size scores.
    pub scores: Vec<u64>,
}

pub fn scale_searched_pairs(store: &Path, names: &[String]) -> anyhow::Result<Vec<SearchedPair>> {
    let mut files: Vec<_> = std::fs::read_dir(store.join("pairs"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    let mut out = Vec::new();
    for f in files {
        let record: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(&f).with_context(|| f.display().to_string())?,
        )?;
        let scores: Vec<u64> = record["scale_scores"]
            .as_array()
            .map(|a| a.iter().filter_map(|v| v.as_u64()).collect())
            .unwrap_or_default();
        if scores.len() != 3 {
            continue;
        }
        let index = |key: &str| -> anyhow::Result<usize> {
            let name = record[key].as_str().context(key.to_string())?;
            names
                .iter()
                .position(|n| n == name)
                .with_context(|| format!("{}: {name} is not under the images", f.display()))
        };
        let (a, b) = (index("image1")?, index("image2")?);
        out.push(SearchedPair {
            record,
            a,
            b,
            scores,
        });
    }
    Ok(out)
}
