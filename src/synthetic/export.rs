//! The synthetic scenes written to a folder, atomically (assembled beside it, renamed
//! into place), as `tiepoint synth` and the demo write them.
//!
//! - [`write_rendered_scene`]: `images/aerial/*.png`, `images/ground/*.png`, `gt/`
//!   (the ground truth cameras, COLMAP text model, no points; COLMAP's pixel
//!   convention) and `gt_surface.ply` (the surface as a coloured point cloud).
//! - [`write_object_scene`]: the object scene ([`super::object`]) the same way, its
//!   images in `images/object/*.png` (one folder, one camera).
//! - [`write_scene`]: either rendered scene, chosen by [`SceneSpec`] ([`SceneKind`]).
//! - [`write_database_scene`]: the geometric scene as `database.db` (what a perfect
//!   matcher would have written: cameras, images, keypoints, matches and exact
//!   two-view geometries, no descriptors), `gt/` (the ground truth, COLMAP text model,
//!   ids as in the database) and an empty `images/` (`colmap mapper` wants an existing
//!   `--image_path`).
use std::path::{Path, PathBuf};

use super::database::SceneDatabaseSummary;
use super::database::{write_scene_database, SceneDatabaseError, SceneDatabaseOptions};
use super::object::{ObjectOptions, ObjectScene};
use super::render::{
    write_scene_files, CityLayout, RenderCamera, RenderError, RenderOptions, RenderScene,
    RenderedImages,
};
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
    progress: impl FnMut(usize, usize, &str),
) -> Result<RenderScene, ExportError> {
    let scene = RenderScene::generate(options).map_err(ExportError::Build)?;
    let total = scene.cameras.len();
    write_generated(output, scene, total, overwrite, progress)
}

/// Renders the object scene of `options` into `output` (atomically), as
/// [`write_rendered_scene`] does the city. Returns the scene.
pub fn write_object_scene(
    output: &Path,
    options: &ObjectOptions,
    overwrite: bool,
    progress: impl FnMut(usize, usize, &str),
) -> Result<ObjectScene, ExportError> {
    let scene = ObjectScene::generate(options).map_err(ExportError::Build)?;
    let total = scene.cameras.len();
    write_generated(output, scene, total, overwrite, progress)
}

/// Writes the `total` images, ground truth and surface of `scene` into `output`
/// (atomically), for either rendered scene.
fn write_generated<S: RenderedImages>(
    output: &Path,
    scene: S,
    total: usize,
    overwrite: bool,
    mut progress: impl FnMut(usize, usize, &str),
) -> Result<S, ExportError> {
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

/// The rendered scenes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    /// The aerial-ground city ([`super::render`]), the demo's scene.
    City,
    /// The large city: 3 x 3 buildings on a grid of streets, 80 aerial and 120
    /// street-level views ([`RenderOptions::large`], [`super::city_grid`]).
    CityLarge,
    /// The nearly symmetric temple on a ring of views ([`super::object`]).
    Object,
}

/// A rendered scene to draw: its kind with its options.
#[derive(Debug, Clone, PartialEq)]
pub enum SceneSpec {
    City(RenderOptions),
    Object(ObjectOptions),
}

impl SceneSpec {
    /// The scene of `kind` at `width x height` (the fields of view stay; see
    /// [`RenderOptions::scaled`], [`ObjectOptions::scaled`]) with `seed`.
    pub fn scaled(kind: SceneKind, width: u32, height: u32, seed: u64) -> SceneSpec {
        match kind {
            SceneKind::City => SceneSpec::City(RenderOptions {
                seed,
                ..RenderOptions::scaled(width, height)
            }),
            SceneKind::CityLarge => SceneSpec::City(RenderOptions {
                seed,
                ..RenderOptions::large(width, height)
            }),
            SceneKind::Object => SceneSpec::Object(ObjectOptions {
                seed,
                ..ObjectOptions::scaled(width, height)
            }),
        }
    }

    pub fn kind(&self) -> SceneKind {
        match self {
            SceneSpec::City(o) => city_kind(o),
            SceneSpec::Object(_) => SceneKind::Object,
        }
    }
}

/// The kind of a city by its layout.
fn city_kind(options: &RenderOptions) -> SceneKind {
    match options.layout {
        CityLayout::Cross => SceneKind::City,
        CityLayout::Grid { .. } => SceneKind::CityLarge,
    }
}

/// A rendered scene of either kind, as [`write_scene`] returns it.
#[derive(Debug, Clone, PartialEq)]
pub enum RenderedScene {
    City(RenderScene),
    Object(ObjectScene),
}

impl RenderedScene {
    pub fn kind(&self) -> SceneKind {
        match self {
            RenderedScene::City(s) => city_kind(&s.options),
            RenderedScene::Object(_) => SceneKind::Object,
        }
    }

    /// The cameras, in the order of the ground truth's image ids.
    pub fn cameras(&self) -> &[RenderCamera] {
        match self {
            RenderedScene::City(s) => &s.cameras,
            RenderedScene::Object(s) => &s.cameras,
        }
    }

    /// Image width and height (pixels).
    pub fn image_size(&self) -> (u32, u32) {
        match self {
            RenderedScene::City(s) => (s.options.width, s.options.height),
            RenderedScene::Object(s) => (s.options.width, s.options.height),
        }
    }
}

/// Renders the scene `spec` describes into `output` (atomically): `images/`, `gt/`
/// and `gt_surface.ply`, as [`write_rendered_scene`] and [`write_object_scene`].
pub fn write_scene(
    output: &Path,
    spec: &SceneSpec,
    overwrite: bool,
    progress: impl FnMut(usize, usize, &str),
) -> Result<RenderedScene, ExportError> {
    Ok(match spec {
        SceneSpec::City(o) => {
            RenderedScene::City(write_rendered_scene(output, o, overwrite, progress)?)
        }
        SceneSpec::Object(o) => {
            RenderedScene::Object(write_object_scene(output, o, overwrite, progress)?)
        }
    })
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
