//! Small shared helpers.
pub mod fs;
pub mod hash;
pub mod image_files;
pub mod lru;
pub mod options;
pub mod progress;
pub mod rng;
