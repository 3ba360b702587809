//! The detector-free matcher: coarse dual-softmax matching and fine decoding.
pub mod coarse;
pub mod fine;
