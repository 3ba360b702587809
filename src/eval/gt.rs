//! Ground-truth cameras: Strecha `.camera` folders, Middlebury `_par.txt` files and
//! COLMAP models, all brought to one form — per image name, the `cam_from_world` pose
//! and the intrinsics in COLMAP's pixel convention (first pixel centre at (0.5, 0.5)).
//!
//! Decided and assumed:
//! - Strecha (`<image name>.camera`, 9 lines of 26 numbers: K, three distortion terms,
//!   R camera-to-world, C, width height): `K` has pixel centres at integer coordinates,
//!   so the principal point becomes `(cx + 0.5, cy + 0.5)`; `R_cam_from_world = R^T`,
//!   `t = -R^T C`. Non-zero distortion terms are refused (the benchmark's images are
//!   undistorted; a model for them is not documented).
//! - Middlebury `_par.txt` (a count, then `name k11..k33 r11..r33 t1 t2 t3` per line,
//!   `x ~ K (R X + t)`): also assumed to have pixel centres at integer coordinates
//!   (+0.5 on the principal point); image size unknown.
//! - COLMAP model: the cameras are used as they are (already in COLMAP's convention);
//!   any model COLMAP 3.8 knows (ids 0–10): normalisation goes through the model's
//!   `cam_from_img` (distortion removed); `calibration` holds its focal lengths and
//!   principal point.
//! - Rotations read from text are checked to be orthonormal within 1e-3, then
//!   projected onto the nearest rotation.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::colmap::{CameraModel, Reconstruction};
use crate::geometry::Rigid3;

#[derive(Debug, thiserror::Error)]
pub enum GtError {
    #[error("cannot read ground truth {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("ground truth {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("ground truth {path}: no cameras found (expected a folder of <image>.camera files, a Middlebury *_par.txt, or a COLMAP model)")]
    Empty { path: PathBuf },
    #[error("ground truth {path}: image {name} appears twice")]
    DuplicateName { path: PathBuf, name: String },
    #[error("ground truth {path}: reading it as a COLMAP model")]
    Model {
        path: PathBuf,
        #[source]
        source: crate::colmap::model::ModelError,
    },
    #[error("ground truth {path}: image {name}: {message}")]
    BadCamera {
        path: PathBuf,
        name: String,
        message: String,
    },
}

/// Which reader produced the ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GtFormat {
    Strecha,
    Middlebury,
    Colmap,
}

/// One ground-truth camera.
#[derive(Debug, Clone, PartialEq)]
pub struct GtCamera {
    pub name: String,
    pub cam_from_world: Rigid3,
    /// Calibration in COLMAP's pixel convention (first pixel centre at (0.5, 0.5)).
    pub calibration: Matrix3<f64>,
    /// Image size in pixels, when the source gives it.
    pub size: Option<[u64; 2]>,
    /// A COLMAP camera (model, parameters) whose `cam_from_img` normalises pixels
    /// (distortion removed); `None`: normalisation is `calibration^-1 x`.
    pub colmap_camera: Option<(CameraModel, Vec<f64>)>,
}

impl GtCamera {
    /// Normalised camera-plane coordinates `K^-1 x` of a pixel in COLMAP's convention.
    pub fn normalize(&self, pixel: &Vector2<f64>) -> Option<Vector2<f64>> {
        if let Some((model, params)) = &self.colmap_camera {
            let [x, y] = model.cam_from_img(params, [pixel.x, pixel.y]).ok()?;
            return (x.is_finite() && y.is_finite()).then(|| Vector2::new(x, y));
        }
        let h = self.calibration.try_inverse()? * Vector3::new(pixel.x, pixel.y, 1.0);
        (h.z != 0.0).then(|| Vector2::new(h.x / h.z, h.y / h.z))
    }

    /// Mean of the two focal lengths (`K[0,0]`, `K[1,1]`), pixels.
    pub fn mean_focal(&self) -> f64 {
        0.5 * (self.calibration[(0, 0)] + self.calibration[(1, 1)])
    }

    pub fn center_in_world(&self) -> Vector3<f64> {
        self.cam_from_world.camera_center_in_world()
    }
}

/// Ground-truth cameras keyed by image name.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    pub format: GtFormat,
    pub cameras: BTreeMap<String, GtCamera>,
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> GtError + '_ {
    move |source| GtError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn parse_numbers(path: &Path, text: &str) -> Result<Vec<f64>, GtError> {
    text.split_whitespace()
        .map(|token| {
            token
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| GtError::Parse {
                    path: path.to_path_buf(),
                    message: format!("'{token}' is not a finite number"),
                })
        })
        .collect()
}

/// Checks that `r` is a rotation within 1e-3 and returns the nearest rotation.
fn checked_rotation(path: &Path, name: &str, r: &Matrix3<f64>) -> Result<Matrix3<f64>, GtError> {
    let deviation = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if deviation > 1e-3 || (det - 1.0).abs() > 1e-3 {
        return Err(GtError::BadCamera {
            path: path.to_path_buf(),
            name: name.to_string(),
            message: format!(
                "rotation is not orthonormal (|R^T R - I| = {deviation:.2e}, det = {det:.6})"
            ),
        });
    }
    Ok(nalgebra::Rotation3::from_matrix(r).into_inner())
}

