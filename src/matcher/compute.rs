//! Where the arithmetic of matching runs.
//!
//! By default the CPU network (`XFeat`) and `matcher::coarse` do the work. An
//! [`crate::matcher::features::Extractor`] given a [`MatchCompute`]
//! (`Extractor::with_compute`; the GPU path of `crate::gpu` is one, behind the `gpu`
//! feature) sends the backbone forward, the coarse matching and the fine head there
//! instead; preprocessing, rotation, the fine decoding and the mapping back to
//! original pixels stay in the matcher, shared by both.
use crate::matcher::coarse::{CoarseMatch, CoarseOptions};
use crate::matcher::preprocess::GrayImage32;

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
