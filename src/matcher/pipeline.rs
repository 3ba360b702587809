//! From images to per-pair sub-pixel matches: features (computed once per image and
//! orientation, cached), coarse dual-softmax matching, bidirectional fine matching and
//! the orientation search that makes the matcher survive in-plane rotation.
//!
//! # Rotation robustness (decided, with the reason)
//! XFeat is not rotation invariant: beyond about ±45° dense matching collapses. The
//! matcher therefore searches the in-plane rotation of B in 45° steps: B's network image
//! is rotated by `k·45°` (k = 0..7) onto a canvas holding the whole rotated image
//! ([`Rotation`]), the backbone runs on each rotated copy, and A (never rotated) is
//! matched against each. Rotating the image rather than the feature map keeps the
//! descriptors what the network was trained to produce; rotating a 1/8 feature map by
//! 45° would interpolate descriptors between cells, which the network never saw.
//! The matcher never looks at file names or metadata to guess a rotation.
//!
//! The search is made cheap in three ways:
//! 1. **Identity first.** The full-size match of the unrotated images is needed in the
//!    common case anyway, so it runs first; when its mutual matches are at least
//!    [`PipelineOptions::identity_accept_fraction`] (default 0.1) of the smaller grid's
//!    cells, the orientation is settled and nothing else runs. Measured at full size
//!    (`identity_coarse_matches` in the match store's pair records): on the Sacre
//!    Coeur rotation set (an image against a rotated copy, ~1060 px, ~12,000 cells)
//!    the unrotated match of a rotated pair had 0.7–9.6 % of the cells (the highest at
//!    45°, where XFeat still half works, so accepting it would still give a usable
//!    match), the correct orientation 24–65 %; on Herz-Jesus-P8 every pair had 10.7–67 %
//!    at 1024 px, and at 1440 px all but the widest pair (8.7 %, which then went through
//!    the search and kept 0°). The fraction falls with the grid size (a flatter dual
//!    softmax), so weak wide-baseline pairs pay for a search they do not need; they
//!    never lose their match to it (step 3).
//! 2. **Small scoring images.** Otherwise the eight orientations are scored at
//!    [`PipelineOptions::scoring_image_size`] (default 256 px; each image's scoring
//!    copies are computed once and cached), the most coarse mutual matches winning
//!    (ties: the smallest `k`).
//! 3. **Full-size decision.** When the winner is not the identity, B's full-size copy
//!    at that orientation is matched and kept only if it has more coarse matches than
//!    the identity's match already at hand, so a poor choice at 256 px can cost time
//!    but never replace a better unrotated match.
//!
//! Measured on this 2-core machine under heavy shared load, in CPU seconds of the
//! whole `tiepoint match` run (user + system, `/usr/bin/time`), against the earlier
//! search (all eight orientations always scored, at half of `max_image_size`):
//!
//! | run | no search | earlier search | this search |
//! |---|---|---|---|
//! | Herz-Jesus-P8, 28 pairs, 1024 px | 31.6 s | 46.3 s | 31.2 s |
//! | Sacre Coeur, 3 images × 7 rotated copies, 21 pairs | – | 77.7 s | 49.1 s |
//!
//! with identical orientations and matches in both (Herz-Jesus: every pair 0°, AUC@10
//! 0.951; Sacre Coeur: every pair the true angle, minimum 5,234 verified inliers; all
//! 70 pairs: minimum 5,312, `colmap_scripts/rotation_bench.sh`).
//!
//! # Scale robustness (decided, with the reason)
//! XFeat is not scale invariant either. An oblique aerial image sees a facade at a
//! ground resolution 1.5–4 times coarser than a street-level image (the paper's
//! datasets: 1.45–2.1 times, its Table 1; the demo scene: 3.1–4.1), and at equal
//! network sizes the two rarely match: on the demo scene (`tiepoint demo`, 800 px
//! images, 140 aerial-ground pairs) 17 pairs came out right (GT epipolar error of
//! the verified inliers, median below 2 px) with 2,562 inliers. With the aerial
//! network image magnified twice, 38 pairs with 6,275 inliers.
//!
//! So when the unrotated match is not clear (the same test as the rotation search),
//! after the rotation search, A magnified twice and B magnified twice
//! ([`SCALE_SEARCH_UPSCALE`], [`crate::matcher::preprocess::prepare_scaled`]) are
//! matched at full size too, and the candidate with the highest [`geometric_score`]
//! (coarse matches consistent with one fundamental matrix) is kept. Decided on the
//! same 140 pairs:
//! - The mutual-match count cannot choose: a wrong scale gives as many mutual
//!   matches, scattered.
//! - Scoring on the small images of the rotation search (256 px) cannot either: the
//!   geometric scores there were 25–45 for right and wrong candidates alike. At full
//!   size the magnified aerial image scored highest on 33 of the 38 pairs it makes
//!   right, and the search ends with 35 right pairs and 6,084 inliers.
//! - Deciding at half size instead (A at full size against B at half size, a quarter
//!   of the cells) took 146 s instead of 237 s for the 140 pairs but ended with 27
//!   right pairs and 4,895 inliers.
//! - The cost is two more full-size coarse matches, one of four times the cells, on
//!   the pairs that are not clear (about 1.7 s a pair at 800 px on 2 cores instead of
//!   0.35 s); `--scale none` turns it off.
//! - It is skipped when the rotation search chose a turn that makes the match clear
//!   (the identity's test on the turned grids): on the 70 rotated Sacre Coeur pairs
//!   (`colmap_scripts/rotation_bench.sh`) no magnified candidate ever won, and the
//!   skip cut the run from 1,528 to 427 CPU s with the same inliers in every pair.
//!
//! # Geometry of a rotated copy
//! Coordinates here are *corner* coordinates (the first pixel spans `[0, 1]`, its centre
//! at 0.5, as COLMAP's). With the base network image of `w × h` and the canvas of
//! `W × H`, a point `p` of the base maps to `q = c' + R_k (p − c)` with `c = (w/2, h/2)`,
//! `c' = (W/2, H/2)` and `R_k` the rotation by `k·45°` (x right, y down; exact 0/±1 for
//! multiples of 90°, so those copies are exact pixel permutations). For odd `k` the
//! canvas is square with side `(w + h)/√2` rounded up to a multiple of 32; for `k` = 2, 6
//! it is `h × w`. Canvas pixels outside the rotated image get the image's mean grey
//! (XFeat normalises its input per image; black padding would shift that and draw
//! strong edges). Points come back through `p = c + R_kᵀ (q − c')`, then to original
//! pixels by the per-axis resize ratio; a point more than one network pixel outside the
//! image drops its match, one closer is clipped.
//!
//! # Output
//! [`PairResult`]: the bidirectional two-anchor fine matches (see `fine`) of A's
//! original-image COLMAP pixels against B's, each with its `P_f`, and the orientation
//! chosen with every orientation's score.
//!
//! # Where the arithmetic runs
//! By default the CPU network (`XFeat`) and `matcher::coarse` do the work. An
//! [`Extractor`] given a [`MatchCompute`] ([`Extractor::with_compute`]; the GPU path of
//! `crate::gpu` is one, behind the `gpu` feature) sends the backbone forward, the
//! coarse matching and the fine head there instead; preprocessing, rotation, the fine
//! decoding and the mapping back to original pixels stay here, shared by both.
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use thiserror::Error;