/// `K` with pixel centres at integer coordinates → COLMAP's convention (+0.5).
fn calibration_integer_centres_to_colmap(k: &Matrix3<f64>) -> Matrix3<f64> {
    let mut out = *k;
    // x_colmap = x_int + 0.5: add 0.5 * K[2,*] to the first two rows (K[2,*] = 0 0 1).
    for r in 0..2 {
        for c in 0..3 {
            out[(r, c)] += 0.5 * k[(2, c)];
        }
    }
    out
}

fn check_calibration(path: &Path, name: &str, k: &Matrix3<f64>) -> Result<(), GtError> {
    let ok = k[(0, 0)] > 0.0
        && k[(1, 1)] > 0.0
        && k[(1, 0)] == 0.0
        && k[(2, 0)] == 0.0
        && k[(2, 1)] == 0.0
        && k[(2, 2)] == 1.0;
    if ok {
        Ok(())
    } else {
        Err(GtError::BadCamera {
            path: path.to_path_buf(),
            name: name.to_string(),
            message: format!("calibration is not an upper-triangular K with positive focals and K[2,2] = 1: {k:?}"),
        })
    }
}

/// Parses one Strecha `.camera` file (see the module docs) for image `name`.
pub fn parse_strecha_camera(path: &Path, name: &str, text: &str) -> Result<GtCamera, GtError> {
    let v = parse_numbers(path, text)?;
    if v.len() != 26 {
        return Err(GtError::Parse {
            path: path.to_path_buf(),
            message: format!("a Strecha .camera file has 26 numbers, found {}", v.len()),
        });
    }
    let k = Matrix3::from_row_slice(&v[0..9]);
    check_calibration(path, name, &k)?;
    if v[9..12].iter().any(|d| *d != 0.0) {
        return Err(GtError::BadCamera {
            path: path.to_path_buf(),
            name: name.to_string(),
            message: format!(
                "non-zero distortion terms {:?} are not supported",
                &v[9..12]
            ),
        });
    }
    let world_from_cam = checked_rotation(path, name, &Matrix3::from_row_slice(&v[12..21]))?;
    let center = Vector3::new(v[21], v[22], v[23]);
    let (w, h) = (v[24], v[25]);
    if !(w >= 1.0 && h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0) {
        return Err(GtError::Parse {
            path: path.to_path_buf(),
            message: format!("image size {w} x {h} is not two positive integers"),
        });
    }
    let rotation = world_from_cam.transpose();
    Ok(GtCamera {
        name: name.to_string(),
        cam_from_world: Rigid3::from_rotation_matrix(&rotation, -(rotation * center)),
        calibration: calibration_integer_centres_to_colmap(&k),
        size: Some([w as u64, h as u64]),
        colmap_camera: None,
    })
}

