//! Small shared helpers.
pub mod fs;
pub mod image_files;
pub mod lru;
pub mod rng;
