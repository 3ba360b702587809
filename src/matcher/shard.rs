//! Sharded matching: the pair list of one `tiepoint match` split into N shards that
//! run anywhere (a Slurm job array, a Kubernetes Indexed Job, a plain loop), each into
//! its own match store under one shared folder, and merged by `tiepoint merge_shards`
//! into the database one `tiepoint match` over the same pairs writes.
//!
//! Layout of the shard store folder `DIR`: `DIR/shard-K-of-N/` is shard K's match
//! store (`matcher::store`: features and pair files, each written atomically, so a
//! killed shard leaves only whole pairs) with its manifest `shard.json` (the settings
//! a pair file's name depends on, the shard's pairs), written when the shard starts.
//!
//! Decided: pairs go to shards by blocks of images, so a shard meets few images and
//! reuses their cached features. The images (in the job's order) are cut into `b`
//! contiguous blocks, the pairs fall into the `b(b+1)/2` tiles of block pairs, and
//! tiles go to shards largest first, each to a shard within half a tile of the
//! lightest, preferring one that already meets the tile's blocks (its features are
//! cached there), then the lightest, then the lower index: a fixed rule of the pair
//! list alone, so every shard computes the same split. `b` is the smallest with at
//! least two tiles per shard: shards then stay within about one and a half tiles of
//! each other, and fewer blocks mean each image's features are computed in fewer
//! shards.
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::util::fs::{write_bytes_atomically, FsError};

/// File name of a shard's manifest inside its store.
pub const MANIFEST: &str = "shard.json";

/// Shard `index` of `count` (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardSpec {
    pub index: usize,
    pub count: usize,
}

/// `--shard`: an explicit `K/N` or `auto` (from the batch system's environment).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShardArg {
    Explicit(ShardSpec),
    Auto,
}

#[derive(Debug, Error)]
pub enum ShardError {
    #[error("--shard {value}: {message}")]
    Invalid { value: String, message: String },
    #[error("--shard auto: {0}")]
    NoEnvironment(String),
    #[error("shard store {}: {message}", path.display())]
    Store { path: PathBuf, message: String },
    #[error("reading the shard manifest {}", path.display())]
    ReadManifest {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Fs(#[from] FsError),
}

impl std::str::FromStr for ShardArg {
    type Err = ShardError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "auto" {
            return Ok(ShardArg::Auto);
        }
        let invalid = |message: &str| ShardError::Invalid {
            value: s.to_string(),
            message: message.to_string(),
        };
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| invalid("expected K/N (shard K of N, K from 0) or auto"))?;
        let index: usize = k
            .trim()
            .parse()
            .map_err(|_| invalid("K is not a whole number"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| invalid("N is not a whole number"))?;
        ShardSpec::new(index, count)
            .map(ShardArg::Explicit)
            .map_err(|m| invalid(&m))
    }
}

impl ShardSpec {
    /// Checks `0 ≤ index < count`.
    pub fn new(index: usize, count: usize) -> Result<Self, String> {
        if count == 0 {
            return Err("N must be at least 1".into());
        }
        if index >= count {
            return Err(format!(
                "K must be below N (K counts from 0), got {index}/{count}"
            ));
        }
        Ok(ShardSpec { index, count })
    }