use nalgebra::Vector2;

use crate::geometry::two_view::{estimate_fundamental_ransac, EpipolarDistance, RansacOptions};
use crate::matcher::coarse::{match_coarse, CoarseError, CoarseMatch, CoarseOptions};
use crate::matcher::fine::{refine_bidirectional, Anchor, FineError, FineOptions, GridGeometry};
use crate::matcher::network::xfeat::{NetworkError, XFeat, DESC_DIM};
use crate::matcher::preprocess::{prepare_scaled, GrayImage32, PreprocessError, SIDE_MULTIPLE};

/// Orientations searched: `k·45°`, k = 0..7.
pub const ORIENTATIONS: u8 = 8;

/// Longest side of the images the orientation search scores on, by default.
pub const DEFAULT_SCORING_IMAGE_SIZE: u32 = 256;

/// Default of [`PipelineOptions::identity_accept_fraction`].
pub const DEFAULT_IDENTITY_ACCEPT_FRACTION: f64 = 0.1;

/// Magnification of the image of coarser ground resolution in the scale search.
pub const SCALE_SEARCH_UPSCALE: u32 = 2;

/// Whether to search the relative scale of the pair (see the module docs); also
/// `--scale` (the variant docs are its help).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ScaleMode {
    /// Also try A and B each at twice the size (aerial against ground), match at the best.
    Search,
    /// Match both at --max_image_size.
    None,
}

/// Whether to search B's in-plane rotation; also `--rotation` (the variant docs are
/// its help).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RotationMode {
    /// Try B at 8 orientations (45° steps) at a coarse size, match at the best.
    Search,
    /// Match the images as they are.
    None,
}

/// Options of the per-pair pipeline.
#[derive(Clone, Debug, PartialEq)]
pub struct PipelineOptions {
    /// Longest side of the network input (never upscaled). Default 1440 (paper).
    pub max_image_size: u32,
    /// Longest side of the images the orientation search scores on.
    pub scoring_image_size: u32,
    /// The identity is kept without searching when the full-size coarse match of the
    /// unrotated images has at least this fraction of the smaller grid's cells as
    /// mutual matches (a value above 1 always searches).
    pub identity_accept_fraction: f64,
    pub rotation: RotationMode,
    pub scale: ScaleMode,
    pub coarse: CoarseOptions,
    pub fine: FineOptions,
}

impl PipelineOptions {
    /// Defaults for a given `max_image_size`: scoring at half of it (at least 256 px,
    /// at most `max_image_size`), rotation search on, default coarse and fine options.
    pub fn with_max_image_size(max_image_size: u32) -> Self {
        Self {
            max_image_size,
            scoring_image_size: default_scoring_size(max_image_size),
            identity_accept_fraction: DEFAULT_IDENTITY_ACCEPT_FRACTION,
            rotation: RotationMode::Search,
            scale: ScaleMode::Search,
            coarse: CoarseOptions::default(),
            fine: FineOptions::default(),
        }
    }
}

impl Default for PipelineOptions {
    fn default() -> Self {
        Self::with_max_image_size(1440)
    }
}

/// [`DEFAULT_SCORING_IMAGE_SIZE`], at most `max_image_size`.
pub fn default_scoring_size(max_image_size: u32) -> u32 {
    DEFAULT_SCORING_IMAGE_SIZE.min(max_image_size)
}

/// Whether `mutual_matches` coarse matches of the unrotated pair, on grids whose
/// smaller one has `cells` cells, settle the orientation without a search.
pub fn identity_is_clear(mutual_matches: usize, cells: usize, options: &PipelineOptions) -> bool {
    cells > 0 && mutual_matches as f64 >= options.identity_accept_fraction * cells as f64
}

#[derive(Debug, Error)]
pub enum PipelineError {
    #[error("image {name}: {source}")]
    Image {
        /// The image's index in the extractor's list.
        index: usize,
        name: String,
        #[source]
        source: PreprocessError,
    },
    #[error("image {name}: network: {source}")]
    Network {
        index: usize,
        name: String,
        #[source]
        source: Box<NetworkError>,
    },
    #[error("pair {name_a} / {name_b}: coarse matching: {source}")]
    Coarse {
        name_a: String,
        name_b: String,
        #[source]
        source: CoarseError,
    },
    #[error("pair {name_a} / {name_b}: fine matching: {source}")]
    Fine {
        name_a: String,
        name_b: String,
        #[source]
        source: FineError,
    },
    #[error("pair {name_a} / {name_b}: fine head: {source}")]
    FineHead {
        name_a: String,
        name_b: String,
        #[source]
        source: Box<NetworkError>,
    },
    #[error("image {name}: feature cache: {message}")]
    Cache {
        index: usize,
        name: String,
        message: String,
    },
    #[error("{what} on {backend}: {source}")]
    Compute {
        /// The image's index when one image's step failed (else a pair's).
        image: Option<usize>,
        /// The image or pair and the step, e.g. `image a.png: backbone`.
        what: String,
        backend: String,
        #[source]
        source: ComputeError,
    },
    #[error("image index {index} is not in the image list of {count}")]
    NoSuchImage { index: usize, count: usize },
}

