//! `tiepoint prune_pairs`: writes a copy of a COLMAP database without the verified
//! pairs that a model contradicts ([`crate::refine::pair_check`]), e.g. for another
//! `colmap mapper` run; the pipeline itself does not use it.
//!
//! The work is the library's ([`crate::refine::prune`]): this file turns the
//! arguments into [`PruneOptions`], runs it and prints what it did.
use std::path::PathBuf;

use clap::Args;

use super::Outcome;
// The demo reads model folders through this path.
use crate::refine::prune::{prune, PruneOptions};

const EXAMPLES: &str = "\
Examples:
  # the pairs a model contradicts, dropped from a copy of its database:
  tiepoint prune_pairs --database_path db.db --input_path sparse --output_path pruned.db
  tiepoint prune_pairs --database_path db.db --input_path sparse/0 --output_path pruned.db \\
      --max_error 2 --overwrite
  # or re-verified on the model's poses instead:
  tiepoint prune_pairs --database_path db.db --input_path sparse \\
      --output_path reverified.db --reverify_max_error 2
The pipeline itself needs no pruning (match, colmap mapper, refine: README.md);
this command inspects or edits a database against a model.";

/// Arguments of `tiepoint prune_pairs`.
#[derive(Debug, Clone, Args)]
#[command(
    about = "Copy a COLMAP database without the verified pairs a model contradicts",
    long_about = "Copy a COLMAP database without the verified pairs a model contradicts: \
a pair whose two images are registered in the model, and whose verified matches lie \
off the model's epipolar lines (median symmetric distance above --max_error pixels), \
was verified on repeated structure. Pairs with an unregistered image are kept. With \
--reverify_max_error, such a pair (or one of two registered images with no verified \
matches) gets its raw matches near the model's epipolar lines as verified matches \
instead. The input database and model are never modified.",
    after_help = EXAMPLES
)]
pub struct PruneArgs {
    /// COLMAP database to read (never modified).
    #[arg(long = "database_path", visible_alias = "database-path")]
    pub database_path: PathBuf,
    /// A model folder (.bin or .txt), or a folder of model folders (the mapper's
    /// output: 0, 1, ...), all built from this database.
    #[arg(long = "input_path", visible_alias = "input-path")]
    pub input_path: PathBuf,
    /// Database file to write (a copy without the contradicted pairs).
    #[arg(long = "output_path", visible_alias = "output-path")]
    pub output_path: PathBuf,
    /// Largest median epipolar distance (pixels) of a pair that is kept.
    #[arg(long = "max_error", visible_alias = "max-error", default_value_t = 4.0)]
    pub max_error: f64,
    /// Re-verify on the model: a pair whose two images are in one model and whose
    /// verified matches are contradicted or missing gets its raw matches within this
    /// many pixels (symmetric epipolar distance) of the model's epipolar lines as its
    /// verified matches. Off unless given.
    #[arg(long = "reverify_max_error", visible_alias = "reverify-max-error")]
    pub reverify_max_error: Option<f64>,
    /// Fewest raw matches a re-verified pair must keep (else it has none).
    #[arg(
        long = "reverify_min_matches",
        visible_alias = "reverify-min-matches",
        default_value_t = crate::colmap::MAPPER_MIN_NUM_MATCHES
    )]
    pub reverify_min_matches: usize,
    /// Replace an existing output file.
    #[arg(long)]
    pub overwrite: bool,
}

impl PruneArgs {
    /// The library's options for these arguments.
    pub fn options(&self) -> PruneOptions {
        PruneOptions {
            database_path: self.database_path.clone(),
            input_path: self.input_path.clone(),
            output_path: self.output_path.clone(),
            max_error_px: self.max_error,
            reverify_max_error_px: self.reverify_max_error,
            reverify_min_matches: self.reverify_min_matches,
            overwrite: self.overwrite,
        }
    }
}

pub fn run(args: PruneArgs) -> anyhow::Result<Outcome> {
    let report = prune(&args.options())?;
    let name = |id: &u32| report.names.get(id).map_or("?", String::as_str);
    for c in &report.dropped {
        eprintln!(
            "prune_pairs: dropped {} - {} ({} verified matches, median epipolar distance {:.1} px)",
            name(&c.image_id1),
            name(&c.image_id2),
            c.num_matches,
            c.median_error_px
        );
    }
    for r in &report.reverified {
        eprintln!(
            "prune_pairs: re-verified {} - {}: {} of {} raw matches on the model's epipolar lines",
            name(&r.image_id1),
            name(&r.image_id2),
            r.geometry.inlier_matches.len(),
            r.num_raw
        );
    }
    let reverified = match args.reverify_max_error {
        Some(e) => format!(
            ", {} re-verified (raw matches within {e} px)",
            report.reverified.len()
        ),
        None => String::new(),
    };
    println!(
        "prune_pairs: {} model(s), {} pairs checked, {} dropped (median epipolar distance above {} px){reverified}; wrote {}",
        report.models,
        report.checked,
        report.dropped.len(),
        args.max_error,
        args.output_path.display()
    );
    Ok(Outcome::Done)
}