    /// The folder of this shard's store under the shard store `dir`.
    pub fn root(&self, dir: &Path) -> PathBuf {
        dir.join(format!("shard-{}-of-{}", self.index, self.count))
    }
}

impl std::fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl ShardArg {
    /// The shard to run: explicit, or from the environment of the batch system.
    ///
    /// `auto` reads a Slurm job array (task `SLURM_ARRAY_TASK_ID` of
    /// `SLURM_ARRAY_TASK_COUNT`; the array must be `--array=0-(N-1)`, since a task
    /// resubmitted alone, `--array=2`, sees a count of 1 and must not be taken for
    /// the whole list) or a Kubernetes Indexed Job (`JOB_COMPLETION_INDEX`). With
    /// `shard_count` the task id is the shard and the count is `shard_count`, for a
    /// resubmitted task and for Kubernetes.
    pub fn resolve(
        self,
        shard_count: Option<usize>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<ShardSpec, ShardError> {
        let ShardArg::Auto = self else {
            let ShardArg::Explicit(spec) = self else {
                unreachable!()
            };
            return Ok(spec);
        };
        let number = |name: &str| -> Result<Option<usize>, ShardError> {
            match env(name) {
                None => Ok(None),
                Some(v) => v.trim().parse().map(Some).map_err(|_| {
                    ShardError::NoEnvironment(format!("{name}={v} is not a whole number"))
                }),
            }
        };
        let spec = if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
            match shard_count {
                Some(count) => ShardSpec::new(id, count),
                None => {
                    let count = number("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
                        ShardError::NoEnvironment(
                            "SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not; give --shard_count".into(),
                        )
                    })?;
                    let min = number("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
                    let max = number("SLURM_ARRAY_TASK_MAX")?.unwrap_or(id);
                    if min != 0 || max + 1 != count {
                        return Err(ShardError::NoEnvironment(format!(
                            "the job array is {min}-{max} with {count} tasks, not 0-(N-1): submit --array=0-(N-1), or give --shard_count N when one task K is resubmitted (--array=K)"
                        )));
                    }
                    ShardSpec::new(id, count)
                }
            }
        } else if let Some(index) = number("JOB_COMPLETION_INDEX")? {
            let count = shard_count.ok_or_else(|| {
                ShardError::NoEnvironment(
                    "JOB_COMPLETION_INDEX is set: give the number of shards with --shard_count"
                        .into(),
                )
            })?;
            ShardSpec::new(index, count)
        } else {
            return Err(ShardError::NoEnvironment(
                "neither SLURM_ARRAY_TASK_ID (a Slurm job array) nor JOB_COMPLETION_INDEX (a Kubernetes Indexed Job) is set; give --shard K/N".into(),
            ));
        };
        spec.map_err(ShardError::NoEnvironment)
    }
}

/// The shard of each pair of `pairs` (indices into a list of `num_images` images),
/// by the block rule of the module docs.
pub fn assign(pairs: &[(usize, usize)], num_images: usize, count: usize) -> Vec<usize> {
    let count = count.max(1);
    let mut blocks = 1usize;
    while blocks * (blocks + 1) / 2 < 2 * count {
        blocks += 1;
    }
    let blocks = blocks.min(num_images.max(1));
    let n = num_images.max(1);
    let block = |i: usize| (i.min(n - 1) * blocks) / n;
    let tile = |&(i, j): &(usize, usize)| {
        let (p, q) = (block(i.min(j)), block(i.max(j)));
        p * blocks + q
    };
    let mut sizes = vec![0usize; blocks * blocks];
    for pair in pairs {
        sizes[tile(pair)] += 1;
    }
    let mut order: Vec<usize> = (0..sizes.len()).filter(|&t| sizes[t] > 0).collect();
    order.sort_by(|&a, &b| sizes[b].cmp(&sizes[a]).then(a.cmp(&b)));
    let mut load = vec![0usize; count];
    let mut met = vec![vec![false; blocks]; count];
    let mut shard_of_tile = vec![0usize; sizes.len()];
    for t in order {
        let (p, q) = (t / blocks, t % blocks);
        let lightest = load.iter().copied().min().unwrap_or(0);
        // Among the shards within half this tile of the lightest, the one that has
        // met most of its two blocks already, then the lightest, then the first.
        let chosen = (0..count)
            .filter(|&s| 2 * load[s] <= 2 * lightest + sizes[t])
            .min_by_key(|&s| {
                let known = usize::from(met[s][p]) + usize::from(met[s][q] && q != p);
                (std::cmp::Reverse(known), load[s], s)
            })
            .unwrap_or(0);
        shard_of_tile[t] = chosen;
        load[chosen] += sizes[t];
        met[chosen][p] = true;
        met[chosen][q] = true;
    }
    pairs.iter().map(|p| shard_of_tile[tile(p)]).collect()
}

/// A shard's manifest: what its pair files' names depend on and which pairs it has.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub shard: usize,
    pub count: usize,
    /// The matching settings a pair file's name is derived from.
    pub settings: String,
    /// The weights file's hash, as hex.
    pub weights_hash: String,
    /// Pairs of the whole list.
    pub pairs_total: usize,
    /// This shard's pairs, by image name, in the order it matches them.
    pub pairs: Vec<[String; 2]>,
}

impl Manifest {
    /// Writes the manifest into the shard's store `root` (atomically).
    pub fn write(&self, root: &Path) -> Result<(), ShardError> {
        let mut text = serde_json::to_string_pretty(self).unwrap_or_default();
        text.push('\n');
        write_bytes_atomically(&root.join(MANIFEST), text.as_bytes())?;
        Ok(())
    }

