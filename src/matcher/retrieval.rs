//! `--pairs retrieval:N`: each image with its N most similar images by a global
//! descriptor built from the XFeat features tiepoint computes anyway
//! (docs/decisions/191-retrieval-pairs.md).
//!
//! Steps:
//! 1. Each image's dense coarse descriptors at the rotation search's scoring size (256
//!    px by default) under the [`ORIENTATIONS`] turns of 45°: the very feature maps the
//!    rotation search uses, so they are computed once, kept in the match store and
//!    reused by the matching. Cells whose centre falls outside the rotated image (the
//!    grey padding of odd turns) are left out; each cell's 64 values are L2-normalised.
//! 2. A codebook of [`WORDS`] words fitted on the data set itself by spherical k-means
//!    (k-means++ start, seeded by [`SEED`], [`KMEANS_ITERATIONS`] Lloyd steps) on at
//!    most [`MAX_SAMPLES`] cells taken at a fixed stride over every image and turn.
//! 3. A VLAD per image and turn: residuals to the nearest word summed per word, each
//!    word's block L2-normalised (intra-normalisation), signed square root, then the
//!    whole vector L2-normalised; the mean over every image and turn is subtracted and
//!    the vector normalised again (it removes what every image shares: sky, ground).
//! 4. The similarity of images a and b is the best cosine over the turns of one of them
//!    against the other unturned: `max_k max(v_a^0 · v_b^k, v_a^k · v_b^0)`, so an
//!    aerial image turned in the plane still finds its ground partners, and the score
//!    is symmetric.
//! 5. Each image's N best (ties by index), united as unordered pairs.
//!
//! Everything runs in a fixed order on one thread where floats are summed, so the same
//! features give the same pairs bit for bit. An image whose features cannot be
//! computed gets no retrieval pairs and is named in a notice.
//!
//! `--pairs lowres:N` ranks by matching instead: every pair's coarse mutual matches at
//! the scoring size, image a upright against image b under each of the eight turns
//! (a < b), the best count kept: the rotation search's own score, on the same feature
//! maps. It costs a small match per turn and pair (quadratic in the images), and on
//! the 200-image rendered city it finds about twice the overlapping pairs the VLAD
//! finds (the decision's tables): the facades there share one style, which a global
//! descriptor does not tell apart, while the matching sees which cells agree.
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use rayon::prelude::*;

use crate::matcher::coarse::CoarseOptions;
use crate::matcher::features::{Extractor, ImageFeatures};
use crate::matcher::options::ORIENTATIONS;
use crate::matcher::pair_selection::{canonical, PairList, PairsError, Retriever};
use crate::util::progress::Progress;
use crate::util::rng::Rng;

/// Codebook size: 16 to 128 words gave the same recall on the rendered scene within
/// the spread the codebook's sampling causes (the decision's table); 32 words of 64
/// values make a 2048-value VLAD (8 KiB per turn, 64 KiB per image with its eight
/// turns), so a 10 000-image set keeps its descriptors in 640 MiB.
pub const WORDS: usize = 32;

/// XFeat's descriptor length.
const DIM: usize = 64;

/// Lloyd steps of the k-means: a fixed count keeps the fit's cost and result fixed
/// (no convergence test whose outcome could differ between builds).
pub const KMEANS_ITERATIONS: usize = 20;

/// Cells the codebook is fitted on at most (taken at a fixed stride), so the fit costs
/// the same whatever the number of images (0.4 s with the descriptors of 24 images
/// on two idle cores): over 600 per word.
pub const MAX_SAMPLES: usize = 20_000;

/// Seed of the k-means++ start.
pub const SEED: u64 = 0x7E1E_0191;

/// Per image (`None`: left out), per turn, its unit cell descriptors.
pub type ImageCells = Vec<Option<Vec<Vec<[f32; DIM]>>>>;

/// One image's global descriptors, one VLAD per turn (`k·45°`, index `k`).
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalDescriptor {
    pub turns: Vec<Vec<f32>>,
}