impl PipelineError {
    /// The index of the one image whose step failed (`None` for a pair's step).
    pub fn failed_image(&self) -> Option<usize> {
        match self {
            PipelineError::Image { index, .. }
            | PipelineError::Network { index, .. }
            | PipelineError::Cache { index, .. } => Some(*index),
            PipelineError::Compute { image, .. } => *image,
            _ => None,
        }
    }
}

/// A failure of a [`MatchCompute`] backend.
pub type ComputeError = Box<dyn std::error::Error + Send + Sync>;

/// The three heavy steps of matching, on a backend other than the CPU network.
///
/// Each must compute what the CPU path computes (`XFeat::dense_features`' descriptors,
/// `matcher::coarse::match_coarse`, `XFeat::fine_logits`) up to the backend's rounding.
pub trait MatchCompute: Sync {
    /// One line naming the backend (a GPU adapter, say), for messages.
    fn describe(&self) -> String;
    /// The raw 1/8 descriptor map of a network-sized image: `(h8, w8, desc)` with cell
    /// `(i, j)` at `(i·w8 + j)·64`.
    fn dense_descriptors(
        &self,
        image: &GrayImage32,
    ) -> Result<(usize, usize, Vec<f32>), ComputeError>;
    /// Coarse matches of `desc_a` against `desc_b` (64-d rows).
    fn coarse_matches(
        &self,
        desc_a: &[f32],
        desc_b: &[f32],
        options: &CoarseOptions,
    ) -> Result<Vec<CoarseMatch>, ComputeError>;
    /// The fine head's `n × 64` logits of the descriptor rows `fa` against `fb`.
    fn fine_logits(&self, fa: &[f32], fb: &[f32], n: usize) -> Result<Vec<f32>, ComputeError>;
}

/// A rotation of a base network image by `k·45°` onto a canvas (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rotation {
    /// Multiples of 45°, 0..7.
    pub k: u8,
    /// `[width, height]` of the unrotated network image.
    pub base: [u32; 2],
    /// `[width, height]` of the canvas, multiples of 32.
    pub canvas: [u32; 2],
}

impl Rotation {
    /// The rotation by `k·45°` (k taken modulo 8) of a `base_width × base_height` image.
    pub fn new(k: u8, base_width: u32, base_height: u32) -> Rotation {
        let k = k % ORIENTATIONS;
        let canvas = match k {
            0 | 4 => [base_width, base_height],
            2 | 6 => [base_height, base_width],
            _ => {
                let side = f64::from(base_width + base_height) * std::f64::consts::FRAC_1_SQRT_2;
                let m = f64::from(SIDE_MULTIPLE);
                let side = ((side / m).ceil() * m) as u32;
                [side, side]
            }
        };
        Rotation {
            k,
            base: [base_width, base_height],
            canvas,
        }
    }

    /// The angle in degrees.
    pub fn degrees(&self) -> f64 {
        f64::from(self.k) * 45.0
    }

    /// `(cos, sin)` of the angle, exact for multiples of 90°.
    fn cos_sin(&self) -> (f64, f64) {
        let r = std::f64::consts::FRAC_1_SQRT_2;
        let cos = [1.0, r, 0.0, -r, -1.0, -r, 0.0, r];
        let sin = [0.0, r, 1.0, r, 0.0, -r, -1.0, -r];
        (cos[self.k as usize], sin[self.k as usize])
    }

    /// A base point (corner coordinates) on the canvas.
    pub fn canvas_from_base(&self, p: [f64; 2]) -> [f64; 2] {
        let (c, s) = self.cos_sin();
        let (dx, dy) = (
            p[0] - f64::from(self.base[0]) / 2.0,
            p[1] - f64::from(self.base[1]) / 2.0,
        );
        [
            f64::from(self.canvas[0]) / 2.0 + c * dx - s * dy,
            f64::from(self.canvas[1]) / 2.0 + s * dx + c * dy,
        ]
    }

    /// A canvas point (corner coordinates) back on the base image.
    pub fn base_from_canvas(&self, q: [f64; 2]) -> [f64; 2] {
        let (c, s) = self.cos_sin();
        let (dx, dy) = (
            q[0] - f64::from(self.canvas[0]) / 2.0,
            q[1] - f64::from(self.canvas[1]) / 2.0,
        );
        [
            f64::from(self.base[0]) / 2.0 + c * dx + s * dy,
            f64::from(self.base[1]) / 2.0 - s * dx + c * dy,
        ]
    }
}

/// Rotates a network image by `k·45°` onto its canvas (bilinear; mean grey outside).
pub fn rotate_image(image: &GrayImage32, k: u8) -> (GrayImage32, Rotation) {
    let rotation = Rotation::new(k, image.width, image.height);
    if rotation.k == 0 {
        return (image.clone(), rotation);
    }
    let (w, h) = (image.width as usize, image.height as usize);
    let mean = if image.data.is_empty() {
        0.0
    } else {
        (image.data.iter().map(|&v| f64::from(v)).sum::<f64>() / image.data.len() as f64) as f32
    };
    let [cw, ch] = rotation.canvas;
    let mut data = vec![mean; cw as usize * ch as usize];
    for (row, out) in data.chunks_exact_mut(cw as usize).enumerate() {
        for (col, value) in out.iter_mut().enumerate() {
            let p = rotation.base_from_canvas([col as f64 + 0.5, row as f64 + 0.5]);
            // Index coordinates (pixel centres at integers).
            let (x, y) = (p[0] - 0.5, p[1] - 0.5);
            if x < -0.5 || y < -0.5 || x > w as f64 - 0.5 || y > h as f64 - 0.5 {
                continue;
            }
            let x = x.clamp(0.0, (w - 1) as f64);
            let y = y.clamp(0.0, (h - 1) as f64);
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
            let at = |xx: usize, yy: usize| image.data[yy * w + xx];
            let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
            let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
            *value = top * (1.0 - fy) + bottom * fy;
        }
    }
    (
        GrayImage32 {
            width: cw,
            height: ch,
            data,
        },
        rotation,
    )
}

