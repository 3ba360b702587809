//! The match job behind `tiepoint match`: detector-free matches of an image folder
//! into a COLMAP database.
//!
//! Steps: find the images (non-image files skipped); create the database, cameras and
//! images that are missing (COLMAP's defaults: SIMPLE_RADIAL, the EXIF focal prior of
//! `matcher::exif` when a JPEG has one, else 1.2·max(w, h); principal point at the
//! centre, one camera per image unless `single_camera`, or one per folder with
//! `single_camera_per_folder`, as COLMAP's ImageReader); choose the pairs; match each
//! pair not yet in the match store (`matcher::pair`, features cached per image so
//! each image and orientation runs through the network once), with the
//! full-resolution sub-pixel stage of `matcher::subpixel` unless `SubpixelMode::None`;
//! then the track strategy and the one writer of `tracks::writer` verify and write
//! keypoints, matches and two-view geometries in one transaction.
//!
//! An image that cannot be read is named on stderr and skipped with its pairs; the
//! rest is still written and the report says what was skipped. With
//! `VerifyMode::Colmap` the writer writes keypoints and raw matches only (removing
//! those pairs' old geometries in the same transaction) and COLMAP's
//! `matches_importer` verifies the pairs instead.
//!
//! Rerunning: pairs in the match store are read, not recomputed (unless `overwrite`).
//! When nothing was computed and the database already holds every pair's matches, the
//! database is left as it is. Adding images to a matched database needs no
//! `overwrite`: keypoints tiepoint wrote (its ledger, `matcher::ledger`) are replaced
//! in the one transaction; keypoints anybody else wrote stop the run (the database
//! untouched) unless `overwrite`.
//!
//! Sharded (`Sharding`, `matcher::shard`): a shard matches its share of the same pair
//! list into its own store and writes no database; the merge computes nothing, reads
//! every pair from the shard stores and then runs what follows matching here, so
//! its database is the one a single run writes.
//!
//! Progress and summaries go to stderr as the job runs (a progress bar while matching).
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use thiserror::Error;

use crate::colmap::camera_models::CameraModelError;
use crate::colmap::database::{CameraRecord, Database, DatabaseError, ImageRecord};
use crate::colmap::CameraModel;
use crate::image::GrayImage;
use crate::matcher::compute::MatchCompute;
use crate::matcher::device::{self, Device, DeviceError};
use crate::matcher::error::PipelineError;
use crate::matcher::features::{Extractor, FeatureCache, ImageSource, Persist};
use crate::matcher::ledger::{Ledger, LedgerError};
use crate::matcher::network::xfeat::XFeat;
use crate::matcher::network::{NetworkError, StateDict, WeightsError};
use crate::matcher::options::{default_scoring_size, PipelineOptions, RotationMode, ScaleMode};
use crate::matcher::pair::{match_pair, PairMatch};
use crate::matcher::pair_selection::{
    make_pairs, make_pairs_with, set_positions, PairImage, PairList, PairSpec, PairsError,
};
use crate::matcher::retrieval::FeatureRetriever;
use crate::matcher::shard::{ShardError, ShardSpec};
use crate::matcher::stage_time::{Stage, StageTimes};
use crate::matcher::store::{MatchStore, StoreError};
use crate::matcher::subpixel::{
    refine_pair_subpixel, to_gray8, PairPoints, SubpixelOptions, SubpixelStats,
};
use crate::matcher::view_graph_mode::{self, ViewGraphMode};
use crate::matcher::weights_path::{resolve_weights, WeightsPathError};
use crate::tracks::encoding::EncodingError;
use crate::tracks::writer::{write_raw_matches, WriterError};
use crate::tracks::{apply, read_pair_file, write_pair_file, write_tracked_checked, PairMatches};
use crate::tracks::{TrackStats, TrackStrategy, TracksError, VerifyOptions};
use crate::util::fs::{write_bytes_atomically, FsError};
use crate::util::hash::fnv1a64;
use crate::util::image_files::find_images;
use crate::util::lru::Lru;
use crate::util::progress::Progress;

/// Geometric verification of the matches written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VerifyMode {
    /// tiepoint's RANSAC on the fundamental matrix at 1.0 px.
    Own,
    /// Raw matches, then `colmap matches_importer` verifies them.
    Colmap,
}

/// The full-resolution sub-pixel stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SubpixelMode {
    /// Move each match's non-anchored point by patch matching on the original images.
    Patch,
    /// Keep the fine head's points.
    None,
}

/// Whether the job matches and writes at once, matches one shard, or merges shards
/// (`matcher::shard`).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Sharding {
    /// One process matches every pair and writes the database.
    #[default]
    None,
    /// Match shard `spec` of the pair list into `store_dir/shard-K-of-N`; the
    /// database is read (for its cameras and position priors) but never written.
    Shard { spec: ShardSpec, store_dir: PathBuf },
    /// Match nothing: read every pair from the shard stores under `store_dir`, then
    /// write as one run does. With `require_complete` a missing pair stops the job
    /// before anything is written.
    Merge {
        store_dir: PathBuf,
        require_complete: bool,
    },
}