/// The L2-normalised descriptors of the cells of `f` whose centre lies inside the
/// rotated image.
pub fn cell_descriptors(f: &ImageFeatures) -> Vec<[f32; DIM]> {
    let [bw, bh] = f.rotation.base.map(f64::from);
    let mut out = Vec::with_capacity(f.cells());
    for i in 0..f.h8 {
        for j in 0..f.w8 {
            let centre = [j as f64 * 8.0 + 4.0, i as f64 * 8.0 + 4.0];
            let p = f.rotation.base_from_canvas(centre);
            if p[0] < 0.0 || p[1] < 0.0 || p[0] > bw || p[1] > bh {
                continue;
            }
            let at = (i * f.w8 + j) * DIM;
            let mut d = [0f32; DIM];
            d.copy_from_slice(&f.desc[at..at + DIM]);
            let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm > 0.0 {
                d.iter_mut().for_each(|v| *v /= norm);
                out.push(d);
            }
        }
    }
    out
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn normalise(v: &mut [f32]) {
    let norm = v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt() as f32;
    if norm > 0.0 {
        v.iter_mut().for_each(|x| *x /= norm);
    }
}

/// The nearest word (largest cosine; ties to the lower index).
fn nearest(codebook: &[[f32; DIM]], d: &[f32; DIM]) -> usize {
    let mut best = (f32::NEG_INFINITY, 0);
    for (w, c) in codebook.iter().enumerate() {
        let s = dot(c, d);
        if s > best.0 {
            best = (s, w);
        }
    }
    best.1
}

/// Spherical k-means of unit vectors into `words` words (k-means++ start with `seed`,
/// `iterations` Lloyd steps); deterministic. Fewer samples than words repeat words.
pub fn fit_codebook(
    samples: &[[f32; DIM]],
    words: usize,
    iterations: usize,
    seed: u64,
) -> Vec<[f32; DIM]> {
    if samples.is_empty() {
        return vec![[0.0; DIM]; words];
    }
    let mut rng = Rng::new(seed);
    let mut codebook = vec![samples[rng.below(samples.len() as u64) as usize]];
    // k-means++: the next word drawn with probability ∝ the squared distance to the
    // nearest word so far (1 − cosine, times 2, for unit vectors).
    let mut distance: Vec<f64> = samples
        .iter()
        .map(|s| f64::from(1.0 - dot(s, &codebook[0])).max(0.0))
        .collect();
    while codebook.len() < words {
        let total: f64 = distance.iter().sum();
        let pick = if total > 0.0 {
            let mut r = rng.uniform() * total;
            let mut chosen = samples.len() - 1;
            for (i, d) in distance.iter().enumerate() {
                if r < *d {
                    chosen = i;
                    break;
                }
                r -= d;
            }
            chosen
        } else {
            rng.below(samples.len() as u64) as usize
        };
        let word = samples[pick];
        for (d, s) in distance.iter_mut().zip(samples) {
            *d = d.min(f64::from(1.0 - dot(s, &word)).max(0.0));
        }
        codebook.push(word);
    }
    for _ in 0..iterations {
        // Assignments in parallel (each independent), sums in sample order.
        let assigned: Vec<usize> = samples.par_iter().map(|s| nearest(&codebook, s)).collect();
        let mut sums = vec![[0f64; DIM]; words];
        let mut counts = vec![0usize; words];
        for (s, &w) in samples.iter().zip(&assigned) {
            counts[w] += 1;
            for (acc, v) in sums[w].iter_mut().zip(s) {
                *acc += f64::from(*v);
            }
        }
        for (w, word) in codebook.iter_mut().enumerate() {
            // An empty word keeps its place.
            if counts[w] == 0 {
                continue;
            }
            let norm = sums[w].iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 0.0 {
                for (c, s) in word.iter_mut().zip(&sums[w]) {
                    *c = (s / norm) as f32;
                }
            }
        }
    }
    codebook
}

/// The VLAD of unit cell descriptors against `codebook` (intra-normalised, signed
/// square root, L2-normalised).
pub fn vlad(cells: &[[f32; DIM]], codebook: &[[f32; DIM]]) -> Vec<f32> {
    let mut v = vec![0f64; codebook.len() * DIM];
    for d in cells {
        let w = nearest(codebook, d);
        for (acc, (x, c)) in v[w * DIM..(w + 1) * DIM]
            .iter_mut()
            .zip(d.iter().zip(&codebook[w]))
        {
            *acc += f64::from(x - c);
        }
    }
    let mut out: Vec<f32> = Vec::with_capacity(v.len());
    for block in v.chunks_exact(DIM) {
        let norm = block.iter().map(|x| x * x).sum::<f64>().sqrt();
        let scale = if norm > 0.0 { 1.0 / norm } else { 0.0 };
        out.extend(block.iter().map(|x| {
            let y = x * scale;
            (y.signum() * y.abs().sqrt()) as f32
        }));
    }
    normalise(&mut out);
    out
}

/// The choices of the descriptor, for measuring them (the defaults are the module's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DescriptorParams {
    pub words: usize,
    pub subtract_mean: bool,
}

