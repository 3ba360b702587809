//! COLMAP sparse models on disk: `cameras`, `images`, `points3D` as `.bin` (COLMAP 3.8's
//! little-endian layout) or `.txt` (COLMAP's text layout), plus a PLY point cloud
//! writer and reader.
//!
//! Decisions:
//! - The format is detected as COLMAP does: binary when `cameras.bin`, `images.bin`
//!   and `points3D.bin` all exist, else text when the three `.txt` files exist; a
//!   folder with neither set is an error naming the missing files.
//! - Newer COLMAP versions write `rigs` and `frames` files beside the model. They are
//!   read byte for byte into [`Reconstruction::extra_files`] (`rigs.bin`, `frames.bin`,
//!   `rigs.txt`, `frames.txt`, whichever exist) and written back under the same names,
//!   whatever the output format: tiepoint does not interpret them.
//! - Output is deterministic: ids ascend (the maps are sorted), text doubles are printed
//!   in Rust's shortest round-trip form, so reading a text model back gives the very
//!   same doubles.
//! - Reading never trusts a count from a file: a count that the remaining bytes cannot
//!   hold is an error before anything is allocated. Trailing bytes, duplicate ids and
//!   unknown camera models are errors too; every error names the file.
//! - Writing goes to a temporary folder beside the destination, renamed into place
//!   ([`crate::util::fs`]); an existing non-empty destination is refused unless the
//!   caller asks to overwrite, and even then only when it holds nothing but model files.
//! - Reading is tolerant of cross-references (a track naming a missing image is read
//!   as is); writing checks the ones COLMAP needs ([`check_references`]) and refuses a
//!   model that COLMAP could not load.
use std::path::{Path, PathBuf};

use super::Reconstruction;
use crate::util::fs::{write_dir_atomically, FsError};

pub mod binary;
pub mod ply;
pub mod text;

/// The two layouts of a sparse model. The variant docs are the CLI's help
/// (`--output_type BIN|TXT`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelFormat {
    /// cameras.bin, images.bin, points3D.bin (COLMAP 3.8 binary).
    #[value(name = "BIN", alias = "bin")]
    Binary,
    /// cameras.txt, images.txt, points3D.txt (COLMAP text).
    #[value(name = "TXT", alias = "txt")]
    Text,
}

impl ModelFormat {
    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            ModelFormat::Binary => "bin",
            ModelFormat::Text => "txt",
        }
    }

    /// The three model file names of this format.
    pub fn file_names(self) -> [String; 3] {
        let ext = self.extension();
        [
            format!("cameras.{ext}"),
            format!("images.{ext}"),
            format!("points3D.{ext}"),
        ]
    }
}

/// Files of newer COLMAP versions that are kept byte for byte.
pub const EXTRA_FILE_NAMES: [&str; 4] = ["rigs.bin", "frames.bin", "rigs.txt", "frames.txt"];

/// Names a destination folder may hold for `overwrite` to replace it.
pub const REPLACEABLE_FILE_NAMES: [&str; 11] = [
    "cameras.bin",
    "images.bin",
    "points3D.bin",
    "cameras.txt",
    "images.txt",
    "points3D.txt",
    "rigs.bin",
    "frames.bin",
    "rigs.txt",
    "frames.txt",
    "points3D.ply",
];

/// What can go wrong reading or writing a model; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: cannot write: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "{}: not a COLMAP sparse model: missing {missing} (a model needs cameras, images \
         and points3D, all .bin or all .txt)",
        dir.display()
    )]
    MissingFiles { dir: PathBuf, missing: String },
    #[error("{}: truncated: {what} needs {needed} bytes at offset {offset}, only {available} left", path.display())]
    Truncated {
        path: PathBuf,
        what: String,
        offset: usize,
        needed: usize,
        available: usize,
    },
    #[error(
        "{}: truncated or corrupt: {what} count {count} at offset {offset} is impossible, \
         the {available} bytes left hold at most {max}",
        path.display()
    )]
    ImpossibleCount {
        path: PathBuf,
        what: String,
        count: u64,
        offset: usize,
        available: usize,
        max: usize,
    },
    #[error("{}: camera {camera_id}: unknown camera model {model}", path.display())]
    UnknownCameraModel {
        path: PathBuf,
        camera_id: u32,
        model: String,
    },
    #[error("{}: line {line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error(transparent)]
    Fs(#[from] FsError),
}

/// Which format the model in `dir` has, detected as COLMAP 3.8 does.
pub fn detect_format(dir: &Path) -> Result<ModelFormat, ModelError> {
    let has_all = |format: ModelFormat| format.file_names().iter().all(|n| dir.join(n).is_file());
    if has_all(ModelFormat::Binary) {
        return Ok(ModelFormat::Binary);
    }
    if has_all(ModelFormat::Text) {
        return Ok(ModelFormat::Text);
    }
    // Name what is missing from the set the folder seems to hold (binary by default).
    let any_txt = ModelFormat::Text
        .file_names()
        .iter()
        .any(|n| dir.join(n).is_file());
    let any_bin = ModelFormat::Binary
        .file_names()
        .iter()
        .any(|n| dir.join(n).is_file());
    let format = if any_txt && !any_bin {
        ModelFormat::Text
    } else {
        ModelFormat::Binary
    };
    let missing: Vec<String> = format
        .file_names()
        .into_iter()
        .filter(|n| !dir.join(n).is_file())
        .collect();
    let missing = if dir.is_dir() {
        missing.join(", ")
    } else {
        "the folder itself".to_string()
    };
    Err(ModelError::MissingFiles {
        dir: dir.to_path_buf(),
        missing,
    })
}