/// Everything `tiepoint match` is asked to do.
#[derive(Debug, Clone)]
pub struct MatchJobOptions {
    /// COLMAP database; created when absent.
    pub database_path: PathBuf,
    /// Folder of images (searched recursively; names are paths relative to it).
    pub image_path: PathBuf,
    /// Which pairs to match.
    pub pairs: PairSpec,
    /// `spatial:N` reads the database's pose prior positions as WGS84 latitude,
    /// longitude, altitude (COLMAP's `SpatialMatching.is_gps`), else as Cartesian metres.
    pub spatial_is_gps: bool,
    /// Longest side of the network input (never upscaled), at least 32.
    pub max_image_size: u32,
    /// Camera model of cameras created.
    pub camera_model: CameraModel,
    /// One camera shared by all images created (they must have one size).
    pub single_camera: bool,
    /// One camera per folder of images (COLMAP's
    /// `ImageReader.single_camera_per_folder`; it takes precedence over
    /// `single_camera`): the images of one folder must have one size.
    pub single_camera_per_folder: bool,
    pub tracks: TrackStrategy,
    pub verify: VerifyMode,
    /// The view-graph check between verification and writing (tiepoint's own
    /// verification only).
    pub view_graph: ViewGraphMode,
    pub rotation: RotationMode,
    pub scale: ScaleMode,
    /// Longest side of the rotation search's images (default 256, at most
    /// `max_image_size`).
    pub rotation_scoring_size: Option<u32>,
    /// See [`PipelineOptions::identity_accept_fraction`]; at least 0.
    pub rotation_accept_fraction: f64,
    pub subpixel: SubpixelMode,
    /// XFeat weights (else $TIEPOINT_WEIGHTS, else $TIEPOINT_CACHE/xfeat.pt).
    pub weights: Option<PathBuf>,
    /// Match store folder (default `<database_path>.tiepoint`).
    pub cache_path: Option<PathBuf>,
    /// Recompute pairs in the match store and replace rows in the database.
    pub overwrite: bool,
    pub device: Device,
    /// The colmap binary for `VerifyMode::Colmap`.
    pub colmap_path: PathBuf,
    /// Where the track statistics are written as JSON.
    pub stats_path: Option<PathBuf>,
    /// One run, one shard, or the merge of shards.
    pub sharding: Sharding,
}

/// What the job did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MatchJobReport {
    /// Each input skipped, as named on stderr (images, and pairs the pair list could
    /// not use).
    pub skipped: Vec<String>,
    /// Pairs matched now.
    pub computed: usize,
    /// Pairs read from the match store.
    pub reused: usize,
    /// Whether the database was written (false when it already held every pair).
    pub written: bool,
}

impl MatchJobReport {
    /// True when some input was skipped.
    pub fn partial(&self) -> bool {
        !self.skipped.is_empty()
    }

    fn skip(&mut self, what: String) {
        eprintln!("{what}");
        self.skipped.push(what);
    }
}

