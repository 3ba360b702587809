//! The synthetic scenes written to a folder, atomically (assembled beside it, renamed
//! into place), as `tiepoint synth` and the demo write them.
//!
//! - [`write_rendered_scene`]: `images/aerial/*.png`, `images/ground/*.png`, `gt/`
//!   (the ground truth cameras, COLMAP text model, no points; COLMAP's pixel
//!   convention) and `gt_surface.ply` (the surface as a coloured point cloud).
//! - [`write_database_scene`]: the geometric scene as `database.db` (what a perfect
//!   matcher would have written: cameras, images, keypoints, matches and exact
//!   two-view geometries, no descriptors), `gt/` (the ground truth, COLMAP text model,
//!   ids as in the database) and an empty `images/` (`colmap mapper` wants an existing
//!   `--image_path`).
use std::path::{Path, PathBuf};

use super::database::SceneDatabaseSummary;
use super::database::{write_scene_database, SceneDatabaseError, SceneDatabaseOptions};
use super::render::{write_scene_files, RenderError, RenderOptions, RenderScene};
use super::scene::{Scene, SceneOptions, SyntheticError};
use crate::colmap::database::{Database, DatabaseError};
use crate::colmap::model::{write_model, ModelError, ModelFormat};
use crate::util::fs::{write_dir_atomically, FsError};

/// What can go wrong writing a synthetic scene.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("generating the synthetic scene")]
    Generate(#[source] SyntheticError),
    #[error("building the rendered scene")]
    Build(#[source] RenderError),
    #[error("writing the rendered scene to {}", path.display())]
    WriteRendered {
        path: PathBuf,
        #[source]
        source: WriteError,
    },
    #[error("writing the synthetic scene to {}", path.display())]
    WriteDatabase {
        path: PathBuf,
        #[source]
        source: WriteError,
    },
}

/// What can go wrong inside the output folder.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error(transparent)]
    Fs(#[from] FsError),
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("creating {}", path.display())]
    CreateDatabase {
        path: PathBuf,
        #[source]
        source: DatabaseError,
    },
    #[error(transparent)]
    SceneDatabase(#[from] SceneDatabaseError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("creating {}", path.display())]
    CreateFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Renders the scene of `options` into `output` (atomically); `progress` is called
/// before each image with its index, the number of images and its name. Returns the
/// scene.
pub fn write_rendered_scene(
    output: &Path,
    options: &RenderOptions,
    overwrite: bool,
    mut progress: impl FnMut(usize, usize, &str),
) -> Result<RenderScene, ExportError> {
    let scene = RenderScene::generate(options).map_err(ExportError::Build)?;
    let total = scene.cameras.len();
    write_dir_atomically(
        output,
        overwrite,
        &["images", "gt", "gt_surface.ply"],
        |tmp| -> Result<(), WriteError> {
            write_scene_files(&scene, tmp, |i, name| progress(i, total, name))?;
            Ok(())
        },
    )
    .map_err(|source| ExportError::WriteRendered {
        path: output.to_path_buf(),
        source,
    })?;
    Ok(scene)
}

/// Generates the geometric scene of `options` and writes it into `output`
/// (atomically) as a database with exact matches and its ground truth.
pub fn write_database_scene(
    output: &Path,
    options: &SceneOptions,
    db_options: &SceneDatabaseOptions,
    overwrite: bool,
) -> Result<(Scene, SceneDatabaseSummary), ExportError> {
    let scene = Scene::generate(options).map_err(ExportError::Generate)?;
    let mut summary = None;
    write_dir_atomically(
        output,
        overwrite,
        &["database.db", "gt", "images"],
        |tmp| -> Result<(), WriteError> {
            let db_path = tmp.join("database.db");
            let mut db =
                Database::create(&db_path).map_err(|source| WriteError::CreateDatabase {
                    path: db_path.clone(),
                    source,
                })?;
            summary = Some(write_scene_database(&scene, &mut db, db_options)?);
            drop(db);
            write_model(
                &scene.reconstruction,
                &tmp.join("gt"),
                ModelFormat::Text,
                false,
            )?;
            let images = tmp.join("images");
            std::fs::create_dir(&images).map_err(|source| WriteError::CreateFolder {
                path: images.clone(),
                source,
            })?;
            Ok(())
        },
    )
    .map_err(|source| ExportError::WriteDatabase {
        path: output.to_path_buf(),
        source,
    })?;
    let summary = summary.expect("the folder was written, so the database was");
    Ok((scene, summary))
}
