//! The checks of a refinement's inputs against each other, before any work: every
//! image of the model must exist in the database under the same name, with as many
//! keypoints as the model has 2D points for it and the model's observed 2D points at
//! the database's keypoint positions (0.01 px, the keypoints being float32), and must
//! be a file in the image folder. A model of another dataset fails these checks.
//! Track refinement also needs every image to decode at its camera's size.
//! The database's id of an image may differ from the model's: images are matched by
//! name, and the keypoints read are returned under the model's ids.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::colmap::database::{Database, DatabaseError, Keypoints};
use crate::colmap::Reconstruction;

/// What the checks found wrong; each variant names the files and images.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("image folder {} does not exist", path.display())]
    NoImageFolder { path: PathBuf },
    #[error("{what}")]
    Database {
        what: String,
        #[source]
        source: DatabaseError,
    },
    #[error("{count} of the model's {total} images are not in the database {}: {names} (is the model of another dataset?)", database.display())]
    NotInDatabase {
        count: usize,
        total: usize,
        database: PathBuf,
        names: String,
    },
    #[error("{count} images of the model do not match the keypoints of the database {}: {names} (is the model of another dataset?)", database.display())]
    OtherKeypoints {
        count: usize,
        database: PathBuf,
        names: String,
    },
    #[error("{count} of the model's {total} images are not in the image folder {}: {names}", folder.display())]
    NotInFolder {
        count: usize,
        total: usize,
        folder: PathBuf,
        names: String,
    },
    #[error("image '{name}': camera {camera_id} is not in the model")]
    MissingCamera { name: String, camera_id: u32 },
    #[error("reading the size of image {}", path.display())]
    ImageSize {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{count} images in {} are not at their camera's size: {names} (images of another dataset, or resized?)", folder.display())]
    WrongSizes {
        count: usize,
        folder: PathBuf,
        names: String,
    },
}

/// The first few of `names`, comma separated, and how many more there are.
fn list(names: &[String]) -> String {
    const SHOWN: usize = 5;
    let mut s = names
        .iter()
        .take(SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > SHOWN {
        s.push_str(&format!(" and {} more", names.len() - SHOWN));
    }
    s
}

/// Checks the model against the database and the image folder (module docs), and
/// returns the database's keypoints of the model's images, by the model's image id.
pub fn check_inputs(
    rec: &Reconstruction,
    db: &Database,
    image_path: &Path,
) -> Result<BTreeMap<u32, Keypoints>, InputError> {
    if !image_path.is_dir() {
        return Err(InputError::NoImageFolder {
            path: image_path.to_path_buf(),
        });
    }
    let mut not_in_db = Vec::new();
    let mut other_keypoints = Vec::new();
    let mut not_in_folder = Vec::new();
    let mut read = BTreeMap::new();
    for image in rec.images.values() {
        if !image_path.join(&image.name).is_file() {
            not_in_folder.push(image.name.clone());
        }
        let Some(record) =
            db.image_by_name(&image.name)
                .map_err(|source| InputError::Database {
                    what: format!("reading image '{}' from the database", image.name),
                    source,
                })?
        else {
            not_in_db.push(image.name.clone());
            continue;
        };
        let keypoints = db
            .keypoints(record.image_id)
            .map_err(|source| InputError::Database {
                what: format!("reading the keypoints of image '{}'", image.name),
                source,
            })?;
        let rows = keypoints.as_ref().map_or(0, |k| k.rows());
        if rows != image.points2d.len() {
            other_keypoints.push(format!(
                "{} ({} 2D points in the model, {rows} keypoints in the database)",
                image.name,
                image.points2d.len()
            ));
            continue;
        }
        let Some(keypoints) = keypoints else { continue };
        let moved = image.points2d.iter().enumerate().find(|(i, p)| {
            p.point3d_id.is_some()
                && keypoints.xy(*i).is_none_or(|xy| {
                    (xy[0] as f64 - p.xy[0]).abs() > 0.01 || (xy[1] as f64 - p.xy[1]).abs() > 0.01
                })
        });
        if let Some((i, p)) = moved {
            other_keypoints.push(format!(
                "{} (2D point {i} at ({:.3}, {:.3}) is not the database's keypoint)",
                image.name, p.xy[0], p.xy[1]
            ));
        }
        read.insert(image.image_id, keypoints);
    }
    if !not_in_db.is_empty() {
        return Err(InputError::NotInDatabase {
            count: not_in_db.len(),
            total: rec.images.len(),
            database: db.path().to_path_buf(),
            names: list(&not_in_db),
        });
    }
    if !other_keypoints.is_empty() {
        return Err(InputError::OtherKeypoints {
            count: other_keypoints.len(),
            database: db.path().to_path_buf(),
            names: list(&other_keypoints),
        });
    }
    if !not_in_folder.is_empty() {
        return Err(InputError::NotInFolder {
            count: not_in_folder.len(),
            total: rec.images.len(),
            folder: image_path.to_path_buf(),
            names: list(&not_in_folder),
        });
    }
    Ok(read)
}

/// Track refinement reads the images: each must decode at its camera's size (images
/// of another dataset, or resized ones, fail here before any work).
pub fn check_image_sizes(rec: &Reconstruction, image_path: &Path) -> Result<(), InputError> {
    let mut wrong = Vec::new();
    for image in rec.images.values() {
        let path = image_path.join(&image.name);
        let camera =
            rec.cameras
                .get(&image.camera_id)
                .ok_or_else(|| InputError::MissingCamera {
                    name: image.name.clone(),
                    camera_id: image.camera_id,
                })?;
        let (w, h) = match image::image_dimensions(&path) {
            Ok(size) => size,
            Err(source) => return Err(InputError::ImageSize { path, source }),
        };
        if w as u64 != camera.width || h as u64 != camera.height {
            wrong.push(format!(
                "{} ({w}x{h}, camera {}x{})",
                image.name, camera.width, camera.height
            ));
        }
    }
    if !wrong.is_empty() {
        return Err(InputError::WrongSizes {
            count: wrong.len(),
            folder: image_path.to_path_buf(),
            names: list(&wrong),
        });
    }
    Ok(())
}

/// Whether `a` and `b` are the same existing file or folder.
pub fn same_path(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}