/// The dense descriptors of one image at one size and orientation.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageFeatures {
    /// `[width, height]` of the original image.
    pub original: [u32; 2],
    /// How the network input (the canvas) relates to the unrotated network image.
    pub rotation: Rotation,
    /// Grid size: `canvas / 8`.
    pub w8: usize,
    pub h8: usize,
    /// Raw (not normalised) descriptors, `h8·w8 × 64`, cell `(i, j)` at `(i·w8 + j)·64`.
    pub desc: Vec<f32>,
}

impl ImageFeatures {
    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.w8 * self.h8
    }

    /// The grid as the fine decoder sees it: the canvas in network pixels, with a
    /// ratio of 1 so that decoded points come out in canvas corner coordinates.
    fn grid(&self) -> GridGeometry {
        GridGeometry {
            network_width: self.rotation.canvas[0],
            network_height: self.rotation.canvas[1],
            original_width: self.rotation.canvas[0],
            original_height: self.rotation.canvas[1],
        }
    }

    /// Original pixels per network pixel (mean of the two axes).
    pub fn ratio(&self) -> f64 {
        let [bw, bh] = self.rotation.base.map(f64::from);
        let [ow, oh] = self.original.map(f64::from);
        0.5 * (ow / bw.max(1.0) + oh / bh.max(1.0))
    }

    /// A canvas point (corner coordinates) in original-image COLMAP pixels; `None`
    /// when it lies more than one network pixel outside the image.
    pub fn to_original(&self, q: [f64; 2]) -> Option<[f64; 2]> {
        let p = self.rotation.base_from_canvas(q);
        let [bw, bh] = self.rotation.base.map(f64::from);
        if p[0] < -1.0 || p[1] < -1.0 || p[0] > bw + 1.0 || p[1] > bh + 1.0 {
            return None;
        }
        let [ow, oh] = self.original.map(f64::from);
        Some([
            (p[0].clamp(0.0, bw) * ow / bw).clamp(0.0, ow),
            (p[1].clamp(0.0, bh) * oh / bh).clamp(0.0, oh),
        ])
    }
}

/// Runs the backbone on `gray` (the original image) resized to `image_size` and
/// rotated by `k·45°`.
pub fn compute_features(
    net: &XFeat,
    gray: &GrayImage32,
    image_size: u32,
    k: u8,
    (index, name): (usize, &str),
) -> Result<ImageFeatures, PipelineError> {
    compute_features_on(net, None, gray, image_size, 1, k, (index, name))
}

/// [`compute_features`] with the backbone on `compute` when given, the network image
/// magnified `upscale` times ([`crate::matcher::preprocess::prepare_scaled`]).
pub fn compute_features_on(
    net: &XFeat,
    compute: Option<&dyn MatchCompute>,
    gray: &GrayImage32,
    image_size: u32,
    upscale: u32,
    k: u8,
    (index, name): (usize, &str),
) -> Result<ImageFeatures, PipelineError> {
    let prepared =
        prepare_scaled(gray, image_size, upscale, name).map_err(|source| PipelineError::Image {
            index,
            name: name.to_owned(),
            source,
        })?;
    let (canvas, rotation) = rotate_image(&prepared.image, k);
    let (h8, w8, desc) = match compute {
        Some(c) => c
            .dense_descriptors(&canvas)
            .map_err(|source| PipelineError::Compute {
                image: Some(index),
                what: format!("image {name}: backbone"),
                backend: c.describe(),
                source,
            })?,
        None => {
            let dense = net
                .dense_features(&canvas)
                .map_err(|source| PipelineError::Network {
                    index,
                    name: name.to_owned(),
                    source: Box::new(source),
                })?;
            (dense.h8, dense.w8, dense.desc)
        }
    };
    Ok(ImageFeatures {
        original: [prepared.original_width, prepared.original_height],
        rotation,
        w8,
        h8,
        desc,
    })
}

/// What identifies one cached feature map of an image.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct FeatureKey {
    /// The image's index in the caller's list.
    pub image: usize,
    /// Longest side the image was resized to.
    pub image_size: u32,
    /// Magnification after that resize (1, or [`SCALE_SEARCH_UPSCALE`]).
    pub upscale: u32,
    /// Orientation, multiples of 45°.
    pub k: u8,
}

/// Where features persist between runs (the match store implements it).
pub trait FeatureCache: Sync {
    /// The cached features, or `None` when absent or stale.
    fn load(
        &self,
        image: &ImageSource,
        image_size: u32,
        upscale: u32,
        k: u8,
    ) -> Option<ImageFeatures>;
    /// Saves features; a failure is reported, matching goes on.
    fn save(
        &self,
        image: &ImageSource,
        image_size: u32,
        upscale: u32,
        k: u8,
        features: &ImageFeatures,
    ) -> Result<(), String>;
}

/// One image as the pipeline sees it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImageSource {
    /// The name in the database (path relative to the image folder).
    pub name: String,
    pub path: PathBuf,
}

/// Counts of the work done, for reports and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExtractorCounts {
    /// Backbone runs.
    pub network_runs: usize,
    /// Feature maps read from the persistent cache.
    pub cache_loads: usize,
    /// Image decodes.
    pub decodes: usize,
}

