//! Features on demand: the dense descriptors of an image at one size, magnification and
//! orientation, computed once and cached (in memory, then the match store).
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use crate::matcher::compute::MatchCompute;
use crate::matcher::error::PipelineError;
use crate::matcher::fine::GridGeometry;
use crate::matcher::preprocess::{prepare_scaled, GrayImage32, PreprocessError};
use crate::matcher::rotation::{rotate_image, Rotation};
use crate::matcher::stage_time::{Stage, StageTimes};
use crate::util::lru::Lru;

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
    pub(crate) fn grid(&self) -> GridGeometry {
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

/// Runs the backbone on `compute` on `gray` (the original image) resized to
/// `image_size` and rotated by `k·45°`.
pub fn compute_features(
    compute: &dyn MatchCompute,
    gray: &GrayImage32,
    image_size: u32,
    k: u8,
    (index, name): (usize, &str),
) -> Result<ImageFeatures, PipelineError> {
    compute_features_on(compute, gray, image_size, 1, k, (index, name))
}

/// [`compute_features`] with the network image magnified `upscale` times
/// ([`crate::matcher::preprocess::prepare_scaled`]).
pub fn compute_features_on(
    compute: &dyn MatchCompute,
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
    let (h8, w8, desc) = compute
        .dense_descriptors(&canvas)
        .map_err(|source| PipelineError::backbone(compute, (index, name), source))?;
    Ok(ImageFeatures {
        original: [prepared.original_width, prepared.original_height],
        rotation,
        w8,
        h8,
        desc,
    })
}

/// Bytes of descriptors the [`Extractor`] keeps in memory (1 GiB).
pub const MEMORY_BYTES: usize = 1 << 30;

/// What identifies one cached feature map of an image.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct FeatureKey {
    /// The image's index in the caller's list.
    pub image: usize,
    /// Longest side the image was resized to.
    pub image_size: u32,
    /// Magnification after that resize (1, or [`crate::matcher::options::SCALE_SEARCH_UPSCALE`]).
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

/// Which feature maps the persistent cache is given (all are looked up there).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Persist {
    /// Every map computed.
    All,
    /// The maps as the image is, at any size, and every orientation at this size (the
    /// rotation search's and the retrieval's scoring size); magnified maps and turned
    /// maps at other sizes stay in memory only. So the cache grows with the images,
    /// not with the orientations and magnifications the pairs ask for; those are
    /// recomputed from the image (one backbone run) when a later run needs them.
    UprightAndTurnsAt(u32),
}

impl Persist {
    /// Whether the map of `image_size`, magnified `upscale` times and turned `k`·45°,
    /// goes to the persistent cache.
    pub fn keeps(self, image_size: u32, upscale: u32, k: u8) -> bool {
        match self {
            Persist::All => true,
            Persist::UprightAndTurnsAt(size) => upscale == 1 && (k == 0 || image_size == size),
        }
    }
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

/// Features on demand: memory, then the persistent cache, then the backbone on the
/// extractor's [`MatchCompute`].
///
/// Memory holds feature maps of at most [`MEMORY_BYTES`] of descriptors in all (least
/// recently used dropped first, the newest always kept); the
/// persistent cache, when given, holds those [`Persist`] keeps (all by default).
pub struct Extractor<'a> {
    compute: &'a dyn MatchCompute,
    images: Vec<ImageSource>,
    cache: Option<&'a dyn FeatureCache>,
    persist: Persist,
    memory: Mutex<Lru<FeatureKey, Arc<ImageFeatures>>>,
    counts: Mutex<ExtractorCounts>,
    times: StageTimes,
}

impl<'a> Extractor<'a> {
    /// Features of `images` computed on `compute`, persisted in `cache` when given.
    pub fn new(
        compute: &'a dyn MatchCompute,
        images: Vec<ImageSource>,
        cache: Option<&'a dyn FeatureCache>,
    ) -> Extractor<'a> {
        Extractor {
            compute,
            images,
            cache,
            persist: Persist::All,
            memory: Mutex::new(Lru::with_budget(MEMORY_BYTES)),
            counts: Mutex::new(ExtractorCounts::default()),
            times: StageTimes::default(),
        }
    }

    /// The same extractor giving the persistent cache only the maps `persist` keeps.
    pub fn persisting(self, persist: Persist) -> Extractor<'a> {
        Extractor { persist, ..self }
    }

    /// The backend the backbone, coarse matching and fine head run on.
    pub fn compute(&self) -> &'a dyn MatchCompute {
        self.compute
    }

    pub fn images(&self) -> &[ImageSource] {
        &self.images
    }

    pub fn counts(&self) -> ExtractorCounts {
        self.counts.lock().map(|c| *c).unwrap_or_default()
    }

    /// Wall time by stage of everything run through this extractor: its own
    /// (decoding, backbone, feature store) and what the pair matching adds.
    pub fn stage_times(&self) -> &StageTimes {
        &self.times
    }

    pub(crate) fn source(&self, image: usize) -> Result<&ImageSource, PipelineError> {
        self.images.get(image).ok_or(PipelineError::NoSuchImage {
            index: image,
            count: self.images.len(),
        })
    }

    fn remember(&self, key: FeatureKey, features: Arc<ImageFeatures>) {
        if let Ok(mut memory) = self.memory.lock() {
            let size = features.desc.len() * std::mem::size_of::<f32>();
            memory.insert(key, features, size);
        }
    }

    fn recall(&self, key: &FeatureKey) -> Option<Arc<ImageFeatures>> {
        self.memory.lock().ok()?.get(key)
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
        self.times.time(Stage::Decode, || {
            let img = image::open(&src.path).map_err(|source| PipelineError::Image {
                index: image,
                name: src.name.clone(),
                source: PreprocessError::Read {
                    path: src.path.clone(),
                    source,
                },
            })?;
            Ok(GrayImage32::from_dynamic(&img))
        })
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
                let loaded = self.times.time(Stage::FeatureStore, || {
                    self.cache
                        .and_then(|c| c.load(&src, image_size, upscale, k))
                });
                if let Some(f) = loaded {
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
                let f = self.times.time(Stage::Backbone, || {
                    compute_features_on(
                        self.compute,
                        &gray,
                        image_size,
                        upscale,
                        k,
                        (image, &src.name),
                    )
                })?;
                self.bump(|c| c.network_runs += 1);
                if let Some(cache) = self
                    .cache
                    .filter(|_| self.persist.keeps(image_size, upscale, k))
                {
                    let saved = self.times.time(Stage::FeatureStore, || {
                        cache.save(&src, image_size, upscale, k, &f)
                    });
                    if let Err(message) = saved {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matcher::rotation::Rotation;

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
}