/// Reads a folder of Strecha `<image name>.camera` files.
pub fn read_strecha_folder(folder: &Path) -> Result<GroundTruth, GtError> {
    let mut cameras = BTreeMap::new();
    let mut entries: Vec<PathBuf> = std::fs::read_dir(folder)
        .map_err(io_error(folder))?
        .map(|e| e.map(|e| e.path()).map_err(io_error(folder)))
        .collect::<Result<_, _>>()?;
    entries.sort();
    for path in entries {
        let Some(file_name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some(name) = file_name.strip_suffix(".camera") else {
            continue;
        };
        let text = std::fs::read_to_string(&path).map_err(io_error(&path))?;
        let camera = parse_strecha_camera(&path, name, &text)?;
        cameras.insert(name.to_string(), camera);
    }
    if cameras.is_empty() {
        return Err(GtError::Empty {
            path: folder.to_path_buf(),
        });
    }
    Ok(GroundTruth {
        format: GtFormat::Strecha,
        cameras,
    })
}

/// Parses a Middlebury `_par.txt` (see the module docs).
pub fn parse_middlebury(path: &Path, text: &str) -> Result<GroundTruth, GtError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let parse_error = |line: usize, message: String| GtError::Parse {
        path: path.to_path_buf(),
        message: format!("line {}: {message}", line + 1),
    };
    let (first_line, first) = lines.next().ok_or_else(|| GtError::Empty {
        path: path.to_path_buf(),
    })?;
    let count: usize = first.trim().parse().map_err(|_| {
        parse_error(
            first_line,
            format!("expected the image count, found '{}'", first.trim()),
        )
    })?;
    let mut cameras = BTreeMap::new();
    for (line, text) in lines {
        let tokens: Vec<&str> = text.split_whitespace().collect();
        if tokens.len() != 22 {
            return Err(parse_error(
                line,
                format!(
                    "expected 'name' and 21 numbers, found {} fields",
                    tokens.len()
                ),
            ));
        }
        let name = tokens[0].to_string();
        let v = parse_numbers(path, &tokens[1..].join(" "))?;
        let k = Matrix3::from_row_slice(&v[0..9]);
        check_calibration(path, &name, &k)?;
        let rotation = checked_rotation(path, &name, &Matrix3::from_row_slice(&v[9..18]))?;
        let camera = GtCamera {
            name: name.clone(),
            cam_from_world: Rigid3::from_rotation_matrix(
                &rotation,
                Vector3::new(v[18], v[19], v[20]),
            ),
            calibration: calibration_integer_centres_to_colmap(&k),
            size: None,
            colmap_camera: None,
        };
        if cameras.insert(name.clone(), camera).is_some() {
            return Err(GtError::DuplicateName {
                path: path.to_path_buf(),
                name,
            });
        }
    }
    if cameras.len() != count {
        return Err(GtError::Parse {
            path: path.to_path_buf(),
            message: format!("header says {count} images, found {}", cameras.len()),
        });
    }
    if cameras.is_empty() {
        return Err(GtError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(GroundTruth {
        format: GtFormat::Middlebury,
        cameras,
    })
}

/// Ground truth from a COLMAP model: every registered image, with its camera's
/// calibration (models without distortion only, see the module docs).
pub fn from_reconstruction(path: &Path, model: &Reconstruction) -> Result<GroundTruth, GtError> {
    let mut cameras = BTreeMap::new();
    for image in model.images.values() {
        let bad = |message: String| GtError::BadCamera {
            path: path.to_path_buf(),
            name: image.name.clone(),
            message,
        };
        let camera = model
            .cameras
            .get(&image.camera_id)
            .ok_or_else(|| bad(format!("camera {} is not in the model", image.camera_id)))?;
        let p = &camera.params;
        if p.len() != camera.model.num_params() {
            return Err(bad(format!(
                "camera {} ({}) has {} parameters, expected {}",
                camera.camera_id,
                camera.model.name(),
                p.len(),
                camera.model.num_params()
            )));
        }
        if !camera.model.known_to_colmap_3_8() {
            return Err(bad(format!(
                "camera {} has model {}, which COLMAP 3.8 cannot project",
                camera.camera_id,
                camera.model.name()
            )));
        }
        let index_error = |e: crate::colmap::camera_models::CameraModelError| bad(e.to_string());
        let focal = camera.model.focal_length_idxs().map_err(index_error)?;
        let principal = camera.model.principal_point_idxs().map_err(index_error)?;
        let fx = p[focal[0]];
        let fy = p[*focal.last().unwrap_or(&focal[0])];
        let (cx, cy) = (p[principal[0]], p[principal[1]]);
        let k = Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0);
        check_calibration(path, &image.name, &k)?;
        let gt = GtCamera {
            name: image.name.clone(),
            cam_from_world: image.cam_from_world(),
            calibration: k,
            size: Some([camera.width, camera.height]),
            colmap_camera: Some((camera.model, camera.params.clone())),
        };
        if cameras.insert(image.name.clone(), gt).is_some() {
            return Err(GtError::DuplicateName {
                path: path.to_path_buf(),
                name: image.name.clone(),
            });
        }
    }
    if cameras.is_empty() {
        return Err(GtError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(GroundTruth {
        format: GtFormat::Colmap,
        cameras,
    })
}

/// How a ground-truth path looks, before reading it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GtLayout {
    /// A folder holding `*.camera` files.
    StrechaFolder,
    /// A Middlebury parameter file.
    MiddleburyFile,
    /// A folder holding `cameras`/`images` `.bin` or `.txt`.
    ColmapModel,
}

/// Detects the layout of a ground-truth path.
pub fn detect_layout(path: &Path) -> Result<GtLayout, GtError> {
    let meta = std::fs::metadata(path).map_err(io_error(path))?;
    if meta.is_file() {
        return Ok(GtLayout::MiddleburyFile);
    }
    let has = |name: &str| path.join(name).is_file();
    if (has("cameras.bin") && has("images.bin")) || (has("cameras.txt") && has("images.txt")) {
        return Ok(GtLayout::ColmapModel);
    }
    let any_camera = std::fs::read_dir(path)
        .map_err(io_error(path))?
        .filter_map(|e| e.ok())
        .any(|e| e.file_name().to_string_lossy().ends_with(".camera"));
    if any_camera {
        Ok(GtLayout::StrechaFolder)
    } else {
        Err(GtError::Empty {
            path: path.to_path_buf(),
        })
    }
}

/// Reads a Middlebury `_par.txt` file.
pub fn read_middlebury_file(path: &Path) -> Result<GroundTruth, GtError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    parse_middlebury(path, &text)
}

/// Reads ground truth of any supported layout (detected by [`detect_layout`]).
pub fn read_ground_truth(path: &Path) -> Result<GroundTruth, GtError> {
    match detect_layout(path)? {
        GtLayout::StrechaFolder => read_strecha_folder(path),
        GtLayout::MiddleburyFile => read_middlebury_file(path),
        GtLayout::ColmapModel => {
            let model =
                crate::colmap::model::read_model(path).map_err(|source| GtError::Model {
                    path: path.to_path_buf(),
                    source,
                })?;
            from_reconstruction(path, &model)
        }
    }
}