/// Feature maps in memory and their insertion order.
type MemoryCache = (
    HashMap<FeatureKey, Arc<ImageFeatures>>,
    VecDeque<FeatureKey>,
    usize,
);

/// Features on demand: memory, then the persistent cache, then the network.
///
/// Memory holds feature maps of at most `memory_bytes` of descriptors in all (1 GiB;
/// oldest dropped first, the newest always kept); the
/// persistent cache, when given, holds all of them.
pub struct Extractor<'a> {
    net: &'a XFeat,
    compute: Option<&'a dyn MatchCompute>,
    images: Vec<ImageSource>,
    cache: Option<&'a dyn FeatureCache>,
    memory: Mutex<MemoryCache>,
    memory_bytes: usize,
    counts: Mutex<ExtractorCounts>,
}

impl<'a> Extractor<'a> {
    pub fn new(
        net: &'a XFeat,
        images: Vec<ImageSource>,
        cache: Option<&'a dyn FeatureCache>,
    ) -> Extractor<'a> {
        Extractor {
            net,
            compute: None,
            images,
            cache,
            memory: Mutex::new((HashMap::new(), VecDeque::new(), 0)),
            memory_bytes: 1 << 30,
            counts: Mutex::new(ExtractorCounts::default()),
        }
    }

    /// Runs the backbone, coarse matching and fine head on `compute` instead of the
    /// CPU network.
    pub fn with_compute(mut self, compute: &'a dyn MatchCompute) -> Extractor<'a> {
        self.compute = Some(compute);
        self
    }

    pub fn net(&self) -> &XFeat {
        self.net
    }

    /// The backend given by [`Extractor::with_compute`], if any.
    pub fn compute(&self) -> Option<&'a dyn MatchCompute> {
        self.compute
    }

    pub fn images(&self) -> &[ImageSource] {
        &self.images
    }

    pub fn counts(&self) -> ExtractorCounts {
        self.counts.lock().map(|c| *c).unwrap_or_default()
    }

    fn source(&self, image: usize) -> Result<&ImageSource, PipelineError> {
        self.images.get(image).ok_or(PipelineError::NoSuchImage {
            index: image,
            count: self.images.len(),
        })
    }

    fn remember(&self, key: FeatureKey, features: Arc<ImageFeatures>) {
        if let Ok(mut guard) = self.memory.lock() {
            let (map, order, bytes) = &mut *guard;
            let size = features.desc.len() * std::mem::size_of::<f32>();
            match map.insert(key.clone(), features) {
                None => order.push_back(key),
                Some(old) => *bytes -= old.desc.len() * std::mem::size_of::<f32>(),
            }
            *bytes += size;
            while *bytes > self.memory_bytes && order.len() > 1 {
                if let Some(old) = order.pop_front() {
                    if let Some(f) = map.remove(&old) {
                        *bytes -= f.desc.len() * std::mem::size_of::<f32>();
                    }
                }
            }
        }
    }

    fn recall(&self, key: &FeatureKey) -> Option<Arc<ImageFeatures>> {
        self.memory.lock().ok()?.0.get(key).cloned()
    }

    fn bump(&self, f: impl FnOnce(&mut ExtractorCounts)) {
        if let Ok(mut c) = self.counts.lock() {
            f(&mut c);
        }
    }

    /// Decodes an image to XFeat's grey.
    pub fn decode(&self, image: usize) -> Result<GrayImage32, PipelineError> {
        let src = self.source(image)?;
        self.bump(|c| c.decodes += 1);
        let img = image::open(&src.path).map_err(|source| PipelineError::Image {
            index: image,
            name: src.name.clone(),
            source: PreprocessError::Read {
                path: src.path.clone(),
                source,
            },
        })?;
        Ok(GrayImage32::from_dynamic(&img))
    }

    /// The features of `image` at `image_size`, rotated by `k·45°`.
    pub fn features(
        &self,
        image: usize,
        image_size: u32,
        k: u8,
    ) -> Result<Arc<ImageFeatures>, PipelineError> {
        self.features_scaled(image, image_size, 1, k)
    }

    /// The features of `image` at `image_size` magnified `upscale` times, rotated by
    /// `k·45°`.
    pub fn features_scaled(
        &self,
        image: usize,
        image_size: u32,
        upscale: u32,
        k: u8,
    ) -> Result<Arc<ImageFeatures>, PipelineError> {
        Ok(self
            .features_many(image, image_size, upscale, &[k])?
            .remove(0))
    }

    /// The features of `image` at `image_size` (magnified `upscale` times) for each
    /// orientation in `ks`, decoding the image at most once.
    pub fn features_many(
        &self,
        image: usize,
        image_size: u32,
        upscale: u32,
        ks: &[u8],
    ) -> Result<Vec<Arc<ImageFeatures>>, PipelineError> {
        let src = self.source(image)?.clone();
        let mut out: Vec<Option<Arc<ImageFeatures>>> = Vec::with_capacity(ks.len());
        for &k in ks {
            let key = FeatureKey {
                image,
                image_size,
                upscale,
                k,
            };
            let mut found = self.recall(&key);
            if found.is_none() {
                if let Some(f) = self
                    .cache
                    .and_then(|c| c.load(&src, image_size, upscale, k))
                {
                    self.bump(|c| c.cache_loads += 1);
                    let f = Arc::new(f);
                    self.remember(key, f.clone());
                    found = Some(f);
                }
            }
            out.push(found);
        }
        if out.iter().any(Option::is_none) {
            let gray = self.decode(image)?;
            for (slot, &k) in out.iter_mut().zip(ks) {
                if slot.is_some() {
                    continue;
                }
                let f = compute_features_on(
                    self.net,
                    self.compute,
                    &gray,
                    image_size,
                    upscale,
                    k,
                    (image, &src.name),
                )?;
                self.bump(|c| c.network_runs += 1);
                if let Some(cache) = self.cache {
                    if let Err(message) = cache.save(&src, image_size, upscale, k, &f) {
                        return Err(PipelineError::Cache {
                            index: image,
                            name: src.name.clone(),
                            message,
                        });
                    }
                }
                let f = Arc::new(f);
                self.remember(
                    FeatureKey {
                        image,
                        image_size,
                        upscale,
                        k,
                    },
                    f.clone(),
                );
                *slot = Some(f);
            }
        }
        Ok(out.into_iter().flatten().collect())
    }
}