impl Default for DescriptorParams {
    fn default() -> Self {
        DescriptorParams {
            words: WORDS,
            subtract_mean: true,
        }
    }
}

/// Descriptors of a whole image set from its per-turn cells: the codebook fit, each
/// VLAD, then the mean over every image and turn removed (step 3 of the module docs).
/// `cells[i]` is `None` for an image left out; its descriptor is then `None` too.
pub fn describe(cells: &[Option<Vec<Vec<[f32; DIM]>>>]) -> Vec<Option<GlobalDescriptor>> {
    describe_with(cells, DescriptorParams::default())
}

/// [`describe`] with other choices.
pub fn describe_with(
    cells: &[Option<Vec<Vec<[f32; DIM]>>>],
    params: DescriptorParams,
) -> Vec<Option<GlobalDescriptor>> {
    let total: usize = cells
        .iter()
        .flatten()
        .flat_map(|turns| turns.iter().map(Vec::len))
        .sum();
    let stride = total.div_ceil(MAX_SAMPLES).max(1);
    let samples: Vec<[f32; DIM]> = cells
        .iter()
        .flatten()
        .flat_map(|turns| turns.iter().flatten())
        .step_by(stride)
        .copied()
        .collect();
    let codebook = fit_codebook(&samples, params.words, KMEANS_ITERATIONS, SEED);
    let mut descriptors: Vec<Option<GlobalDescriptor>> = cells
        .par_iter()
        .map(|turns| {
            turns.as_ref().map(|turns| GlobalDescriptor {
                turns: turns.iter().map(|c| vlad(c, &codebook)).collect(),
            })
        })
        .collect();
    let mut mean = vec![0f64; params.words * DIM];
    let mut count = 0usize;
    for d in descriptors.iter().flatten() {
        for t in &d.turns {
            count += 1;
            for (m, x) in mean.iter_mut().zip(t) {
                *m += f64::from(*x);
            }
        }
    }
    if count > 1 && params.subtract_mean {
        for d in descriptors.iter_mut().flatten() {
            for t in &mut d.turns {
                for (x, m) in t.iter_mut().zip(&mean) {
                    *x -= (m / count as f64) as f32;
                }
                normalise(t);
            }
        }
    }
    descriptors
}

/// The similarity of two images (step 4 of the module docs).
pub fn similarity(a: &GlobalDescriptor, b: &GlobalDescriptor) -> f32 {
    let mut best = f32::NEG_INFINITY;
    for k in 0..a.turns.len().min(b.turns.len()) {
        best = best
            .max(dot(&a.turns[0], &b.turns[k]))
            .max(dot(&a.turns[k], &b.turns[0]));
    }
    best
}

/// Each image's `n` most similar images (ties by index), as canonical pairs; images
/// without a descriptor take no part.
pub fn top_pairs(descriptors: &[Option<GlobalDescriptor>], n: usize) -> Vec<(usize, usize)> {
    let scores = similarity_matrix(descriptors);
    top_pairs_of(&scores, descriptors.len(), n)
}

/// The pairwise similarities, row-major `len × len` (`NaN` where either has no
/// descriptor, and on the diagonal).
pub fn similarity_matrix(descriptors: &[Option<GlobalDescriptor>]) -> Vec<f32> {
    let n = descriptors.len();
    let rows: Vec<Vec<f32>> = (0..n)
        .into_par_iter()
        .map(|i| {
            (0..n)
                .map(|j| match (&descriptors[i], &descriptors[j]) {
                    (Some(a), Some(b)) if i != j => similarity(a, b),
                    _ => f32::NAN,
                })
                .collect()
        })
        .collect();
    rows.concat()
}

/// Each row's `n` best of a [`similarity_matrix`] of `len` images, as canonical pairs.
pub fn top_pairs_of(scores: &[f32], len: usize, n: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in 0..len {
        let mut others: Vec<(f32, usize)> = (0..len)
            .map(|j| (scores[i * len + j], j))
            .filter(|(s, _)| !s.is_nan())
            .collect();
        others.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        out.extend(others.iter().take(n).map(|&(_, j)| (i, j)));
    }
    canonical(out)
}

/// The retrieval of one pair list: descriptors of the extractor's images computed on
/// first use and kept for every `retrieval:N` term of the spec, the small matches of
/// every pair likewise for every `lowres:N` term.
pub struct FeatureRetriever<'a> {
    extractor: &'a Extractor<'a>,
    scoring_size: u32,
    coarse: CoarseOptions,
    computed: OnceLock<(Vec<f32>, Vec<String>)>,
    lowres: OnceLock<(Vec<f32>, Vec<String>)>,
}

