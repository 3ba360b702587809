//! The paper's metrics against ground truth: pair pose AUC and matching accuracy
//! ([`pairs`]), model accuracy after a similarity alignment ([`model`]), cloud-to-cloud
//! distance ([`cloud`]), and the ground-truth readers ([`gt`]).
pub mod cloud;
pub mod gt;
pub mod model;
pub mod pairs;