/// The matches of one pair.
#[derive(Clone, Debug, PartialEq)]
pub struct PairResult {
    /// Points in A, original-image COLMAP pixels (first pixel centre at 0.5).
    pub points_a: Vec<[f32; 2]>,
    /// The corresponding points in B, same convention.
    pub points_b: Vec<[f32; 2]>,
    /// `P_f` of each match.
    pub confidence: Vec<f32>,
    /// The orientation of B matched, multiples of 45°.
    pub rotation_k: u8,
    /// Coarse mutual matches per orientation at the scoring size (empty when no
    /// search ran).
    pub orientation_scores: Vec<usize>,
    /// Magnification of A's and of B's network image in the match kept (1, or
    /// [`SCALE_SEARCH_UPSCALE`] for the one of coarser ground resolution).
    pub upscale_a: u32,
    pub upscale_b: u32,
    /// [`geometric_score`]s at full size of the scale candidates: as the rotation
    /// search left the pair, A magnified, B magnified (empty when no scale search ran).
    pub scale_scores: Vec<usize>,
    /// Whether the unrotated match was clear enough to skip the search.
    pub identity_accepted: bool,
    /// Coarse mutual matches of the unrotated images at full size.
    pub identity_coarse_matches: usize,
    /// Coarse mutual matches at full size.
    pub coarse_matches: usize,
    /// Per match: whether A's point is the one held on its grid corner (else B's).
    pub anchor_a: Vec<bool>,
    /// Original pixels per network pixel of A and of B (mean of the two axes).
    pub ratio_a: f64,
    pub ratio_b: f64,
}

/// The orientation with the most matches (the smallest `k` on ties).
pub fn best_orientation(scores: &[usize]) -> u8 {
    let mut best = 0usize;
    for (k, &s) in scores.iter().enumerate() {
        if s > scores[best] {
            best = k;
        }
    }
    best as u8
}

fn coarse(
    compute: Option<&dyn MatchCompute>,
    a: &ImageFeatures,
    b: &ImageFeatures,
    options: &CoarseOptions,
    names: (&str, &str),
) -> Result<Vec<CoarseMatch>, PipelineError> {
    if let Some(c) = compute {
        return c
            .coarse_matches(&a.desc, &b.desc, options)
            .map_err(|source| PipelineError::Compute {
                image: None,
                what: format!("pair {} / {}: coarse matching", names.0, names.1),
                backend: c.describe(),
                source,
            });
    }
    match_coarse(&a.desc, &b.desc, DESC_DIM, options).map_err(|source| PipelineError::Coarse {
        name_a: names.0.to_owned(),
        name_b: names.1.to_owned(),
        source,
    })
}

/// Sampson threshold of [`geometric_score`], in canvas pixels: half a cell, the
/// quantisation of a coarse match.
pub const GEOMETRIC_SCORE_MAX_ERROR: f64 = 4.0;

/// RANSAC samples of [`geometric_score`].
const GEOMETRIC_SCORE_ITERATIONS: usize = 2000;

/// The number of coarse matches consistent with one fundamental matrix: cell centres
/// of A's and B's canvases, seven-point RANSAC at [`GEOMETRIC_SCORE_MAX_ERROR`]
/// (Sampson), seeded so the score is deterministic. A candidate matched at the wrong
/// scale or orientation still has many mutual matches, but they scatter; this counts
/// only those that agree on one two-view geometry.
pub fn geometric_score(a: &ImageFeatures, b: &ImageFeatures, matches: &[CoarseMatch]) -> usize {
    let centre = |f: &ImageFeatures, idx: u32| {
        let (i, w) = (idx as usize, f.w8.max(1));
        Vector2::new((i % w) as f64 * 8.0 + 4.0, (i / w) as f64 * 8.0 + 4.0)
    };
    let xa: Vec<Vector2<f64>> = matches.iter().map(|m| centre(a, m.idx_a)).collect();
    let xb: Vec<Vector2<f64>> = matches.iter().map(|m| centre(b, m.idx_b)).collect();
    let options = RansacOptions {
        max_error: GEOMETRIC_SCORE_MAX_ERROR,
        confidence: 0.999,
        max_iterations: GEOMETRIC_SCORE_ITERATIONS,
        seed: 0x5ca1_e5ea_5c00 ^ matches.len() as u64,
    };
    match estimate_fundamental_ransac(&xa, &xb, &options, EpipolarDistance::Sampson) {
        Ok(Some(e)) => e.num_inliers,
        _ => 0,
    }
}

