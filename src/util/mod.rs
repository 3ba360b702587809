//! Small shared helpers.
pub mod fs;
pub mod lru;
pub mod rng;
