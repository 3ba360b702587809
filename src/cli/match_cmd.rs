//! `tiepoint match`: detector-free matches of an image folder into a COLMAP database.
//!
//! Steps: find the images (non-image files skipped); create the database, cameras and
//! images that are missing (COLMAP's defaults: SIMPLE_RADIAL, the EXIF focal prior of
//! `matcher::exif` when a JPEG has one, else 1.2·max(w, h); principal point at the
//! centre, one camera per image unless `--single_camera`); choose the pairs; match each pair not yet in the match store
//! (`matcher::pipeline`, features cached per image so each image and orientation runs
//! through the network once), with the full-resolution sub-pixel stage of
//! `matcher::subpixel` unless `--subpixel none`; then the track strategy and the one writer of
//! `tracks::writer` verify and write keypoints, matches and two-view geometries in one
//! transaction.
//!
//! An image that cannot be read is named on stderr and skipped with its pairs; the
//! rest is still written and the exit code is 1. With `--verify colmap` the writer
//! writes keypoints and raw matches only (removing those pairs' old geometries in the
//! same transaction) and COLMAP's `matches_importer` verifies the pairs instead.
//!
//! Rerunning: pairs in the match store are read, not recomputed (unless
//! `--overwrite`). When nothing was computed and the database already holds every
//! pair's matches, the database is left as it is. Adding images to a matched
//! database needs no `--overwrite`: keypoints tiepoint wrote (its ledger,
//! `matcher::ledger`) are replaced in the one transaction; keypoints anybody else wrote
//! stop the run (exit 2, the database untouched) unless `--overwrite`.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};

use super::Outcome;
use crate::colmap::database::{CameraRecord, Database, ImageRecord};
use crate::colmap::CameraModel;
use crate::matcher::ledger::Ledger;
use crate::matcher::network::xfeat::XFeat;
use crate::matcher::pairs::{make_pairs, PairImage, PairSpec};
use crate::matcher::pipeline::{
    default_scoring_size, match_pair, Extractor, ImageSource, PipelineOptions, RotationMode,
    ScaleMode,
};
use crate::matcher::store::{weights_hash, write_atomically, MatchStore};
use crate::matcher::subpixel::{refine_pair_subpixel, to_gray8, PairPoints, SubpixelOptions};
use crate::matcher::weights_path::resolve_weights;
use crate::image::GrayImage;
use crate::tracks::writer::write_raw_matches;
use crate::tracks::{apply, read_pair_file, write_pair_file, write_tracked, PairMatches};
use crate::tracks::{TrackStats, TrackStrategy, VerifyOptions};

