//! The paper's metrics against ground truth: pair pose AUC and matching accuracy
//! ([`pair_pose`], over a database's pairs: [`database_pairs`]), model accuracy after
//! a similarity alignment ([`model`]), cloud-to-cloud distance ([`cloud`]), the
//! ground-truth readers ([`gt`]), the text and JSON reports of `tiepoint eval`
//! ([`output`]), and the matches of a rendered scene checked against its exact
//! geometry ([`rendered_matches`]).
pub mod cloud;
pub mod database_pairs;
pub mod gt;
pub mod model;
pub mod output;
pub mod pair_pose;
pub mod points;
pub mod rendered_matches;