impl<'a> FeatureRetriever<'a> {
    /// Retrieval over the images of `extractor` at `scoring_size`.
    pub fn new(extractor: &'a Extractor<'a>, scoring_size: u32) -> FeatureRetriever<'a> {
        FeatureRetriever {
            extractor,
            scoring_size,
            coarse: CoarseOptions::default(),
            computed: OnceLock::new(),
            lowres: OnceLock::new(),
        }
    }

    /// The coarse matcher's options for `lowres:N` (the matching's own, so that its
    /// score is the rotation search's).
    pub fn with_coarse(mut self, coarse: CoarseOptions) -> FeatureRetriever<'a> {
        self.coarse = coarse;
        self
    }

    /// The `lowres:N` score of every pair, row-major `len × len` (`NaN` on the
    /// diagonal and for an image whose features failed, named in the notices):
    /// [`lowres_score`] of the lower index upright against the higher one's turns.
    pub fn lowres_scores(&self) -> Result<(Vec<f32>, Vec<String>), PairsError> {
        let n = self.extractor.images().len();
        let started = Instant::now();
        let mut notices = Vec::new();
        let size = self.scoring_size;
        let mut upright = Vec::with_capacity(n);
        for (i, source) in self.extractor.images().iter().enumerate() {
            match self.extractor.features(i, size, 0) {
                Ok(f) => upright.push(Some(f)),
                Err(e) => {
                    notices.push(format!(
                        "lowres pairs: image {} has no features ({e:#}); it gets no lowres pairs",
                        source.name
                    ));
                    upright.push(None);
                }
            }
        }
        let mut scores = vec![f32::NAN; n * n];
        let total = (n * n.saturating_sub(1) / 2) as u64;
        let progress = Progress::new("lowres pairs", "pairs", total);
        let ks: Vec<u8> = (0..ORIENTATIONS).collect();
        // Each image's turns against every image before it, the images in parallel
        // (largest share first): memory holds the upright maps and one image's turns
        // per thread, not every turn of every image.
        let rows: Vec<(usize, Result<Vec<Option<usize>>, String>)> = (1..n)
            .rev()
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|b| {
                let done = std::cell::Cell::new(0usize);
                let row = (|| {
                    if upright[b].is_none() {
                        return Ok(vec![None; b]);
                    }
                    let turns = self
                        .extractor
                        .features_many(b, size, 1, &ks)
                        .map_err(|e| format!("{e:#}"))?;
                    (0..b)
                        .map(|a| {
                            let score = match &upright[a] {
                                Some(fa) => {
                                    Some(lowres_score(self.extractor, fa, &turns, &self.coarse)?)
                                }
                                None => None,
                            };
                            progress.inc();
                            done.set(done.get() + 1);
                            Ok(score)
                        })
                        .collect::<Result<Vec<_>, PairsError>>()
                        .map_err(|e| e.to_string())
                })();
                // A row left out or cut short still counts its pairs as done.
                for _ in done.get()..b {
                    progress.inc();
                }
                (b, row)
            })
            .collect();
        for (b, row) in rows {
            match row {
                Ok(row) => {
                    for (a, score) in row.into_iter().enumerate() {
                        if let Some(score) = score {
                            scores[a * n + b] = score as f32;
                            scores[b * n + a] = score as f32;
                        }
                    }
                }
                Err(e) => notices.push(format!(
                    "lowres pairs: image {} has no lowres scores against the images before it ({e}); it gets none of those pairs",
                    self.extractor.images()[b].name
                )),
            }
        }
        progress.finish();
        eprintln!(
            "lowres pairs: {total} pairs matched at {size} px under {ORIENTATIONS} turns in {:.1} s",
            started.elapsed().as_secs_f64()
        );
        Ok((scores, notices))
    }

    /// Each image's descriptor (`None` for one whose features failed, named in the
    /// notices).
    pub fn descriptors(&self) -> (Vec<Option<GlobalDescriptor>>, Vec<String>) {
        let (cells, notices) = self.cells();
        let started = Instant::now();
        let descriptors = describe(&cells);
        eprintln!(
            "retrieval: codebook and descriptors {:.1} s",
            started.elapsed().as_secs_f64()
        );
        (descriptors, notices)
    }

    /// Each image's cells under every turn ([`cell_descriptors`]; `None` for an image
    /// whose features failed, named in the notices).
    pub fn cells(&self) -> (ImageCells, Vec<String>) {
        let started = Instant::now();
        let ks: Vec<u8> = (0..ORIENTATIONS).collect();
        let mut notices = Vec::new();
        let mut cells = Vec::with_capacity(self.extractor.images().len());
        for (i, source) in self.extractor.images().iter().enumerate() {
            match self.extractor.features_many(i, self.scoring_size, 1, &ks) {
                Ok(views) => cells.push(Some(
                    views
                        .iter()
                        .map(|f| cell_descriptors(f))
                        .collect::<Vec<_>>(),
                )),
                Err(e) => {
                    notices.push(format!(
                        "retrieval: image {} has no descriptor ({e:#}); it gets no retrieval pairs",
                        source.name
                    ));
                    cells.push(None);
                }
            }
        }
        let counts = self.extractor.counts();
        eprintln!(
            "retrieval: {} images at {} px under {} turns: features {:.1} s ({} network runs, {} from the store)",
            cells.len(),
            self.scoring_size,
            ORIENTATIONS,
            started.elapsed().as_secs_f64(),
            counts.network_runs,
            counts.cache_loads,
        );
        (cells, notices)
    }
}