/// File extensions read as images (lower case).
pub const IMAGE_EXTENSIONS: &[&str] = &[
    "jpg", "jpeg", "png", "tif", "tiff", "bmp", "webp", "pgm", "ppm", "pnm", "tga",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VerifyMode {
    /// tiepoint's RANSAC on the fundamental matrix at 1.0 px.
    Own,
    /// Raw matches, then `colmap matches_importer` verifies them.
    Colmap,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SubpixelArg {
    /// Move each match's non-anchored point by patch matching on the original images.
    Patch,
    /// Keep the fine head's points.
    None,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RotationArg {
    /// Try B at 8 orientations (45° steps) at a coarse size, match at the best.
    Search,
    /// Match the images as they are.
    None,
}

/// `--scale`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ScaleArg {
    /// Also try A and B each at twice the size (aerial against ground), match at the best.
    Search,
    /// Match both at --max_image_size.
    None,
}

const MATCH_EXAMPLES: &str = "\
Examples:
  tiepoint match --database_path db.db --image_path images/
  tiepoint match --database_path db.db --image_path images/ --single_camera --tracks none \\
      --max_image_size 1024
  tiepoint match --database_path db.db --image_path images/ --pairs sequential:5
  tiepoint match --database_path db.db --image_path images/ --pairs database:sift.db
  tiepoint match --database_path db.db --image_path images/ --pairs pairs.txt --verify colmap
Then: colmap mapper --database_path db.db --image_path images/ --output_path sparse
";

/// Detector-free matching (XFeat) of an image folder into a COLMAP database.
#[derive(Debug, clap::Args)]
#[command(after_help = MATCH_EXAMPLES)]
pub struct MatchArgs {
    /// COLMAP database; created when absent.
    #[arg(long = "database_path", visible_alias = "database-path")]
    pub database_path: PathBuf,
    /// Folder of images (searched recursively; names are paths relative to it).
    #[arg(long = "image_path", visible_alias = "image-path")]
    pub image_path: PathBuf,
    /// exhaustive, sequential:N, spatial:N, database:OTHER.db, or a file of
    /// `name1 name2` lines.
    #[arg(long = "pairs", default_value = "exhaustive")]
    pub pairs: String,
    /// Longest side of the network input (never upscaled).
    #[arg(
        long = "max_image_size",
        visible_alias = "max-image-size",
        default_value_t = 1440
    )]
    pub max_image_size: u32,
    /// Camera model of cameras created (COLMAP name).
    #[arg(
        long = "camera_model",
        visible_alias = "camera-model",
        default_value = "SIMPLE_RADIAL"
    )]
    pub camera_model: String,
    /// One camera shared by all images created (they must have one size).
    #[arg(long = "single_camera", visible_alias = "single-camera")]
    pub single_camera: bool,
    /// Track strategy: none, grid:N or connect.
    #[arg(long = "tracks", default_value = "connect")]
    pub tracks: String,
    /// Geometric verification.
    #[arg(long = "verify", value_enum, default_value = "own")]
    pub verify: VerifyMode,
    /// In-plane rotation handling.
    #[arg(long = "rotation", value_enum, default_value = "search")]
    pub rotation: RotationArg,
    /// Relative scale handling: when the unrotated match is not clear, A and then B
    /// are also matched magnified twice at full size, after the rotation search, and
    /// the candidate with most coarse matches on one two-view geometry is kept
    /// (skipped when the turn the rotation search chose makes the match clear).
    #[arg(long = "scale", value_enum, default_value = "search")]
    pub scale: ScaleArg,
    /// Longest side of the images the rotation search scores on (default 256, at
    /// most --max_image_size).
    #[arg(
        long = "rotation_scoring_size",
        visible_alias = "rotation-scoring-size"
    )]
    pub rotation_scoring_size: Option<u32>,
    /// Skip the rotation search when the unrotated coarse match has at least this
    /// fraction of the cells as mutual matches (above 1: always search).
    #[arg(
        long = "rotation_accept_fraction",
        visible_alias = "rotation-accept-fraction",
        default_value_t = crate::matcher::pipeline::DEFAULT_IDENTITY_ACCEPT_FRACTION
    )]
    pub rotation_accept_fraction: f64,
    /// Full-resolution sub-pixel stage (`matcher::subpixel`): patch, or none.
    #[arg(long = "subpixel", value_enum, default_value = "patch")]
    pub subpixel: SubpixelArg,
    /// XFeat weights (else $TIEPOINT_WEIGHTS, else $TIEPOINT_CACHE/xfeat.pt).
    #[arg(long = "weights")]
    pub weights: Option<PathBuf>,
    /// Match store folder (default <database_path>.tiepoint).
    #[arg(long = "cache_path", visible_alias = "cache-path")]
    pub cache_path: Option<PathBuf>,
    /// Recompute pairs in the match store and replace rows in the database.
    #[arg(long = "overwrite")]
    pub overwrite: bool,
    /// Where the network and matching run: cpu, gpu, or auto (a hardware GPU when
    /// one opens, else the CPU). Built without the `gpu` feature: cpu only.
    #[arg(long = "device", value_enum, default_value = "auto")]
    pub device: super::device::DeviceArg,
    /// The colmap binary for --verify colmap.
    #[arg(
        long = "colmap_path",
        visible_alias = "colmap-path",
        default_value = "colmap"
    )]
    pub colmap_path: PathBuf,
    /// Write the track statistics (inliers, fine matches, mean epipolar error) as JSON.
    #[arg(long = "stats_path", visible_alias = "stats-path")]
    pub stats_path: Option<PathBuf>,
}

