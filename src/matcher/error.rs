//! What can go wrong while matching one pair; image-level variants carry the image's
//! index ([`PipelineError::failed_image`]).
use thiserror::Error;

use crate::matcher::coarse::CoarseError;
use crate::matcher::compute::ComputeError;
use crate::matcher::fine::FineError;
use crate::matcher::network::xfeat::NetworkError;
use crate::matcher::preprocess::PreprocessError;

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
    #[error("{name} = {value} is not a valid option")]
    InvalidOption { name: &'static str, value: String },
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