/// Why the match job stopped; every variant names what failed.
#[derive(Debug, Error)]
pub enum MatchJobError {
    #[error("{name} must be {expected}")]
    InvalidOption {
        name: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error(transparent)]
    Options(#[from] crate::util::options::InvalidOption),
    #[error(transparent)]
    WeightsPath(#[from] WeightsPathError),
    #[error("loading the XFeat weights {}", path.display())]
    LoadWeights {
        path: PathBuf,
        #[source]
        source: NetworkError,
    },
    #[error(transparent)]
    Device(#[from] DeviceError),
    #[error("--image_path {} is not a folder", path.display())]
    NotAFolder { path: PathBuf },
    #[error("no image files in {}", path.display())]
    NoImages { path: PathBuf },
    #[error("{0}")]
    FindImages(#[source] Box<dyn std::error::Error + Send + Sync>),
    #[error(transparent)]
    Database(#[from] DatabaseError),
    #[error(transparent)]
    Ledger(#[from] LedgerError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Fs(#[from] FsError),
    #[error(transparent)]
    Pairs(#[from] PairsError),
    #[error(transparent)]
    Tracks(#[from] TracksError),
    #[error("image {name}: its camera {camera_id} is missing")]
    MissingCamera { name: String, camera_id: u32 },
    #[error("camera model {model}")]
    CameraModel {
        model: &'static str,
        #[source]
        source: CameraModelError,
    },
    #[error("writing {}", path.display())]
    WritePair {
        path: PathBuf,
        #[source]
        source: EncodingError,
    },
    #[error("writing {}", path.display())]
    WriteDatabase {
        path: PathBuf,
        #[source]
        source: WriterError,
    },
    #[error("writing --stats_path {}", path.display())]
    WriteStats {
        path: PathBuf,
        #[source]
        source: FsError,
    },
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("running {}", path.display())]
    RunColmap {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("colmap matches_importer failed ({status})")]
    ColmapFailed { status: std::process::ExitStatus },
    #[error(transparent)]
    Shard(#[from] ShardError),
    #[error("copying {} to register its images without writing it", path.display())]
    CopyDatabase {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("--require_complete: {missing} of {total} pairs are in no shard store under {} (each named above); nothing was written", store_dir.display())]
    IncompleteShards {
        missing: usize,
        total: usize,
        store_dir: PathBuf,
    },
}

impl MatchJobOptions {
    /// Checks the options that need no file (as COLMAP's `Options::Check`).
    pub fn check(&self) -> Result<(), MatchJobError> {
        if self.max_image_size < 32 {
            return Err(MatchJobError::InvalidOption {
                name: "--max_image_size",
                value: self.max_image_size.to_string(),
                expected: "at least 32",
            });
        }
        if !(self.rotation_accept_fraction >= 0.0) {
            return Err(MatchJobError::InvalidOption {
                name: "--rotation_accept_fraction",
                value: self.rotation_accept_fraction.to_string(),
                expected: "a number at least 0",
            });
        }
        if let Some(subpixel) = self.subpixel_options() {
            subpixel.check()?;
        }
        Ok(())
    }

    /// The per-pair pipeline's options.
    pub fn pipeline_options(&self) -> PipelineOptions {
        let mut options = PipelineOptions::with_max_image_size(self.max_image_size);
        options.rotation = self.rotation;
        options.scale = self.scale;
        options.scoring_image_size = self
            .rotation_scoring_size
            .unwrap_or_else(|| default_scoring_size(self.max_image_size))
            .min(self.max_image_size);
        options.identity_accept_fraction = self.rotation_accept_fraction;
        options
    }

    fn subpixel_options(&self) -> Option<SubpixelOptions> {
        match self.subpixel {
            SubpixelMode::Patch => Some(SubpixelOptions::default()),
            SubpixelMode::None => None,
        }
    }
}

/// One image in the database, as the job matches it.
struct Registered {
    name: String,
    image_id: u32,
    size: [u32; 2],
}

/// Runs `tiepoint match` (see the module docs).
pub fn run_match_job(options: &MatchJobOptions) -> Result<MatchJobReport, MatchJobError> {
    let started = Instant::now();
    options.check()?;
    let weights = resolve_weights(options.weights.as_deref())?;
    // The weights file is read once: hashed for the match store, parsed for the CPU
    // network and the GPU's copy.
    let load_error = |source: WeightsError| MatchJobError::LoadWeights {
        path: weights.clone(),
        source: NetworkError::from(source),
    };
    let bytes = std::fs::read(&weights).map_err(|source| {
        load_error(WeightsError::Io {
            path: weights.clone(),
            source,
        })
    })?;
    let state_dict = StateDict::from_bytes(&bytes, &weights).map_err(load_error)?;
    let net = XFeat::from_state_dict(&state_dict).map_err(load_error)?;
    let hash = fnv1a64(&bytes);
    drop(bytes);
    // The merge runs no network: the CPU's needs no device to open.
    let device_choice = match options.sharding {
        Sharding::Merge { .. } => Device::Cpu,
        _ => options.device,
    };
    let device = device::open(device_choice, net, &state_dict)?;
    drop(state_dict);
    if !options.image_path.is_dir() {
        return Err(MatchJobError::NotAFolder {
            path: options.image_path.clone(),
        });
    }
    let names =
        find_images(&options.image_path).map_err(|e| MatchJobError::FindImages(e.into()))?;
    if names.is_empty() {
        return Err(MatchJobError::NoImages {
            path: options.image_path.clone(),
        });
    }
    let mut report = MatchJobReport::default();
    let settings = pair_settings(
        &options.pipeline_options(),
        options.subpixel_options().as_ref(),
    );
    let mut shard_stores = Vec::new();
    match &options.sharding {
        Sharding::None => {}
        Sharding::Shard { spec, store_dir } => {
            let job = ShardJob {
                spec: *spec,
                store_dir,
                settings: &settings,
                hash,
            };
            return run_shard(options, &names, &job, device.backend(), started, report);
        }
        Sharding::Merge {
            store_dir,
            require_complete,
        } => {
            shard_stores = open_shard_stores(store_dir, &settings, hash)?;
            if *require_complete {
                let cache = StoresCache {
                    stores: &shard_stores,
                    write: None,
                };
                let features = PairFeatures {
                    compute: device.backend(),
                    cache: Some(&cache),
                };
                check_complete(
                    options,
                    &names,
                    &shard_stores,
                    &settings,
                    (store_dir, features),
                )?;
            }
        }
    }

    let mut db = Database::open_or_create(&options.database_path)?;
    let store_root = options
        .cache_path
        .clone()
        .unwrap_or_else(|| MatchStore::default_root(&options.database_path));
    Ledger::open(&store_root)?.check_names(&db, &names, options.overwrite)?;
    // Images the database holds whose files are not in the folder are named.
    for image in db.images()? {
        if names.binary_search(&image.name).is_err() {
            report.skip(format!(
                "skipped image {}: in the database but not in {}",
                image.name,
                options.image_path.display()
            ));
        }
    }
    let registered = register_images(&mut db, &names, options, &mut report)?;
    let store = MatchStore::open(&store_root, hash)?;
    // The merge reads retrieval's features from the shard stores, so that its pair
    // list is the shards' bit for bit.
    let merge_cache = StoresCache {
        stores: &shard_stores,
        write: Some(&store),
    };
    let features = PairFeatures {
        compute: device.backend(),
        cache: Some(&merge_cache),
    };
    let selecting = Instant::now();
    let pair_list = make_pair_list(&db, &registered, options, features, &mut report)?;
    let selection = selecting.elapsed();

    let extractor = Extractor::new(
        device.backend(),
        image_sources(&registered, options),
        Some(&store),
    )
    .persisting(store_rule(options));
    extractor.stage_times().add(Stage::PairSelection, selection);
    let matcher = PairMatcher {
        sources: (!shard_stores.is_empty()).then_some(shard_stores.as_slice()),
        ..PairMatcher::new(&extractor, &store, &registered, options)
    };
    let all_pairs = matcher.match_all(&pair_list.pairs, started, &mut report)?;
    write_pairs(
        &mut db,
        &store,
        &all_pairs,
        &registered,
        options,
        &mut report,
        (extractor.stage_times(), started),
    )?;
    eprint!("{}", extractor.stage_times().table(started.elapsed()));
    eprintln!("done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(report)
}

/// Which camera group an image joins: its folder with `single_camera_per_folder`,
/// one group for all with `single_camera`, else none (a camera of its own).
///
/// Decided as COLMAP 3.8's ImageReader: the folder is the parent of the image's name
/// (relative to the image folder; `""` at the top), and the per-folder option takes
/// precedence over `single_camera`. COLMAP reuses the previous image's camera, which
/// is the folder's as long as a folder's images are listed together; tiepoint keeps
/// one camera per folder name, so the same holds when they are not.
fn camera_group(name: &str, options: &MatchJobOptions) -> Option<String> {
    if options.single_camera_per_folder {
        Some(name.rsplit_once('/').map_or("", |(dir, _)| dir).to_string())
    } else if options.single_camera {
        Some(String::new())
    } else {
        None
    }
}

/// The camera of each group ([`camera_group`]) and its size.
type GroupCameras = BTreeMap<String, (u32, [u32; 2])>;

/// Adds the cameras and images of `names` the database lacks; returns the images
/// that can be matched (the others are skipped and named).
fn register_images(
    db: &mut Database,
    names: &[String],
    options: &MatchJobOptions,
    report: &mut MatchJobReport,
) -> Result<Vec<Registered>, MatchJobError> {
    let mut registered: Vec<Registered> = Vec::new();
    let mut group_cameras = GroupCameras::new();
    let mut writer = db.writer(false)?;
    for name in names {
        let path = options.image_path.join(name);
        let size = match image::image_dimensions(&path) {
            Ok((w, h)) => [w, h],
            Err(e) => {
                report.skip(format!("skipped image {name}: cannot read it: {e}"));
                continue;
            }
        };
        let group = camera_group(name, options);
        if let Some(existing) = writer.database().image_by_name(name)? {
            let camera = writer
                .database()
                .camera(existing.camera_id)?
                .ok_or_else(|| MatchJobError::MissingCamera {
                    name: name.clone(),
                    camera_id: existing.camera_id,
                })?;
            if [camera.width, camera.height] != [u64::from(size[0]), u64::from(size[1])] {
                report.skip(format!(
                    "skipped image {name}: it is {}x{} px but its camera {} is {}x{}",
                    size[0], size[1], camera.camera_id, camera.width, camera.height
                ));
                continue;
            }
            // As COLMAP's ImageReader: an image already registered gives its folder
            // its camera, which the folder's new images then share.
            if let (Some(folder), true) = (group, options.single_camera_per_folder) {
                group_cameras.insert(folder, (camera.camera_id, size));
            }
            registered.push(Registered {
                name: name.clone(),
                image_id: existing.image_id,
                size,
            });
            continue;
        }
        let shared = group.as_ref().and_then(|g| group_cameras.get(g));
        let camera_id = match shared {
            Some(&(id, shared_size)) => {
                if shared_size != size {
                    report.skip(shared_size_mismatch(name, size, shared_size, options));
                    continue;
                }
                id
            }
            None => {
                let id = add_camera(&mut writer, &path, size, options.camera_model)?;
                if let Some(g) = group {
                    group_cameras.insert(g, (id, size));
                }
                id
            }
        };
        let (image_id, _) = writer.add_image(&ImageRecord {
            image_id: 0,
            name: name.clone(),
            camera_id,
            priors: None,
        })?;
        registered.push(Registered {
            name: name.clone(),
            image_id,
            size,
        });
    }
    writer.commit()?;
    Ok(registered)
}

/// The message of an image skipped because its size differs from its group's camera.
fn shared_size_mismatch(
    name: &str,
    size: [u32; 2],
    shared: [u32; 2],
    options: &MatchJobOptions,
) -> String {
    let option = if options.single_camera_per_folder {
        "--single_camera_per_folder"
    } else {
        "--single_camera"
    };
    format!(
        "skipped image {name}: {option}, but it is {}x{} px and the camera is {}x{}",
        size[0], size[1], shared[0], shared[1]
    )
}

/// Adds the camera COLMAP's ImageReader creates for the image at `path`: `model`
/// with the EXIF focal prior when there is one, else 1.2·max(w, h), principal point
/// at the centre.
fn add_camera(
    writer: &mut crate::colmap::database::Writer<'_>,
    path: &Path,
    size: [u32; 2],
    model: CameraModel,
) -> Result<u32, MatchJobError> {
    let exif_focal = crate::matcher::exif::focal_length_prior(path, size[0], size[1]);
    let focal = exif_focal.unwrap_or_else(|| {
        crate::colmap::default_focal_length(u64::from(size[0]), u64::from(size[1]))
    });
    let params = model
        .initialize_params(focal, u64::from(size[0]), u64::from(size[1]))
        .map_err(|source| MatchJobError::CameraModel {
            model: model.name(),
            source,
        })?;
    Ok(writer.add_camera(&CameraRecord {
        camera_id: 0,
        model,
        width: u64::from(size[0]),
        height: u64::from(size[1]),
        params,
        prior_focal_length: exif_focal.is_some(),
    })?)
}

/// What `retrieval:N` and `lowres:N` compute the images' features with
/// (`matcher::retrieval`).
#[derive(Clone, Copy)]
struct PairFeatures<'a> {
    compute: &'a dyn MatchCompute,
    /// Where the features are read from and kept (the match store).
    cache: Option<&'a dyn FeatureCache>,
}

/// The pairs to match among `registered` (with their position priors, else their
/// EXIF GPS, for `spatial`; their features for `retrieval`).
fn make_pair_list(
    db: &Database,
    registered: &[Registered],
    options: &MatchJobOptions,
    features: PairFeatures<'_>,
    report: &mut MatchJobReport,
) -> Result<PairList, MatchJobError> {
    let spec = &options.pairs;
    let mut pair_images: Vec<PairImage> = registered
        .iter()
        .map(|r| PairImage {
            name: r.name.clone(),
            position: None,
        })
        .collect();
    if spec.needs_positions() {
        let mut priors = Vec::with_capacity(registered.len());
        for r in registered {
            priors.push(
                db.image(r.image_id)?
                    .and_then(|im| im.priors)
                    .map(|p| p.tvec),
            );
        }
        let source = set_positions(&mut pair_images, &priors, options.spatial_is_gps, |name| {
            crate::matcher::exif::gps_position(&options.image_path.join(name))
                .map(|g| [g.latitude_deg, g.longitude_deg, g.altitude_m])
        })?;
        eprintln!("spatial: {source}");
    }
    let pair_list = if spec.needs_retrieval() {
        let sources = image_sources(registered, options);
        let extractor = Extractor::new(features.compute, sources, features.cache);
        let scoring_size = options.pipeline_options().scoring_image_size;
        let retriever = FeatureRetriever::new(&extractor, scoring_size)
            .with_coarse(options.pipeline_options().coarse);
        make_pairs_with(spec, &pair_images, Some(&retriever))?
    } else {
        make_pairs(spec, &pair_images)?
    };
    for notice in &pair_list.notices {
        report.skip(notice.clone());
    }
    Ok(pair_list)
}

/// The settings a stored pair depends on.
fn pair_settings(options: &PipelineOptions, subpixel: Option<&SubpixelOptions>) -> String {
    let mut s = format!(
        "size={} scoring={} accept={} rotation={:?} coarse={:?} fine={:?}",
        options.max_image_size,
        options.scoring_image_size,
        options.identity_accept_fraction,
        options.rotation,
        options.coarse,
        options.fine
    );
    // Pairs stored before the stage existed keep their names without it.
    if let Some(sp) = subpixel {
        s.push_str(&format!(" subpixel={sp:?}"));
    }
    // Likewise pairs stored before the scale search (which matched as `None` does).
    if options.scale == ScaleMode::Search {
        s.push_str(" scale=search");
    }
    s
}

/// Matches the pairs of a job, reading those the match store holds.
struct PairMatcher<'a> {
    extractor: &'a Extractor<'a>,
    store: &'a MatchStore,
    registered: &'a [Registered],
    options: PipelineOptions,
    subpixel: Option<SubpixelOptions>,
    overwrite: bool,
    /// The merge's shard stores: pairs are read from them and never computed.
    sources: Option<&'a [MatchStore]>,
    /// Name each pair read from the store on stderr (a shard's rerun shows what it
    /// skipped).
    name_reused: bool,
}

/// Totals of the sub-pixel stage: matches, moved, sum of the moves in pixels.
#[derive(Default)]
struct SubpixelTotals(usize, usize, f64);

/// What the match store keeps of the feature maps: the upright maps and the scoring
/// size's turns (see [`Persist`]), so that it grows with the images only.
pub(crate) fn store_rule(options: &MatchJobOptions) -> Persist {
    Persist::UprightAndTurnsAt(options.pipeline_options().scoring_image_size)
}

/// The image files of `registered`, for the extractor.
fn image_sources(registered: &[Registered], options: &MatchJobOptions) -> Vec<ImageSource> {
    registered
        .iter()
        .map(|r| ImageSource {
            name: r.name.clone(),
            path: options.image_path.join(&r.name),
        })
        .collect()
}

impl<'a> PairMatcher<'a> {
    /// The matcher of a job's options that computes what its store lacks and names
    /// nothing it reads.
    fn new(
        extractor: &'a Extractor<'a>,
        store: &'a MatchStore,
        registered: &'a [Registered],
        options: &MatchJobOptions,
    ) -> Self {
        PairMatcher {
            extractor,
            store,
            registered,
            options: options.pipeline_options(),
            subpixel: options.subpixel_options(),
            overwrite: options.overwrite,
            sources: None,
            name_reused: false,
        }
    }
}

/// Budget of the sub-pixel stage's cache of full-resolution grey images (one byte
/// per pixel): 256 MiB holds 40 images of 3072x2048 (a small set whole, so each is
/// decoded once) or 10 of 6000x4000, against the gigabyte the feature maps may hold.
pub const FULL_RES_CACHE_BYTES: usize = 256 << 20;

impl PairMatcher<'_> {
    /// Every pair's matches (stored or computed now), in the order of `pairs`; the
    /// pairs of an image that fails are skipped and the image named.
    fn match_all(
        &self,
        pairs: &[(usize, usize)],
        started: Instant,
        report: &mut MatchJobReport,
    ) -> Result<Vec<PairMatches>, MatchJobError> {
        let settings = pair_settings(&self.options, self.subpixel.as_ref());
        // Decoded full-resolution images for the sub-pixel stage, by bytes (see
        // FULL_RES_CACHE_BYTES): pair orders revisit images, and a decode costs more
        // than the stage's own work on a pair.
        let mut full_res: Lru<usize, Arc<GrayImage>> = Lru::with_budget(FULL_RES_CACHE_BYTES);
        let mut totals = SubpixelTotals::default();
        let progress = Progress::new("match", "pairs", pairs.len() as u64);
        let times = self.extractor.stage_times();
        let mut failed_images: BTreeMap<usize, String> = BTreeMap::new();
        let mut all_pairs: Vec<PairMatches> = Vec::with_capacity(pairs.len());
        for &(i, j) in pairs {
            progress.inc();
            if failed_images.contains_key(&i) || failed_images.contains_key(&j) {
                continue;
            }
            let (ri, rj) = (&self.registered[i], &self.registered[j]);
            if let Some(sources) = self.sources {
                let found = times.time(Stage::PairStore, || {
                    sources.iter().find_map(|s| {
                        let path = s.pair_path(&ri.name, &rj.name, &settings);
                        self.read_stored(&path, ri, rj, &progress)
                    })
                });
                match found {
                    Some(stored) => {
                        all_pairs.push(stored);
                        report.reused += 1;
                    }
                    None => {
                        let line = missing_pair_line(&ri.name, &rj.name);
                        progress.println(&line);
                        report.skipped.push(line);
                    }
                }
                continue;
            }
            let path = self.store.pair_path(&ri.name, &rj.name, &settings);
            let stored = times.time(Stage::PairStore, || {
                self.stored_pair(&path, ri, rj, &progress)
            });
            if let Some(stored) = stored {
                if self.name_reused {
                    progress.println(&format!(
                        "already in the shard store: {} {}",
                        ri.name, rj.name
                    ));
                }
                all_pairs.push(stored);
                report.reused += 1;
                continue;
            }
            progress.set_message(format!("{} / {}", ri.name, rj.name));
            let (result, subpixel_stats) = match self.match_one(i, j, &mut full_res) {
                Ok(r) => r,
                Err(e) => {
                    // Name the image that failed; skip its other pairs.
                    let msg = format!("{e:#}");
                    let bad = e.failed_image().filter(|&k| k == j).unwrap_or(i);
                    let line = format!("skipped image {}: {}", self.registered[bad].name, msg);
                    progress.println(&line);
                    report.skipped.push(line);
                    failed_images.insert(bad, msg);
                    continue;
                }
            };
            let pair = times.time(Stage::PairStore, || {
                self.save_pair(&path, ri, rj, result, subpixel_stats.as_ref())
            })?;
            if let Some(st) = &subpixel_stats {
                totals.0 += st.matches;
                totals.1 += st.moved;
                totals.2 += st.mean_move_px * st.moved as f64;
            }
            all_pairs.push(pair);
            report.computed += 1;
        }
        progress.finish();
        let counts = self.extractor.counts();
        let read_from = match self.sources {
            Some(s) => format!("the {} shard stores", s.len()),
            None => format!("the match store {}", self.store.root().display()),
        };
        eprintln!(
            "matched {} pairs, {} from {read_from}; {} network runs, {} feature maps from the store ({:.1} s)",
            report.computed,
            report.reused,
            counts.network_runs,
            counts.cache_loads,
            started.elapsed().as_secs_f64()
        );
        if totals.0 > 0 {
            eprintln!(
                "sub-pixel stage: {} of {} matches moved on the original images (mean move {:.2} px)",
                totals.1,
                totals.0,
                totals.2 / totals.1.max(1) as f64
            );
        }
        Ok(all_pairs)
    }

    /// The pair as the match store holds it, unless `overwrite` or it is stale.
    fn stored_pair(
        &self,
        path: &Path,
        ri: &Registered,
        rj: &Registered,
        progress: &Progress,
    ) -> Option<PairMatches> {
        if self.overwrite {
            return None;
        }
        self.read_stored(path, ri, rj, progress)
    }

    /// The pair at `path` if it is there and fits the images' sizes.
    fn read_stored(
        &self,
        path: &Path,
        ri: &Registered,
        rj: &Registered,
        progress: &Progress,
    ) -> Option<PairMatches> {
        if !path.exists() {
            return None;
        }
        match read_pair_file(path) {
            Ok(mut stored) if stored.size1 == ri.size && stored.size2 == rj.size => {
                stored.image_id1 = ri.image_id;
                stored.image_id2 = rj.image_id;
                Some(stored)
            }
            Ok(_) => None,
            Err(e) => {
                progress.println(&format!("recomputing: {e}"));
                None
            }
        }
    }

    /// Matches images `i` and `j`, then the sub-pixel stage when asked.
    fn match_one(
        &self,
        i: usize,
        j: usize,
        full_res: &mut Lru<usize, Arc<GrayImage>>,
    ) -> Result<(PairMatch, Option<SubpixelStats>), PipelineError> {
        let mut r = match_pair(self.extractor, i, j, &self.options)?;
        let Some(sp) = &self.subpixel else {
            return Ok((r, None));
        };
        let times = self.extractor.stage_times();
        let stats = times.time_excluding_features(Stage::Subpixel, || {
            self.subpixel_stage(&mut r, i, j, sp, full_res)
        })?;
        Ok((r, Some(stats)))
    }

    /// The sub-pixel stage of one pair's matches on the full-resolution images.
    fn subpixel_stage(
        &self,
        r: &mut PairMatch,
        i: usize,
        j: usize,
        sp: &SubpixelOptions,
        full_res: &mut Lru<usize, Arc<GrayImage>>,
    ) -> Result<SubpixelStats, PipelineError> {
        let mut full = |index: usize| {
            full_res.get_or_try_insert(
                index,
                |image: &Arc<GrayImage>| image.data.len(),
                || Ok(Arc::new(to_gray8(&self.extractor.decode(index)?))),
            )
        };
        let image_a = full(i)?;
        let image_b = full(j)?;
        let stats = refine_pair_subpixel(
            PairPoints {
                points_a: &mut r.points_a,
                points_b: &mut r.points_b,
                anchor_a: &r.anchor_a,
                ratio_a: r.ratio_a,
                ratio_b: r.ratio_b,
            },
            &image_a,
            &image_b,
            sp,
        );
        Ok(stats)
    }

    /// Writes a computed pair into the match store (its record, then its matches).
    fn save_pair(
        &self,
        path: &Path,
        ri: &Registered,
        rj: &Registered,
        result: PairMatch,
        subpixel_stats: Option<&SubpixelStats>,
    ) -> Result<PairMatches, MatchJobError> {
        let pair = PairMatches {
            image_id1: ri.image_id,
            image_id2: rj.image_id,
            size1: ri.size,
            size2: rj.size,
            points1: result.points_a,
            points2: result.points_b,
            confidence: result.confidence,
        };
        let info = serde_json::json!({
            "image1": ri.name,
            "image2": rj.name,
            "rotation_of_image2_deg": f64::from(result.rotation_k) * 45.0,
            "orientation_scores": result.orientation_scores,
            "upscale_image1": result.upscale_a,
            "upscale_image2": result.upscale_b,
            "scale_scores": result.scale_scores,
            "identity_accepted": result.identity_accepted,
            "identity_coarse_matches": result.identity_coarse_matches,
            "coarse_matches": result.coarse_matches,
            "matches": pair.len(),
            "subpixel": subpixel_stats,
        });
        write_bytes_atomically(
            &MatchStore::pair_info_path(path),
            info.to_string().as_bytes(),
        )?;
        write_pair_file(path, &pair, true).map_err(|source| MatchJobError::WritePair {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(pair)
    }
}

/// Verifies with tiepoint's own verification and, unless `mode` is none, the
/// view-graph check, then writes.
fn write_own(
    db: &mut Database,
    tracked: &crate::tracks::TrackedMatches,
    mode: ViewGraphMode,
    replace: bool,
) -> Result<crate::tracks::WriteSummary, WriterError> {
    let verify = VerifyOptions::default();
    match mode {
        ViewGraphMode::Transfer => {
            let check = crate::geometry::view_graph::ViewGraphOptions::default();
            write_tracked_checked(db, tracked, &verify, &check, replace)
        }
        ViewGraphMode::None => crate::tracks::write_tracked(db, tracked, &verify, replace),
    }
}

/// Applies the track strategy and writes keypoints and matches (verified by tiepoint,
/// or raw ones COLMAP then verifies) in one transaction.
fn write_pairs(
    db: &mut Database,
    store: &MatchStore,
    all_pairs: &[PairMatches],
    registered: &[Registered],
    options: &MatchJobOptions,
    report: &mut MatchJobReport,
    (times, started): (&StageTimes, Instant),
) -> Result<(), MatchJobError> {
    let already_written = report.computed == 0 && {
        let mut all = true;
        for p in all_pairs {
            if db.matches(p.image_id1, p.image_id2)?.is_none() {
                all = false;
                break;
            }
        }
        all
    };
    if already_written && !options.overwrite {
        eprintln!(
            "every pair is already in {}: nothing written",
            options.database_path.display()
        );
        return Ok(());
    }
    report.written = true;
    let tracks_started = Instant::now();
    let tracked = times.time(Stage::TrackConnection, || apply(options.tracks, all_pairs))?;
    let tracks_s = tracks_started.elapsed().as_secs_f64();
    // Keypoints tiepoint wrote earlier may be replaced (images added), others not.
    let names: BTreeMap<u32, String> = registered
        .iter()
        .map(|r| (r.image_id, r.name.clone()))
        .collect();
    let mut ledger = Ledger::open(store.root())?;
    let replace = ledger.before_write(db, &names, &tracked.keypoints, options.overwrite)?;
    let write_error = |source| MatchJobError::WriteDatabase {
        path: options.database_path.clone(),
        source,
    };
    let verify_started = Instant::now();
    if options.verify == VerifyMode::Colmap {
        let summary = write_raw_matches(db, &tracked, replace).map_err(write_error)?;
        ledger.after_write(&names, &tracked.keypoints)?;
        eprintln!(
            "wrote {} keypoints of {} images and the raw matches of {} pairs",
            summary.keypoints,
            summary.images,
            tracked.pairs.len()
        );
        if options.view_graph != ViewGraphMode::None {
            eprintln!("note: the view-graph check runs on tiepoint's own verification; with --verify colmap it does not run");
        }
        if options.stats_path.is_some() {
            eprintln!("note: --stats_path describes tiepoint's own verification; with --verify colmap it is not written");
        }
        let verified = verify_with_colmap(options, all_pairs, registered);
        times.add(Stage::VerifyAndWrite, verify_started.elapsed());
        return verified;
    }
    let summary = write_own(db, &tracked, options.view_graph, replace).map_err(write_error)?;
    ledger.after_write(&names, &tracked.keypoints)?;
    let view_graph = summary
        .view_graph
        .as_ref()
        .map(|r| (view_graph_mode::report(r, &names), r.seconds));
    let check_s = view_graph.as_ref().map_or(0.0, |v| v.1);
    times.add(
        Stage::ViewGraph,
        std::time::Duration::from_secs_f64(check_s),
    );
    times.add(
        Stage::VerifyAndWrite,
        verify_started
            .elapsed()
            .saturating_sub(std::time::Duration::from_secs_f64(check_s)),
    );
    let inliers: usize = summary.verifications.iter().map(|v| v.num_inliers()).sum();
    eprintln!(
        "wrote {} keypoints of {} images, {} pairs, {} verified matches ({:.1} per pair)",
        summary.keypoints,
        summary.images,
        summary.verifications.len(),
        inliers,
        inliers as f64 / summary.verifications.len().max(1) as f64
    );
    let stats = TrackStats::new(options.tracks, &tracked, &summary);
    eprintln!("{stats}\n  strategy time:        {tracks_s:.2} s");
    if let Some(path) = &options.stats_path {
        let json = with_stage_seconds(
            &stats,
            times.to_json(started.elapsed()),
            view_graph.map(|v| v.0),
        );
        write_bytes_atomically(path, json.as_bytes()).map_err(|source| {
            MatchJobError::WriteStats {
                path: path.clone(),
                source,
            }
        })?;
    }
    Ok(())
}

/// The statistics `stats` as JSON with the keys `stage_seconds` (the wall time by
/// stage up to writing it) and `view_graph` (the check's result; null when off).
fn with_stage_seconds(
    stats: &TrackStats,
    stages: serde_json::Value,
    view_graph: Option<serde_json::Value>,
) -> String {
    let mut value = serde_json::to_value(stats).unwrap_or_default();
    if let serde_json::Value::Object(map) = &mut value {
        map.insert("stage_seconds".into(), stages);
        map.insert(
            "view_graph".into(),
            view_graph.unwrap_or(serde_json::Value::Null),
        );
    }
    // A map of numbers and strings always serialises.
    let mut out = serde_json::to_string_pretty(&value).unwrap_or_default();
    out.push('\n');
    out
}

/// Lets COLMAP verify `pairs`, whose raw matches are in the database and whose
/// geometries `write_raw_matches` removed.
fn verify_with_colmap(
    options: &MatchJobOptions,
    pairs: &[PairMatches],
    registered: &[Registered],
) -> Result<(), MatchJobError> {
    let names: BTreeMap<u32, &str> = registered
        .iter()
        .map(|r| (r.image_id, r.name.as_str()))
        .collect();
    let list = tempfile::Builder::new()
        .prefix("tiepoint_pairs")
        .suffix(".txt")
        .tempfile()?;
    let mut text = String::new();
    for p in pairs {
        if let (Some(a), Some(b)) = (names.get(&p.image_id1), names.get(&p.image_id2)) {
            text.push_str(&format!("{a} {b}\n"));
        }
    }
    std::fs::write(list.path(), text)?;
    let status = Command::new(&options.colmap_path)
        .env("QT_QPA_PLATFORM", "offscreen")
        .arg("matches_importer")
        .arg("--database_path")
        .arg(&options.database_path)
        .arg("--match_list_path")
        .arg(list.path())
        .args(["--match_type", "pairs", "--SiftMatching.use_gpu", "0"])
        .status()
        .map_err(|source| MatchJobError::RunColmap {
            path: options.colmap_path.clone(),
            source,
        })?;
    if !status.success() {
        return Err(MatchJobError::ColmapFailed { status });
    }
    Ok(())
}

mod sharded;
use sharded::{
    check_complete, missing_pair_line, open_shard_stores, run_shard, ShardJob, StoresCache,
};
