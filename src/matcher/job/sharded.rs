//! The two halves of a sharded match job (`matcher::shard`): one shard's matching into
//! its own store, and the merge's check that the shard stores hold every pair.
//!
//! Both make the pair list exactly as one run does, registering the images into a
//! scratch copy of the database (a new empty one when the database does not exist),
//! so the cameras, image ids, skipped images and position priors are the ones the
//! real run will see, and the user's database is never written by a shard.
use std::path::Path;
use std::time::Instant;

use super::{
    image_sources, make_pair_list, register_images, store_rule, MatchJobError, MatchJobOptions,
    MatchJobReport, PairFeatures, PairMatcher, Registered,
};
use crate::colmap::database::Database;
use crate::matcher::compute::MatchCompute;
use crate::matcher::features::{Extractor, FeatureCache, ImageFeatures, ImageSource};
use crate::matcher::pair_selection::PairList;
use crate::matcher::shard::{self, Manifest, ShardSpec};
use crate::matcher::stage_time::Stage;
use crate::matcher::store::MatchStore;

/// What one shard runs with.
pub(super) struct ShardJob<'a> {
    pub spec: ShardSpec,
    pub store_dir: &'a Path,
    /// The settings the pair files' names depend on.
    pub settings: &'a str,
    pub hash: u64,
}

/// The line naming a pair the merge found in no shard store.
pub(super) fn missing_pair_line(name1: &str, name2: &str) -> String {
    format!("missing pair {name1} {name2}: no shard store holds it (rerun its shard)")
}

/// Features read from a match store, else from the shard stores (the merge's
/// retrieval: the shards' own features give their pair list); saved into `write`
/// when given.
pub(super) struct StoresCache<'a> {
    pub stores: &'a [MatchStore],
    pub write: Option<&'a MatchStore>,
}

impl FeatureCache for StoresCache<'_> {
    fn load(
        &self,
        image: &ImageSource,
        image_size: u32,
        upscale: u32,
        k: u8,
    ) -> Option<ImageFeatures> {
        self.write
            .into_iter()
            .chain(self.stores)
            .find_map(|s| s.load(image, image_size, upscale, k))
    }

    fn save(
        &self,
        image: &ImageSource,
        image_size: u32,
        upscale: u32,
        k: u8,
        features: &ImageFeatures,
    ) -> Result<(), String> {
        match self.write {
            Some(s) => s.save(image, image_size, upscale, k, features),
            None => Ok(()),
        }
    }
}

/// The images and the pair list one run would make, without writing the database, and
/// the time the pair list took (the "pair selection" stage).
fn dry_registration(
    options: &MatchJobOptions,
    names: &[String],
    features: PairFeatures<'_>,
    report: &mut MatchJobReport,
) -> Result<(Vec<Registered>, PairList, std::time::Duration), MatchJobError> {
    let scratch = tempfile::tempdir()?;
    let path = scratch.path().join("registration.db");
    if options.database_path.is_file() {
        Database::open_read_only(&options.database_path)?
            .copy_to(&path)
            .map_err(|source| MatchJobError::CopyDatabase {
                path: options.database_path.clone(),
                source,
            })?;
    }
    let mut db = Database::open_or_create(&path)?;
    let registered = register_images(&mut db, names, options, report)?;
    let selecting = Instant::now();
    let list = make_pair_list(&db, &registered, options, features, report)?;
    Ok((registered, list, selecting.elapsed()))
}

/// Matches shard `job.spec` of the pair list into its store (see the module docs).
pub(super) fn run_shard(
    options: &MatchJobOptions,
    names: &[String],
    job: &ShardJob<'_>,
    backend: &dyn MatchCompute,
    started: Instant,
    mut report: MatchJobReport,
) -> Result<MatchJobReport, MatchJobError> {
    let root = job.spec.root(job.store_dir);
    let store = MatchStore::open(&root, job.hash)?;
    let features = PairFeatures {
        compute: backend,
        cache: Some(&store),
    };
    let (registered, list, selection) = dry_registration(options, names, features, &mut report)?;
    let shard_of = shard::assign(&list.pairs, registered.len(), job.spec.count);
    let mine: Vec<(usize, usize)> = list
        .pairs
        .iter()
        .zip(&shard_of)
        .filter(|(_, &s)| s == job.spec.index)
        .map(|(&p, _)| p)
        .collect();
    Manifest {
        shard: job.spec.index,
        count: job.spec.count,
        settings: job.settings.to_string(),
        weights_hash: format!("{:016x}", job.hash),
        pairs_total: list.pairs.len(),
        pairs: mine
            .iter()
            .map(|&(i, j)| [registered[i].name.clone(), registered[j].name.clone()])
            .collect(),
    }
    .write(&root)?;
    eprintln!(
        "shard {}: {} of the {} pairs, into {}",
        job.spec,
        mine.len(),
        list.pairs.len(),
        root.display()
    );
    if options.stats_path.is_some() {
        eprintln!("note: --stats_path is written by tiepoint merge_shards, not by a shard");
    }
    let extractor = Extractor::new(backend, image_sources(&registered, options), Some(&store))
        .persisting(store_rule(options));
    extractor.stage_times().add(Stage::PairSelection, selection);
    let matcher = PairMatcher {
        name_reused: true,
        ..PairMatcher::new(&extractor, &store, &registered, options)
    };
    matcher.match_all(&mine, started, &mut report)?;
    eprint!("{}", extractor.stage_times().table(started.elapsed()));
    eprintln!(
        "shard {} done in {:.1} s: {} pairs matched, {} already in its store; the database is written by tiepoint merge_shards",
        job.spec,
        started.elapsed().as_secs_f64(),
        report.computed,
        report.reused
    );
    Ok(report)
}

/// The match stores of the shards under `store_dir`, checked against the merge's
/// settings and weights.
pub(super) fn open_shard_stores(
    store_dir: &Path,
    settings: &str,
    hash: u64,
) -> Result<Vec<MatchStore>, MatchJobError> {
    let found = shard::find_shard_stores(store_dir, settings, &format!("{hash:016x}"))?;
    let count = found.first().map_or(0, |(_, m)| m.count);
    let present: Vec<usize> = found.iter().map(|(_, m)| m.shard).collect();
    for k in (0..count).filter(|k| !present.contains(k)) {
        eprintln!(
            "shard {k}/{count} has no store under {} (not started yet?)",
            store_dir.display()
        );
    }
    let mut stores = Vec::with_capacity(found.len());
    for (root, _) in &found {
        stores.push(MatchStore::open(root, hash)?);
    }
    Ok(stores)
}

/// Names every pair of the list no shard store holds and fails when there is one,
/// before the database is touched.
pub(super) fn check_complete(
    options: &MatchJobOptions,
    names: &[String],
    stores: &[MatchStore],
    settings: &str,
    (store_dir, features): (&Path, PairFeatures<'_>),
) -> Result<(), MatchJobError> {
    let (registered, list, _) =
        dry_registration(options, names, features, &mut MatchJobReport::default())?;
    let mut missing = 0;
    for &(i, j) in &list.pairs {
        let (a, b) = (&registered[i].name, &registered[j].name);
        if !stores.iter().any(|s| s.pair_path(a, b, settings).is_file()) {
            eprintln!("{}", missing_pair_line(a, b));
            missing += 1;
        }
    }
    if missing > 0 {
        return Err(MatchJobError::IncompleteShards {
            missing,
            total: list.pairs.len(),
            store_dir: store_dir.to_path_buf(),
        });
    }
    Ok(())
}
