//! What can go wrong while matching one pair; image-level variants carry the image's
//! index ([`PipelineError::failed_image`]).
use thiserror::Error;

use crate::matcher::coarse::CoarseError;
use crate::matcher::compute::{ComputeError, MatchCompute};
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

impl PipelineError {
    /// A backbone failure of image `index` on `compute` (the CPU's network errors keep
    /// their own variant).
    pub(crate) fn backbone(
        compute: &dyn MatchCompute,
        (index, name): (usize, &str),
        source: ComputeError,
    ) -> PipelineError {
        match source.downcast::<NetworkError>() {
            Ok(source) => PipelineError::Network {
                index,
                name: name.to_owned(),
                source,
            },
            Err(source) => PipelineError::Compute {
                image: Some(index),
                what: format!("image {name}: backbone"),
                backend: compute.describe(),
                source,
            },
        }
    }

    /// A coarse matching failure of the pair `names` on `compute`.
    pub(crate) fn coarse(
        compute: &dyn MatchCompute,
        names: (&str, &str),
        source: ComputeError,
    ) -> PipelineError {
        match source.downcast::<CoarseError>() {
            Ok(source) => PipelineError::Coarse {
                name_a: names.0.to_owned(),
                name_b: names.1.to_owned(),
                source: *source,
            },
            Err(source) => PipelineError::Compute {
                image: None,
                what: format!("pair {} / {}: coarse matching", names.0, names.1),
                backend: compute.describe(),
                source,
            },
        }
    }

    /// A fine head failure of the pair `names` on `compute`.
    pub(crate) fn fine_head(
        compute: &dyn MatchCompute,
        names: (&str, &str),
        source: ComputeError,
    ) -> PipelineError {
        match source.downcast::<NetworkError>() {
            Ok(source) => PipelineError::FineHead {
                name_a: names.0.to_owned(),
                name_b: names.1.to_owned(),
                source,
            },
            Err(source) => PipelineError::Compute {
                image: None,
                what: format!("pair {} / {}: fine head", names.0, names.1),
                backend: compute.describe(),
                source,
            },
        }
    }
}