/// Image files under `root`, relative names with `/`, sorted.
pub fn find_images(root: &Path) -> anyhow::Result<Vec<String>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> anyhow::Result<()> {
        let entries =
            std::fs::read_dir(dir).with_context(|| format!("reading folder {}", dir.display()))?;
        for entry in entries {
            let entry = entry.with_context(|| format!("reading folder {}", dir.display()))?;
            let path = entry.path();
            if path.is_dir() {
                walk(root, &path, out)?;
                continue;
            }
            let is_image = path
                .extension()
                .and_then(|e| e.to_str())
                .map(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
                .unwrap_or(false);
            if !is_image {
                continue;
            }
            if let Ok(rel) = path.strip_prefix(root) {
                let name: Vec<String> = rel
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                out.push(name.join("/"));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(root, root, &mut out)?;
    out.sort();
    Ok(out)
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

/// Decoded full-resolution images for the sub-pixel stage, a few at a time.
struct FullResCache {
    entries: std::collections::VecDeque<(usize, std::sync::Arc<GrayImage>)>,
    capacity: usize,
}

impl FullResCache {
    fn get(
        &mut self,
        extractor: &Extractor<'_>,
        index: usize,
    ) -> Result<std::sync::Arc<GrayImage>, crate::matcher::pipeline::PipelineError> {
        if let Some(pos) = self.entries.iter().position(|(i, _)| *i == index) {
            let e = self.entries.remove(pos).expect("position is valid");
            let img = e.1.clone();
            self.entries.push_back(e);
            return Ok(img);
        }
        let img = std::sync::Arc::new(to_gray8(&extractor.decode(index)?));
        if self.entries.len() >= self.capacity {
            self.entries.pop_front();
        }
        self.entries.push_back((index, img.clone()));
        Ok(img)
    }
}

struct Registered {
    name: String,
    image_id: u32,
    size: [u32; 2],
}

pub fn run(args: MatchArgs) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let strategy: TrackStrategy = args
        .tracks
        .parse()
        .map_err(|e| anyhow::anyhow!("--tracks {}: {e}", args.tracks))?;
    let spec: PairSpec = args.pairs.parse()?;
    let model = CameraModel::from_name(&args.camera_model)
        .with_context(|| format!("--camera_model {}: unknown model", args.camera_model))?;
    if args.max_image_size < 32 {
        bail!("--max_image_size must be at least 32");
    }
    if !(args.rotation_accept_fraction >= 0.0) {
        bail!("--rotation_accept_fraction must be a number at least 0");
    }
    let weights = resolve_weights(args.weights.as_deref())?;
    let net = XFeat::load(&weights)
        .with_context(|| format!("loading the XFeat weights {}", weights.display()))?;
    let hash = weights_hash(&weights)?;
    let device = super::device::open(args.device, &weights)?;
    if !args.image_path.is_dir() {
        bail!("--image_path {} is not a folder", args.image_path.display());
    }
    let names = find_images(&args.image_path)?;
    if names.is_empty() {
        bail!("no image files in {}", args.image_path.display());
    }
    let mut partial = false;

    // Database, cameras, images.
    let mut db = Database::open_or_create(&args.database_path)?;
    let store_root = args
        .cache_path
        .clone()
        .unwrap_or_else(|| MatchStore::default_root(&args.database_path));
    Ledger::open(&store_root)?.check_names(&db, &names, args.overwrite)?;
    // Images the database holds whose files are not in the folder are named.
    for image in db.images()? {
        if names.binary_search(&image.name).is_err() {
            eprintln!(
                "skipped image {}: in the database but not in {}",
                image.name,
                args.image_path.display()
            );
            partial = true;
        }
    }
    let mut registered: Vec<Registered> = Vec::new();
    {
        let mut shared_camera: Option<(u32, [u32; 2])> = None;
        let mut writer = db.writer(false)?;
        for name in &names {
            let path = args.image_path.join(name);
            let size = match image::image_dimensions(&path) {
                Ok((w, h)) => [w, h],
                Err(e) => {
                    eprintln!("skipped image {name}: cannot read it: {e}");
                    partial = true;
                    continue;
                }
            };
            if let Some(existing) = writer.database().image_by_name(name)? {
                let camera = writer
                    .database()
                    .camera(existing.camera_id)?
                    .with_context(|| {
                        format!("image {name}: its camera {} is missing", existing.camera_id)
                    })?;
                if [camera.width, camera.height] != [u64::from(size[0]), u64::from(size[1])] {
                    eprintln!(
                        "skipped image {name}: it is {}x{} px but its camera {} is {}x{}",
                        size[0], size[1], camera.camera_id, camera.width, camera.height
                    );
                    partial = true;
                    continue;
                }
                registered.push(Registered {
                    name: name.clone(),
                    image_id: existing.image_id,
                    size,
                });
                continue;
            }
            let camera_id = match shared_camera {
                Some((id, shared_size)) if args.single_camera => {
                    if shared_size != size {
                        eprintln!(
                            "skipped image {name}: --single_camera, but it is {}x{} px and the camera is {}x{}",
                            size[0], size[1], shared_size[0], shared_size[1]
                        );
                        partial = true;
                        continue;
                    }
                    id
                }
                _ => {
                    let exif_focal =
                        crate::matcher::exif::focal_length_prior(&path, size[0], size[1]);
                    let focal = exif_focal.unwrap_or_else(|| {
                        crate::colmap::default_focal_length(u64::from(size[0]), u64::from(size[1]))
                    });
                    let params = model
                        .initialize_params(focal, u64::from(size[0]), u64::from(size[1]))
                        .with_context(|| format!("camera model {}", model.name()))?;
                    let id = writer.add_camera(&CameraRecord {
                        camera_id: 0,
                        model,
                        width: u64::from(size[0]),
                        height: u64::from(size[1]),
                        params,
                        prior_focal_length: exif_focal.is_some(),
                    })?;
                    if args.single_camera {
                        shared_camera = Some((id, size));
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
    }

    // Pairs.
    let pair_images: Vec<PairImage> = {
        let mut out = Vec::with_capacity(registered.len());
        for r in &registered {
            let position = db
                .image(r.image_id)?
                .and_then(|im| im.priors)
                .map(|p| p.tvec)
                .filter(|t| t.iter().all(|v| v.is_finite()));
            out.push(PairImage {
                name: r.name.clone(),
                position,
            });
        }
        out
    };
    let pair_list = make_pairs(&spec, &pair_images)?;
    for notice in &pair_list.notices {
        eprintln!("{notice}");
        partial = true;
    }

    // Matching.
    let mut options = PipelineOptions::with_max_image_size(args.max_image_size);
    options.rotation = match args.rotation {
        RotationArg::Search => RotationMode::Search,
        RotationArg::None => RotationMode::None,
    };
    options.scale = match args.scale {
        ScaleArg::Search => ScaleMode::Search,
        ScaleArg::None => ScaleMode::None,
    };
    options.scoring_image_size = args
        .rotation_scoring_size
        .unwrap_or_else(|| default_scoring_size(args.max_image_size))
        .min(args.max_image_size);
    options.identity_accept_fraction = args.rotation_accept_fraction;
    let store = MatchStore::open(&store_root, hash)?;
    let subpixel = match args.subpixel {
        SubpixelArg::Patch => Some(SubpixelOptions::default()),
        SubpixelArg::None => None,
    };
    let settings = pair_settings(&options, subpixel.as_ref());
    let mut full_res = FullResCache {
        entries: std::collections::VecDeque::new(),
        capacity: 6,
    };
    let mut subpixel_totals = (0usize, 0usize, 0.0f64);
    let sources: Vec<ImageSource> = registered
        .iter()
        .map(|r| ImageSource {
            name: r.name.clone(),
            path: args.image_path.join(&r.name),
        })
        .collect();
    let extractor = device.attach(Extractor::new(&net, sources, Some(&store)));
    let progress = ProgressBar::new(pair_list.pairs.len() as u64);
    progress.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} pairs, {elapsed} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    progress.set_prefix("match");
    let mut failed_images: BTreeMap<usize, String> = BTreeMap::new();
    let mut all_pairs: Vec<PairMatches> = Vec::with_capacity(pair_list.pairs.len());
    let (mut computed, mut reused) = (0usize, 0usize);
    for &(i, j) in &pair_list.pairs {
        progress.inc(1);
        if failed_images.contains_key(&i) || failed_images.contains_key(&j) {
            continue;
        }
        let (ri, rj) = (&registered[i], &registered[j]);
        let path = store.pair_path(&ri.name, &rj.name, &settings);
        if !args.overwrite && path.exists() {
            match read_pair_file(&path) {
                Ok(mut stored) if stored.size1 == ri.size && stored.size2 == rj.size => {
                    stored.image_id1 = ri.image_id;
                    stored.image_id2 = rj.image_id;
                    all_pairs.push(stored);
                    reused += 1;
                    continue;
                }
                Ok(_) => {}
                Err(e) => progress.suspend(|| eprintln!("recomputing: {e}")),
            }
        }
        progress.set_message(format!("{} / {}", ri.name, rj.name));
        let matched = match_pair(&extractor, i, j, &options).and_then(|mut r| {
            if let Some(sp) = &subpixel {
                let image_a = full_res.get(&extractor, i)?;
                let image_b = full_res.get(&extractor, j)?;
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
                Ok((r, Some(stats)))
            } else {
                Ok((r, None))
            }
        });
        let (result, subpixel_stats) = match matched {
            Ok(r) => r,
            Err(e) => {
                // Name the image that failed; skip its other pairs.
                let msg = format!("{e:#}");
                let bad = if msg.contains(&format!("image {}:", rj.name)) {
                    j
                } else {
                    i
                };
                progress.suspend(|| eprintln!("skipped image {}: {}", registered[bad].name, msg));
                failed_images.insert(bad, msg);
                partial = true;
                continue;
            }
        };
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
        if let Some(st) = &subpixel_stats {
            subpixel_totals.0 += st.matches;
            subpixel_totals.1 += st.moved;
            subpixel_totals.2 += st.mean_move_px * st.moved as f64;
        }
        write_atomically(
            &MatchStore::pair_info_path(&path),
            info.to_string().as_bytes(),
        )?;
        write_pair_file(&path, &pair, true)
            .with_context(|| format!("writing {}", path.display()))?;
        all_pairs.push(pair);
        computed += 1;
    }
    progress.finish_and_clear();
    let counts = extractor.counts();
    eprintln!(
        "matched {computed} pairs, {reused} from the match store {}; {} network runs, {} feature maps from the store ({:.1} s)",
        store.root().display(),
        counts.network_runs,
        counts.cache_loads,
        started.elapsed().as_secs_f64()
    );
    if subpixel_totals.0 > 0 {
        eprintln!(
            "sub-pixel stage: {} of {} matches moved on the original images (mean move {:.2} px)",
            subpixel_totals.1,
            subpixel_totals.0,
            subpixel_totals.2 / subpixel_totals.1.max(1) as f64
        );
    }

    // Writing.
    let already_written = computed == 0 && {
        let mut all = true;
        for p in &all_pairs {
            if db.matches(p.image_id1, p.image_id2)?.is_none() {
                all = false;
                break;
            }
        }
        all
    };
    if already_written && !args.overwrite {
        eprintln!(
            "every pair is already in {}: nothing written",
            args.database_path.display()
        );
    } else {
        let tracks_started = Instant::now();
        let tracked = apply(strategy, &all_pairs)?;
        let tracks_s = tracks_started.elapsed().as_secs_f64();
        // Keypoints tiepoint wrote earlier may be replaced (images added), others not.
        let names: BTreeMap<u32, String> = registered
            .iter()
            .map(|r| (r.image_id, r.name.clone()))
            .collect();
        let mut ledger = Ledger::open(store.root())?;
        let replace = ledger.before_write(&db, &names, &tracked.keypoints, args.overwrite)?;
        if args.verify == VerifyMode::Colmap {
            let summary = write_raw_matches(&mut db, &tracked, replace)
                .with_context(|| format!("writing {}", args.database_path.display()))?;
            ledger.after_write(&names, &tracked.keypoints)?;
            eprintln!(
                "wrote {} keypoints of {} images and the raw matches of {} pairs",
                summary.keypoints,
                summary.images,
                tracked.pairs.len()
            );
            if args.stats_path.is_some() {
                eprintln!("note: --stats_path describes tiepoint's own verification; with --verify colmap it is not written");
            }
            drop(db);
            verify_with_colmap(&args, &all_pairs, &registered)?;
            eprintln!("done in {:.1} s", started.elapsed().as_secs_f64());
            return Ok(if partial {
                Outcome::Partial
            } else {
                Outcome::Done
            });
        }
        let summary = write_tracked(&mut db, &tracked, &VerifyOptions::default(), replace)
            .with_context(|| format!("writing {}", args.database_path.display()))?;
        ledger.after_write(&names, &tracked.keypoints)?;
        let inliers: usize = summary.verifications.iter().map(|v| v.num_inliers()).sum();
        eprintln!(
            "wrote {} keypoints of {} images, {} pairs, {} verified matches ({:.1} per pair)",
            summary.keypoints,
            summary.images,
            summary.verifications.len(),
            inliers,
            inliers as f64 / summary.verifications.len().max(1) as f64
        );
        let stats = TrackStats::new(strategy, &tracked, &summary);
        eprintln!("{stats}\n  strategy time:        {tracks_s:.2} s");
        if let Some(path) = &args.stats_path {
            write_atomically(path, stats.to_json().as_bytes())
                .with_context(|| format!("writing --stats_path {}", path.display()))?;
        }
    }
    eprintln!("done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(if partial {
        Outcome::Partial
    } else {
        Outcome::Done
    })
}

/// Lets COLMAP verify `pairs`, whose raw matches are in the database and whose
/// geometries `write_raw_matches` removed.
fn verify_with_colmap(
    args: &MatchArgs,
    pairs: &[PairMatches],
    registered: &[Registered],
) -> anyhow::Result<()> {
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
    let status = Command::new(&args.colmap_path)
        .env("QT_QPA_PLATFORM", "offscreen")
        .arg("matches_importer")
        .arg("--database_path")
        .arg(&args.database_path)
        .arg("--match_list_path")
        .arg(list.path())
        .args(["--match_type", "pairs", "--SiftMatching.use_gpu", "0"])
        .status()
        .with_context(|| format!("running {}", args.colmap_path.display()))?;
    if !status.success() {
        bail!("colmap matches_importer failed ({status})");
    }
    Ok(())
}