/// Matches image `a` against image `b` (indices into the extractor's list).
pub fn match_pair(
    extractor: &Extractor<'_>,
    a: usize,
    b: usize,
    options: &PipelineOptions,
) -> Result<PairResult, PipelineError> {
    let name_a = extractor.source(a)?.name.clone();
    let name_b = extractor.source(b)?.name.clone();
    let names = (name_a.as_str(), name_b.as_str());
    let fa0 = extractor.features(a, options.max_image_size, 0)?;
    let fb0 = extractor.features(b, options.max_image_size, 0)?;
    let coarse0 = coarse(extractor.compute(), &fa0, &fb0, &options.coarse, names)?;
    let cells = fa0.cells().min(fb0.cells());
    let identity_coarse_matches = coarse0.len();
    let mut rotation_k = 0u8;
    let (mut upscale_a, mut upscale_b) = (1u32, 1u32);
    let mut orientation_scores = Vec::new();
    let mut scale_scores = Vec::new();
    let identity_accepted = (options.rotation == RotationMode::Search
        || options.scale == ScaleMode::Search)
        && identity_is_clear(coarse0.len(), cells, options);
    let (mut fa, mut fb, mut coarse_matches) = (fa0, fb0, coarse0);
    if !identity_accepted && options.rotation == RotationMode::Search {
        let size = options.scoring_image_size;
        let fa_small = extractor.features(a, size, 0)?;
        let ks: Vec<u8> = (0..ORIENTATIONS).collect();
        let fbs = extractor.features_many(b, size, 1, &ks)?;
        for fbk in &fbs {
            orientation_scores
                .push(coarse(extractor.compute(), &fa_small, fbk, &options.coarse, names)?.len());
        }
        let best = best_orientation(&orientation_scores);
        if best != 0 {
            // The small images chose a rotation; the full-size match decides
            // between it and the identity, whose match is already at hand.
            let fbk = extractor.features(b, options.max_image_size, best)?;
            let coarse_k = coarse(extractor.compute(), &fa, &fbk, &options.coarse, names)?;
            if coarse_k.len() > coarse_matches.len() {
                (fb, coarse_matches, rotation_k) = (fbk, coarse_k, best);
            }
        }
    }
    // A rotation that made the match clear (the identity's test, on the rotated
    // grids) settles the pair: the scale candidates would cost two full-size matches
    // for nothing (on rotated copies of one image they never won).
    let rotation_accepted = rotation_k != 0
        && identity_is_clear(coarse_matches.len(), fa.cells().min(fb.cells()), options);
    if !identity_accepted && !rotation_accepted && options.scale == ScaleMode::Search {
        // Each image magnified in turn at the orientation chosen, decided at full
        // size by the geometric score (the mutual-match count does not tell a
        // wrong scale apart: it scatters, but it is as large).
        let mut best = geometric_score(&fa, &fb, &coarse_matches);
        scale_scores.push(best);
        for (ua, ub) in [(SCALE_SEARCH_UPSCALE, 1), (1, SCALE_SEARCH_UPSCALE)] {
            let fa_c = extractor.features_scaled(a, options.max_image_size, ua, 0)?;
            let fb_c = extractor.features_scaled(b, options.max_image_size, ub, rotation_k)?;
            let coarse_c = coarse(extractor.compute(), &fa_c, &fb_c, &options.coarse, names)?;
            let score = geometric_score(&fa_c, &fb_c, &coarse_c);
            scale_scores.push(score);
            if score > best {
                best = score;
                (fa, fb, coarse_matches) = (fa_c, fb_c, coarse_c);
                (upscale_a, upscale_b) = (ua, ub);
            }
        }
    }
    let n = coarse_matches.len();
    let mut desc_a = Vec::with_capacity(n * DESC_DIM);
    let mut desc_b = Vec::with_capacity(n * DESC_DIM);
    for m in &coarse_matches {
        let (ia, ib) = (m.idx_a as usize, m.idx_b as usize);
        desc_a.extend_from_slice(&fa.desc[ia * DESC_DIM..(ia + 1) * DESC_DIM]);
        desc_b.extend_from_slice(&fb.desc[ib * DESC_DIM..(ib + 1) * DESC_DIM]);
    }
    let head_error = |source| PipelineError::FineHead {
        name_a: name_a.clone(),
        name_b: name_b.clone(),
        source: Box::new(source),
    };
    let (logits_ab, logits_ba) = if n == 0 {
        (Vec::new(), Vec::new())
    } else if let Some(c) = extractor.compute() {
        let head = |x: &[f32], y: &[f32]| {
            c.fine_logits(x, y, n)
                .map_err(|source| PipelineError::Compute {
                    image: None,
                    what: format!("pair {name_a} / {name_b}: fine head"),
                    backend: c.describe(),
                    source,
                })
        };
        (head(&desc_a, &desc_b)?, head(&desc_b, &desc_a)?)
    } else {
        (
            extractor
                .net()
                .fine_logits(&desc_a, &desc_b, n)
                .map_err(head_error)?,
            extractor
                .net()
                .fine_logits(&desc_b, &desc_a, n)
                .map_err(head_error)?,
        )
    };
    let fine = refine_bidirectional(
        &coarse_matches,
        &logits_ab,
        &logits_ba,
        &fa.grid(),
        &fb.grid(),
        &options.fine,
    )
    .map_err(|source| PipelineError::Fine {
        name_a: name_a.clone(),
        name_b: name_b.clone(),
        source,
    })?;
    let mut result = PairResult {
        points_a: Vec::with_capacity(fine.len()),
        points_b: Vec::with_capacity(fine.len()),
        confidence: Vec::with_capacity(fine.len()),
        rotation_k,
        orientation_scores,
        upscale_a,
        upscale_b,
        scale_scores,
        identity_accepted,
        identity_coarse_matches,
        coarse_matches: n,
        anchor_a: Vec::with_capacity(fine.len()),
        ratio_a: fa.ratio(),
        ratio_b: fb.ratio(),
    };
    for m in &fine {
        let (Some(pa), Some(pb)) = (fa.to_original(m.point_a), fb.to_original(m.point_b)) else {
            continue;
        };
        result.points_a.push([pa[0] as f32, pa[1] as f32]);
        result.points_b.push([pb[0] as f32, pb[1] as f32]);
        result.confidence.push(m.confidence.clamp(0.0, 1.0));
        result.anchor_a.push(m.anchor == Anchor::A);
    }
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_round_trip_and_compose() {
        for k in 0..8u8 {
            let r = Rotation::new(k, 640, 480);
            for p in [[0.0, 0.0], [640.0, 480.0], [12.5, 300.25], [320.0, 240.0]] {
                let q = r.canvas_from_base(p);
                let back = r.base_from_canvas(q);
                assert!((back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9);
                // Inside the canvas.
                assert!(
                    q[0] >= -1e-9 && q[0] <= f64::from(r.canvas[0]) + 1e-9,
                    "{k} {q:?}"
                );
                assert!(
                    q[1] >= -1e-9 && q[1] <= f64::from(r.canvas[1]) + 1e-9,
                    "{k} {q:?}"
                );
            }
            assert_eq!(r.canvas[0] % SIDE_MULTIPLE, 0);
            assert_eq!(r.canvas[1] % SIDE_MULTIPLE, 0);
        }
        // 90° (k = 2) sends the x axis to the y axis (x right, y down).
        let r = Rotation::new(2, 640, 480);
        assert_eq!(r.canvas, [480, 640]);
        let a = r.canvas_from_base([320.0, 240.0]);
        let b = r.canvas_from_base([330.0, 240.0]);
        assert!((b[0] - a[0]).abs() < 1e-12 && (b[1] - a[1] - 10.0).abs() < 1e-12);
        // 45° then 45° equals 90° up to the canvas offset: directions compose.
        let r1 = Rotation::new(1, 64, 64);
        let d0 = r1.canvas_from_base([32.0, 32.0]);
        let d1 = r1.canvas_from_base([42.0, 32.0]);
        let h = std::f64::consts::FRAC_1_SQRT_2 * 10.0;
        assert!((d1[0] - d0[0] - h).abs() < 1e-9 && (d1[1] - d0[1] - h).abs() < 1e-9);
    }

    #[test]
    fn quarter_turns_are_exact_pixel_permutations() {
        let (w, h) = (64usize, 32usize);
        let data: Vec<f32> = (0..w * h).map(|i| i as f32).collect();
        let img = GrayImage32 {
            width: w as u32,
            height: h as u32,
            data,
        };
        let (r, rot) = rotate_image(&img, 2);
        assert_eq!((r.width, r.height), (32, 64));
        // Independent derivation: x right, y down, rotation by +90° maps base pixel
        // (x, y) to canvas pixel (h - 1 - y, x).
        for y in 0..h {
            for x in 0..w {
                let (cx, cy) = (h - 1 - y, x);
                assert_eq!(r.data[cy * h + cx], img.data[y * w + x], "({x}, {y})");
            }
        }
        let (r4, _) = rotate_image(&img, 4);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(r4.data[(h - 1 - y) * w + (w - 1 - x)], img.data[y * w + x]);
            }
        }
        assert_eq!(rot.k, 2);
    }

    #[test]
    fn points_outside_the_image_are_dropped_and_near_ones_clipped() {
        let f = ImageFeatures {
            original: [1000, 500],
            rotation: Rotation::new(1, 640, 320),
            w8: 0,
            h8: 0,
            desc: Vec::new(),
        };
        // Canvas corner: far outside the rotated image.
        assert_eq!(f.to_original([0.0, 0.0]), None);
        let r = f.rotation;
        let q = r.canvas_from_base([320.0, 160.0]);
        let p = f.to_original(q).unwrap();
        assert!((p[0] - 500.0).abs() < 1e-9 && (p[1] - 250.0).abs() < 1e-9);
        let q = r.canvas_from_base([-0.5, 10.0]);
        let p = f.to_original(q).unwrap();
        assert_eq!(p[0], 0.0);
    }

    #[test]
    fn geometric_score_counts_matches_of_one_two_view_geometry() {
        // Points at depths 4-12 seen by two cameras 1 apart (a 5° turn between them)
        // on 320 x 240 canvases; each match is the pair of cells the point falls in.
        let feat = || ImageFeatures {
            original: [320, 240],
            rotation: Rotation::new(0, 320, 240),
            w8: 40,
            h8: 30,
            desc: Vec::new(),
        };
        let (a, b) = (feat(), feat());
        let project = |x: f64, y: f64, z: f64| (160.0 + 200.0 * x / z, 120.0 + 200.0 * y / z);
        let (c, s) = (5f64.to_radians().cos(), 5f64.to_radians().sin());
        let mut state = 12345u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let cell = |(u, v): (f64, f64)| -> Option<u32> {
            (u >= 0.0 && v >= 0.0 && u < 320.0 && v < 240.0)
                .then(|| (v / 8.0) as u32 * 40 + (u / 8.0) as u32)
        };
        let mut consistent = Vec::new();
        while consistent.len() < 300 {
            let z = 4.0 + 8.0 * next();
            let (x, y) = ((next() - 0.5) * z, (next() - 0.5) * 0.75 * z);
            // Camera 2: rotated 5° about y, then shifted 1 along x.
            let (x2, z2) = (c * x + s * z - 1.0, -s * x + c * z);
            if let (Some(ia), Some(ib)) = (cell(project(x, y, z)), cell(project(x2, y, z2))) {
                consistent.push(CoarseMatch {
                    idx_a: ia,
                    idx_b: ib,
                    confidence: 0.5,
                });
            }
        }
        let n = consistent.len();
        let all = geometric_score(&a, &b, &consistent);
        assert!(all >= n * 9 / 10, "{all} of {n}");
        let mut scattered = consistent.clone();
        for m in &mut scattered {
            m.idx_b = (next() * 1200.0) as u32;
        }
        let random = geometric_score(&a, &b, &scattered);
        assert!(random <= n / 4, "{random} of {n}");
        let mixed: Vec<CoarseMatch> = consistent
            .iter()
            .zip(&scattered)
            .enumerate()
            .map(|(i, (c, s))| if i % 2 == 0 { *c } else { *s })
            .collect();
        let half = geometric_score(&a, &b, &mixed);
        assert!(half >= n * 2 / 5 && half <= n * 13 / 20, "{half} of {n}");
        assert_eq!(geometric_score(&a, &b, &[]), 0);
    }

    #[test]
    fn best_orientation_prefers_most_then_smallest() {
        assert_eq!(best_orientation(&[3, 9, 2, 9, 0, 0, 0, 0]), 1);
        assert_eq!(best_orientation(&[0; 8]), 0);
        assert_eq!(best_orientation(&[1, 0, 0, 0, 0, 0, 0, 7]), 7);
    }
}
