//! `tiepoint model_convert`: COLMAP sparse model (`.bin` or `.txt`, detected) to
//! BIN, TXT or a PLY point cloud, written atomically.
use std::path::PathBuf;

use anyhow::Context;

use super::Outcome;
use crate::colmap::model::ply::{write_ply, PlyPrecision, PointCloud};
use crate::colmap::model::{read_model, write_model, ModelFormat};
use crate::util::fs::write_dir_atomically;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputType {
    /// cameras.bin, images.bin, points3D.bin (COLMAP 3.8 binary).
    #[value(name = "BIN", alias = "bin")]
    Bin,
    /// cameras.txt, images.txt, points3D.txt (COLMAP text).
    #[value(name = "TXT", alias = "txt")]
    Txt,
    /// 3D points with colour as binary little-endian PLY.
    #[value(name = "PLY", alias = "ply")]
    Ply,
}

/// Convert a COLMAP sparse model between BIN and TXT, or export its points as PLY.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
The input format is detected (all three .bin files, else all three .txt files).
rigs/frames files of newer COLMAP versions are copied through unchanged.
Output is written to a temporary folder (or file) beside --output_path and renamed into
place; an existing non-empty output is refused unless --overwrite, and a folder is only
overwritten when it holds nothing but model files.
For PLY, --output_path ending in .ply names the file; otherwise it is a folder that
receives points3D.ply.
Exit codes: 0 done; 2 failed (nothing written).")]
pub struct ModelConvertArgs {
    /// Folder holding the input model.
    #[arg(long = "input_path", visible_alias = "input-path")]
    pub input_path: PathBuf,
    /// Output folder (or .ply file for PLY).
    #[arg(long = "output_path", visible_alias = "output-path")]
    pub output_path: PathBuf,
    /// Output format.
    #[arg(
        long = "output_type",
        visible_alias = "output-type",
        value_enum,
        ignore_case = true
    )]
    pub output_type: OutputType,
    /// Replace an existing output (a folder only if it holds nothing but model files).
    #[arg(long)]
    pub overwrite: bool,
    /// Coordinate type for PLY vertices.
    #[arg(
        long = "ply_coordinates",
        visible_alias = "ply-coordinates",
        value_enum,
        default_value = "float"
    )]
    pub ply_coordinates: PlyPrecision,
}

pub fn run(args: ModelConvertArgs) -> anyhow::Result<Outcome> {
    let rec = read_model(&args.input_path)
        .with_context(|| format!("reading the model in {}", args.input_path.display()))?;
    let out = &args.output_path;
    match args.output_type {
        OutputType::Bin | OutputType::Txt => {
            let format = if args.output_type == OutputType::Bin {
                ModelFormat::Binary
            } else {
                ModelFormat::Text
            };
            write_model(&rec, out, format, args.overwrite)
                .with_context(|| format!("writing the model to {}", out.display()))?;
        }
        OutputType::Ply => {
            let precision = args.ply_coordinates;
            let cloud = PointCloud::from_reconstruction(&rec);
            let is_file = out
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("ply"));
            if is_file {
                write_ply(out, &cloud, precision, args.overwrite)
            } else {
                write_dir_atomically(out, args.overwrite, &["points3D.ply"], |dir| {
                    write_ply(&dir.join("points3D.ply"), &cloud, precision, false)
                })
            }
            .with_context(|| format!("writing the point cloud to {}", out.display()))?;
        }
    }
    Ok(Outcome::Done)
}