/// Reads the model in `dir`, format auto-detected.
pub fn read_model(dir: &Path) -> Result<Reconstruction, ModelError> {
    let format = detect_format(dir)?;
    read_model_as(dir, format)
}

/// Reads the model in `dir` in the given format, with any extra files.
pub fn read_model_as(dir: &Path, format: ModelFormat) -> Result<Reconstruction, ModelError> {
    let mut rec = match format {
        ModelFormat::Binary => binary::read_binary(dir)?,
        ModelFormat::Text => text::read_text(dir)?,
    };
    for name in EXTRA_FILE_NAMES {
        let path = dir.join(name);
        if path.is_file() {
            let bytes = read_file(&path)?;
            rec.extra_files.insert(name.to_string(), bytes);
        }
    }
    Ok(rec)
}

/// Writes the model's files (and its extra files) into an existing folder `dir`,
/// replacing files of the same names. Prefer [`write_model`], which is atomic.
pub fn write_model_files(
    rec: &Reconstruction,
    dir: &Path,
    format: ModelFormat,
) -> Result<(), ModelError> {
    match format {
        ModelFormat::Binary => binary::write_binary(rec, dir)?,
        ModelFormat::Text => text::write_text(rec, dir)?,
    }
    for (name, bytes) in &rec.extra_files {
        check_plain_file_name(dir, name)?;
        let path = dir.join(name);
        std::fs::write(&path, bytes).map_err(|source| ModelError::Write { path, source })?;
    }
    Ok(())
}

/// Writes the model to the folder `dir` atomically: into a temporary folder beside it,
/// renamed into place. An existing non-empty `dir` is refused unless `overwrite`, and
/// with `overwrite` only when it holds nothing but model files.
pub fn write_model(
    rec: &Reconstruction,
    dir: &Path,
    format: ModelFormat,
    overwrite: bool,
) -> Result<(), ModelError> {
    check_references(rec, dir)?;
    let replaceable = replaceable_names(rec);
    let names: Vec<&str> = replaceable.iter().map(String::as_str).collect();
    write_dir_atomically(dir, overwrite, &names, |tmp| {
        write_model_files(rec, tmp, format)
    })
}

/// Checks the cross-references COLMAP relies on when it loads a model: every image's
/// camera exists, and every track element names an existing image and one of its 2D
/// points. A model failing this would make COLMAP abort, so it is not written.
pub fn check_references(rec: &Reconstruction, dir: &Path) -> Result<(), ModelError> {
    let invalid = |message: String| ModelError::Invalid {
        path: dir.to_path_buf(),
        message: format!("refusing to write an inconsistent model: {message}"),
    };
    for im in rec.images.values() {
        if !rec.cameras.contains_key(&im.camera_id) {
            return Err(invalid(format!(
                "image {} ({}) uses camera {}, which is not in the model",
                im.image_id, im.name, im.camera_id
            )));
        }
    }
    for p in rec.points3d.values() {
        for el in &p.track {
            let Some(im) = rec.images.get(&el.image_id) else {
                return Err(invalid(format!(
                    "3D point {} is observed by image {}, which is not in the model",
                    p.point3d_id, el.image_id
                )));
            };
            if el.point2d_idx as usize >= im.points2d.len() {
                return Err(invalid(format!(
                    "3D point {} is observed by 2D point {} of image {}, which has {}",
                    p.point3d_id,
                    el.point2d_idx,
                    el.image_id,
                    im.points2d.len()
                )));
            }
        }
    }
    Ok(())
}

fn replaceable_names(rec: &Reconstruction) -> Vec<String> {
    let mut names: Vec<String> = REPLACEABLE_FILE_NAMES
        .iter()
        .map(|s| s.to_string())
        .collect();
    names.extend(rec.extra_files.keys().cloned());
    names
}

/// Extra file names come from a folder listing or from callers: keep them plain.
fn check_plain_file_name(dir: &Path, name: &str) -> Result<(), ModelError> {
    let plain = !name.is_empty()
        && name != "."
        && name != ".."
        && !name.contains('/')
        && !name.contains('\\');
    if plain {
        Ok(())
    } else {
        Err(ModelError::Invalid {
            path: dir.to_path_buf(),
            message: format!("extra file name {name:?} is not a plain file name"),
        })
    }
}

pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>, ModelError> {
    std::fs::read(path).map_err(|source| ModelError::Read {
        path: path.to_path_buf(),
        source,
    })
}