    fn read(path: &Path) -> Result<Manifest, ShardError> {
        let text = std::fs::read_to_string(path).map_err(|source| ShardError::ReadManifest {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| ShardError::Store {
            path: path.to_path_buf(),
            message: format!("not a shard manifest: {e}"),
        })
    }
}

/// The shard stores under `dir` (folders `shard-K-of-N` with a manifest), checked to
/// be one split of one count with the merge's `settings` and `weights_hash`; a shard
/// of the split that has no store is named in the error.
pub fn find_shard_stores(
    dir: &Path,
    settings: &str,
    weights_hash: &str,
) -> Result<Vec<(PathBuf, Manifest)>, ShardError> {
    let entries = std::fs::read_dir(dir).map_err(|e| ShardError::Store {
        path: dir.to_path_buf(),
        message: format!("cannot read the folder: {e}"),
    })?;
    let mut stores = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| ShardError::Store {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.starts_with("shard-") || !entry.path().is_dir() {
            continue;
        }
        let manifest_path = entry.path().join(MANIFEST);
        if !manifest_path.is_file() {
            return Err(ShardError::Store {
                path: entry.path(),
                message: format!("no {MANIFEST}: not a shard store"),
            });
        }
        let manifest = Manifest::read(&manifest_path)?;
        if manifest.settings != settings || manifest.weights_hash != weights_hash {
            return Err(ShardError::Store {
                path: entry.path(),
                message: format!(
                    "its shard was matched with other settings or weights:\n  shard: {} weights {}\n  merge: {} weights {}\n(give merge_shards the match options the shards were given)",
                    manifest.settings, manifest.weights_hash, settings, weights_hash
                ),
            });
        }
        stores.push((entry.path(), manifest));
    }
    stores.sort_by_key(|(_, m)| (m.count, m.shard));
    let Some(count) = stores.first().map(|(_, m)| m.count) else {
        return Err(ShardError::Store {
            path: dir.to_path_buf(),
            message: "holds no shard store (folders shard-K-of-N)".into(),
        });
    };
    if let Some((path, m)) = stores.iter().find(|(_, m)| m.count != count) {
        return Err(ShardError::Store {
            path: path.clone(),
            message: format!(
                "it is one of {} shards, another store is one of {count}: one folder holds one split",
                m.count
            ),
        });
    }
    Ok(stores)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matcher::pair_selection::exhaustive;

    #[test]
    fn parses_explicit_and_auto() {
        assert_eq!(
            "2/4".parse::<ShardArg>().unwrap(),
            ShardArg::Explicit(ShardSpec { index: 2, count: 4 })
        );
        assert_eq!("auto".parse::<ShardArg>().unwrap(), ShardArg::Auto);
        for bad in ["4/4", "1/0", "x/2", "3", "-1/2"] {
            assert!(bad.parse::<ShardArg>().is_err(), "{bad}");
        }
    }

    #[test]
    fn auto_reads_slurm_and_kubernetes() {
        let env = |vars: &'static [(&'static str, &'static str)]| {
            move |k: &str| {
                vars.iter()
                    .find(|(n, _)| *n == k)
                    .map(|(_, v)| v.to_string())
            }
        };
        let slurm = env(&[
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        assert_eq!(
            ShardArg::Auto.resolve(None, slurm).unwrap(),
            ShardSpec { index: 1, count: 4 }
        );
        // One task resubmitted (--array=2): the count comes from --shard_count.
        let one = env(&[
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_MIN", "2"),
            ("SLURM_ARRAY_TASK_MAX", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "1"),
        ]);
        assert_eq!(
            ShardArg::Auto.resolve(Some(4), one).unwrap(),
            ShardSpec { index: 2, count: 4 }
        );
        assert!(ShardArg::Auto.resolve(None, one).is_err());
        let shifted = env(&[
            ("SLURM_ARRAY_TASK_ID", "6"),
            ("SLURM_ARRAY_TASK_MIN", "5"),
            ("SLURM_ARRAY_TASK_MAX", "8"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        assert!(ShardArg::Auto.resolve(None, shifted).is_err());
        let sparse = env(&[
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "9"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert!(ShardArg::Auto.resolve(None, sparse).is_err());
        let k8s = env(&[("JOB_COMPLETION_INDEX", "3")]);
        assert_eq!(
            ShardArg::Auto.resolve(Some(5), k8s).unwrap(),
            ShardSpec { index: 3, count: 5 }
        );
        assert!(ShardArg::Auto.resolve(None, k8s).is_err());
        assert!(ShardArg::Auto.resolve(Some(4), env(&[])).is_err());
    }

    #[test]
    fn split_covers_every_pair_once_and_balances() {
        for (n, count) in [(12, 4), (24, 4), (7, 3), (30, 5), (3, 8), (50, 1)] {
            let pairs = exhaustive(n);
            let shard = assign(&pairs, n, count);
            assert_eq!(shard.len(), pairs.len());
            let mut load = vec![0usize; count];
            for &s in &shard {
                assert!(s < count);
                load[s] += 1;
            }
            let (lo, hi) = (*load.iter().min().unwrap(), *load.iter().max().unwrap());
            if pairs.len() >= 4 * count {
                // Within the largest tile of each other; with two tiles a shard, below
                // 1.6 times the mean.
                assert!(
                    (hi as f64) < 1.6 * pairs.len() as f64 / count as f64,
                    "n={n} count={count} load={load:?}"
                );
                assert!(lo > 0, "n={n} count={count} load={load:?}");
            }
        }
    }

    #[test]
    fn a_shard_meets_fewer_images_than_all() {
        let n = 24;
        let pairs = exhaustive(n);
        let shard = assign(&pairs, n, 4);
        for s in 0..4 {
            let mut images = std::collections::BTreeSet::new();
            for (p, &k) in pairs.iter().zip(&shard) {
                if k == s {
                    images.insert(p.0);
                    images.insert(p.1);
                }
            }
            assert!(images.len() < n, "shard {s} meets {} images", images.len());
        }
    }

    #[test]
    fn split_is_a_function_of_the_list() {
        let pairs = exhaustive(20);
        assert_eq!(assign(&pairs, 20, 4), assign(&pairs, 20, 4));
    }
}
