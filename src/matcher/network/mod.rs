//! The XFeat network on the CPU: `.pt` reader, layers, and the model.
pub mod layers;
pub mod weights;
pub mod xfeat;

pub use weights::{StateDict, Tensor, WeightsError};
pub use xfeat::{DenseFeatures, LayerTiming, NetworkError, XFeat, CELL, DESC_DIM, FINE_WINDOW};
