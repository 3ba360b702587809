//! Command-line interface: `main` parses, [`run`] dispatches to one file per
//! subcommand, and the error chain is printed once.
//!
//! Exit codes (`docs/conventions.md`): 0 everything done; 1 finished, but some inputs were skipped
//! (each named on stderr); 2 failed, nothing the user had was changed.
use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub mod demo;
pub mod eval;
pub mod match_cmd;
pub mod model_convert;
pub mod model_stats;
pub mod prune_pairs;
pub mod refine;
pub mod synth;

/// What a subcommand that did not fail reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything was done.
    Done,
    /// Finished, but some inputs were skipped (each already named on stderr).
    Partial,
}

impl Outcome {
    /// [`Outcome::Partial`] when some inputs were skipped, else [`Outcome::Done`].
    pub fn partial_if(skipped: bool) -> Self {
        if skipped {
            Outcome::Partial
        } else {
            Outcome::Done
        }
    }
}

/// `--format` of the commands that report: text or JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Human-readable lines (`model_stats`: in `colmap model_analyzer`'s wording).
    Text,
    /// One JSON object (keys in the command's `--help`).
    Json,
}

const EXAMPLES: &str = "\
Examples:
  tiepoint match --database_path db.db --image_path images/
  tiepoint match --database_path db.db --image_path images/ --shard 0/4 --shard_store shards/
  tiepoint merge_shards --database_path db.db --image_path images/ --shard_store shards/
  tiepoint model_convert --input_path sparse/0 --output_path sparse_txt --output_type TXT
  tiepoint model_stats --input_path sparse/0 --format json
  tiepoint eval pairs --database_path db.db --gt_path gt_dense_cameras --format json
  tiepoint eval model --input_path sparse/0 --gt_path gt_dense_cameras
  tiepoint eval cloud --input_path sparse/0 --reference_path reference.ply --gt_path gt_dense_cameras
  tiepoint synth --output_path /tmp/scene --seed 0
  tiepoint demo --workspace_path /tmp/tiepoint-demo
  tiepoint refine --database_path db.db --image_path images --input_path sparse/0 --output_path refined
  tiepoint prune_pairs --database_path db.db --input_path sparse --output_path pruned.db
";

#[derive(Debug, Parser)]
#[command(
    name = "tiepoint",
    version,
    about = "Detector-free matching and post-mapper refinement for COLMAP",
    after_help = EXAMPLES
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Render the aerial-ground scene, reconstruct it with COLMAP SIFT and with
    /// tiepoint, and compare both against the ground truth.
    #[command(name = "demo")]
    Demo(demo::DemoArgs),
    /// Metrics against ground truth (pair pose AUC, model accuracy, cloud distance).
    #[command(name = "eval")]
    Eval(eval::EvalArgs),
    /// Detector-free matches of an image folder into a COLMAP database.
    #[command(name = "match")]
    Match(match_cmd::MatchCommand),
    /// Write the database from the stores of a sharded match (tiepoint match --shard).
    #[command(name = "merge_shards")]
    MergeShards(match_cmd::MergeShardsArgs),
    #[command(name = "model_convert")]
    ModelConvert(model_convert::ModelConvertArgs),
    #[command(name = "model_stats")]
    ModelStats(model_stats::ModelStatsArgs),
    /// Bundle adjustment, observation filtering and track repair in rounds (1.5, 1.0 px).
    #[command(name = "refine")]
    Refine(refine::RefineArgs),
    /// Copy a COLMAP database without the verified pairs a model contradicts.
    #[command(name = "prune_pairs")]
    PrunePairs(prune_pairs::PruneArgs),
    #[command(name = "synth")]
    Synth(synth::SynthArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<Outcome> {
    match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Match(args) => match_cmd::run(args),
        Command::MergeShards(args) => match_cmd::run_merge(args),
        Command::ModelConvert(args) => model_convert::run(args),
        Command::ModelStats(args) => model_stats::run(args),
        Command::Refine(args) => refine::run(args),
        Command::PrunePairs(args) => prune_pairs::run(args),
        Command::Synth(args) => synth::run(args),
    }
}

/// The binary's entry point: parse, run, map the outcome to the exit codes of the module docs.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            let code = if err.use_stderr() { 2 } else { 0 };
            let _ = err.print();
            return ExitCode::from(code);
        }
    };
    match run(cli) {
        Ok(Outcome::Done) => ExitCode::SUCCESS,
        Ok(Outcome::Partial) => ExitCode::from(1),
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