/// The `lowres:N` score of a pair: the most coarse mutual matches of `a` upright
/// against any of `b`'s turns, the rotation search's own score (the mutual-match count
/// of each orientation at the scoring size).
pub fn lowres_score(
    extractor: &Extractor<'_>,
    a: &ImageFeatures,
    b_turns: &[Arc<ImageFeatures>],
    coarse: &CoarseOptions,
) -> Result<usize, PairsError> {
    let mut best = 0;
    for fb in b_turns {
        let matches = extractor
            .compute()
            .coarse_matches(&a.desc, &fb.desc, coarse)
            .map_err(|e| PairsError::Features {
                reason: format!("coarse matching at the scoring size: {e}"),
            })?;
        best = best.max(matches.len());
    }
    Ok(best)
}

impl Retriever for FeatureRetriever<'_> {
    fn retrieve(&self, n: usize) -> Result<PairList, PairsError> {
        let (scores, notices) = self.computed.get_or_init(|| {
            let (descriptors, notices) = self.descriptors();
            let started = Instant::now();
            let scores = similarity_matrix(&descriptors);
            eprintln!(
                "retrieval: {} similarities in {:.2} s",
                descriptors.len() * descriptors.len().saturating_sub(1) / 2,
                started.elapsed().as_secs_f64()
            );
            (scores, notices)
        });
        Ok(PairList {
            pairs: top_pairs_of(scores, self.extractor.images().len(), n),
            notices: notices.clone(),
        })
    }

    fn retrieve_lowres(&self, n: usize) -> Result<PairList, PairsError> {
        if self.lowres.get().is_none() {
            let computed = self.lowres_scores()?;
            let _ = self.lowres.set(computed);
        }
        let (scores, notices) = self.lowres.get().expect("set above");
        Ok(PairList {
            pairs: top_pairs_of(scores, self.extractor.images().len(), n),
            notices: notices.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(seed: u64, n: usize) -> Vec<[f32; DIM]> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|_| {
                let mut d = [0f32; DIM];
                d.iter_mut().for_each(|v| *v = rng.normal() as f32);
                normalise(&mut d);
                d
            })
            .collect()
    }

    #[test]
    fn codebook_and_descriptors_are_deterministic() {
        let s = unit(3, 500);
        let a = fit_codebook(&s, 8, 10, 1);
        assert_eq!(a, fit_codebook(&s, 8, 10, 1));
        assert_ne!(a, fit_codebook(&s, 8, 10, 2));
        let cells: Vec<_> = (0..4)
            .map(|i| Some(vec![unit(10 + i, 200), unit(20 + i, 200)]))
            .collect();
        let d1 = describe(&cells);
        assert_eq!(d1, describe(&cells));
        for d in d1.iter().flatten() {
            for t in &d.turns {
                assert_eq!(t.len(), WORDS * DIM);
                let n: f32 = t.iter().map(|x| x * x).sum();
                assert!((n - 1.0).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn top_pairs_take_the_best_and_skip_images_without_descriptor() {
        // Images 0 and 1 share their cells, 2 and 3 theirs; 4 has none.
        let (p, q) = (unit(1, 300), unit(2, 300));
        let cells = vec![
            Some(vec![p.clone()]),
            Some(vec![p[..250].to_vec()]),
            Some(vec![q.clone()]),
            Some(vec![q[50..].to_vec()]),
            None,
        ];
        let d = describe(&cells);
        assert!(d[4].is_none());
        assert_eq!(top_pairs(&d, 1), vec![(0, 1), (2, 3)]);
        assert_eq!(top_pairs(&d, 10).len(), 6);
    }
}
