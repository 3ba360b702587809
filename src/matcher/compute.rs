//! Where the arithmetic of matching runs.
//!
//! An [`crate::matcher::features::Extractor`] always runs the backbone forward, the
//! coarse matching and the fine head on one [`MatchCompute`]: [`CpuCompute`] (the CPU
//! network `XFeat` and `matcher::coarse`, the reference), or the GPU path of
//! `crate::gpu` behind the `gpu` feature. Preprocessing, rotation, the fine decoding
//! and the mapping back to original pixels stay in the matcher, shared by both.
use crate::matcher::coarse::{match_coarse, CoarseMatch, CoarseOptions};
use crate::matcher::network::xfeat::{XFeat, DESC_DIM};
use crate::matcher::preprocess::GrayImage32;

/// A failure of a [`MatchCompute`] backend.
pub type ComputeError = Box<dyn std::error::Error + Send + Sync>;

/// The three heavy steps of matching, on one backend.
///
/// Each must compute what the CPU path ([`CpuCompute`]) computes (`XFeat::dense_features`' descriptors,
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

/// The CPU path: XFeat's Rust network and `matcher::coarse`. Its errors are the
/// network's and the coarse matcher's own (`NetworkError`, `CoarseError`), boxed.
pub struct CpuCompute {
    net: XFeat,
}

impl CpuCompute {
    pub fn new(net: XFeat) -> CpuCompute {
        CpuCompute { net }
    }

    pub fn net(&self) -> &XFeat {
        &self.net
    }
}

impl MatchCompute for CpuCompute {
    fn describe(&self) -> String {
        "CPU".to_owned()
    }

    fn dense_descriptors(
        &self,
        image: &GrayImage32,
    ) -> Result<(usize, usize, Vec<f32>), ComputeError> {
        // The keypoint head (about 6 % of the FLOPs) is not used by detector-free
        // matching; the descriptors are the same without it.
        let dense = self.net.dense_features_without_keypoints(image)?;
        Ok((dense.h8, dense.w8, dense.desc))
    }

    fn coarse_matches(
        &self,
        desc_a: &[f32],
        desc_b: &[f32],
        options: &CoarseOptions,
    ) -> Result<Vec<CoarseMatch>, ComputeError> {
        Ok(match_coarse(desc_a, desc_b, DESC_DIM, options)?)
    }

    fn fine_logits(&self, fa: &[f32], fb: &[f32], n: usize) -> Result<Vec<f32>, ComputeError> {
        Ok(self.net.fine_logits(fa, fb, n)?)
    }
}
