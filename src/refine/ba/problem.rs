//! A bundle-adjustment problem built from a [`Reconstruction`]: parameter blocks,
//! observations, what is held constant (the gauge), and writing the result back.
//!
//! Decisions:
//! - Parameters: per image the pose `cam_from_world` (rotation as a unit quaternion
//!   updated by a left angle-axis increment, translation), per 3D point its position
//!   in world, per camera its intrinsics only when asked for (focal length(s) and
//!   distortion, the principal point only with `refine_principal_point`; COLMAP's
//!   `bundle_adjuster` defaults are the same).
//! - Observations: every track element of every 3D point with at least two track
//!   elements. Points observed once are left out (they cannot be triangulated) and
//!   stay where they are; images without any observation keep their pose.
//! - Gauge (7 degrees of freedom: rotation, translation, scale), fixed as COLMAP
//!   fixes it: the pose of one image is held constant (the registered image with the
//!   smallest id among those with observations), and the scale by one coordinate of
//!   a second image's translation: the image sharing the most 3D points with the
//!   first, and the coordinate of `t` along which a change of scale about the first
//!   camera moves it most (the largest component of `R2 (C2 - C1)`; COLMAP always
//!   takes x). With intrinsics held constant this removes all 7 freedoms.
//!   [`Gauge::None`] fixes nothing (LM's damping keeps the system solvable; for
//!   tests).
use std::collections::BTreeMap;
use std::ops::Range;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::colmap::camera_models::{CameraModel, CameraModelError};
use crate::colmap::Reconstruction;

use super::{BaError, BaOptions};

/// How the gauge freedom is removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gauge {
    /// One pose constant, one translation coordinate of a second image constant
    /// (see the module docs).
    FirstPoseAndScale,
    /// Nothing fixed.
    None,
}

/// Which parameters of an image's pose move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseFreedom {
    /// The whole pose is constant.
    Fixed,
    /// Everything moves.
    Free,
    /// Everything moves but translation coordinate `0..3`.
    FixedTranslationCoordinate(usize),
}

/// Which image and coordinate hold the gauge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GaugeFix {
    /// Image whose pose is constant.
    pub fixed_pose_image_id: u32,
    /// Image and coordinate (0, 1, 2 of `tvec`) that fix the scale, if a second image
    /// shares points with the first.
    pub scale_image_id: Option<(u32, usize)>,
}

/// An image of the problem.
#[derive(Debug, Clone)]
pub struct ImageBlock {
    pub image_id: u32,
    /// Index into [`BaProblem::cameras`].
    pub camera: usize,
    pub freedom: PoseFreedom,
}

/// A camera of the problem.
#[derive(Debug, Clone)]
pub struct CameraBlock {
    pub camera_id: u32,
    pub model: CameraModel,
    /// Indices of the parameters that move (empty: intrinsics constant).
    pub refined_params: Vec<usize>,
}

/// One observation: image (index into [`BaProblem::images`]), point (index into
/// [`BaProblem::points`]) and the measured pixel (COLMAP convention).
#[derive(Debug, Clone, Copy)]
pub struct Observation {
    pub image: usize,
    pub point: usize,
    pub observed: [f64; 2],
}

/// The values being optimised.
#[derive(Debug, Clone)]
pub struct BaState {
    /// `cam_from_world` rotation per image.
    pub rotations: Vec<UnitQuaternion<f64>>,
    /// `cam_from_world` translation per image.
    pub translations: Vec<Vector3<f64>>,
    /// Parameters per camera.
    pub camera_params: Vec<Vec<f64>>,
    /// `point_in_world` per point.
    pub points: Vec<Vector3<f64>>,
}

/// The structure of the problem plus its current state.
#[derive(Debug, Clone)]
pub struct BaProblem {
    pub images: Vec<ImageBlock>,
    pub cameras: Vec<CameraBlock>,
    /// The 3D point id of each point.
    pub point_ids: Vec<u64>,
    /// Sorted by point: the observations of point `p` are `observations[point_ranges[p]]`.
    pub observations: Vec<Observation>,
    pub point_ranges: Vec<Range<usize>>,
    pub state: BaState,
    /// The gauge actually fixed (`None` with [`Gauge::None`]).
    pub gauge: Option<GaugeFix>,
}

fn unit_quaternion(qvec: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(qvec[0], qvec[1], qvec[2], qvec[3]))
}

impl BaProblem {
    /// Builds the problem of `rec` (see the module docs). Every track element must
    /// name an image of the model and one of its 2D points, every image a camera of
    /// the model, and every camera used must be a COLMAP 3.8 model (0–10).
    pub fn from_reconstruction(rec: &Reconstruction, options: &BaOptions) -> Result<Self, BaError> {
        let mut camera_index = BTreeMap::new();
        let mut cameras = Vec::new();
        let mut camera_params = Vec::new();
        let mut image_index = BTreeMap::new();
        let mut images = Vec::new();
        let mut rotations = Vec::new();
        let mut translations = Vec::new();
        let mut point_ids = Vec::new();
        let mut points = Vec::new();
        let mut observations = Vec::new();
        let mut point_ranges = Vec::new();

        for point in rec.points3d.values() {
            if point.track.len() < 2 {
                continue;
            }
            let p = points.len();
            let start = observations.len();
            for el in &point.track {
                let image = rec.images.get(&el.image_id).ok_or(BaError::MissingImage {
                    point3d_id: point.point3d_id,
                    image_id: el.image_id,
                })?;
                let observed = image
                    .points2d
                    .get(el.point2d_idx as usize)
                    .ok_or(BaError::MissingPoint2D {
                        point3d_id: point.point3d_id,
                        image_id: el.image_id,
                        point2d_idx: el.point2d_idx,
                    })?
                    .xy;
                let i = match image_index.get(&image.image_id) {
                    Some(&i) => i,
                    None => {
                        let camera =
                            rec.cameras
                                .get(&image.camera_id)
                                .ok_or(BaError::MissingCamera {
                                    image_id: image.image_id,
                                    camera_id: image.camera_id,
                                })?;
                        let c = match camera_index.get(&camera.camera_id) {
                            Some(&c) => c,
                            None => {
                                check_camera(camera.model, &camera.params).map_err(|source| {
                                    BaError::Camera {
                                        camera_id: camera.camera_id,
                                        source,
                                    }
                                })?;
                                let refined_params = if options.refine_intrinsics {
                                    refined_param_idxs(camera.model, options.refine_principal_point)
                                        .map_err(|source| BaError::Camera {
                                            camera_id: camera.camera_id,
                                            source,
                                        })?
                                } else {
                                    Vec::new()
                                };
                                cameras.push(CameraBlock {
                                    camera_id: camera.camera_id,
                                    model: camera.model,
                                    refined_params,
                                });
                                camera_params.push(camera.params.clone());
                                camera_index.insert(camera.camera_id, cameras.len() - 1);
                                cameras.len() - 1
                            }
                        };
                        images.push(ImageBlock {
                            image_id: image.image_id,
                            camera: c,
                            freedom: PoseFreedom::Free,
                        });
                        rotations.push(unit_quaternion(image.qvec));
                        translations.push(Vector3::from(image.tvec));
                        image_index.insert(image.image_id, images.len() - 1);
                        images.len() - 1
                    }
                };
                observations.push(Observation {
                    image: i,
                    point: p,
                    observed,
                });
            }
            point_ids.push(point.point3d_id);
            points.push(Vector3::from(point.xyz));
            point_ranges.push(start..observations.len());
        }

        let mut problem = BaProblem {
            images,
            cameras,
            point_ids,
            observations,
            point_ranges,
            state: BaState {
                rotations,
                translations,
                camera_params,
                points,
            },
            gauge: None,
        };
        if options.gauge == Gauge::FirstPoseAndScale {
            problem.fix_gauge();
        }
        Ok(problem)
    }

    /// Fixes the first image's pose and one translation coordinate of a second image.
    fn fix_gauge(&mut self) {
        let Some(first) = (0..self.images.len()).min_by_key(|&i| self.images[i].image_id) else {
            return;
        };
        self.images[first].freedom = PoseFreedom::Fixed;
        // Shared points with the first image.
        let mut shared = vec![0usize; self.images.len()];
        for range in &self.point_ranges {
            let obs = &self.observations[range.clone()];
            if obs.iter().any(|o| o.image == first) {
                for o in obs {
                    shared[o.image] += 1;
                }
            }
        }
        shared[first] = 0;
        let second = (0..self.images.len())
            .filter(|&i| shared[i] > 0)
            .max_by(|&a, &b| {
                shared[a]
                    .cmp(&shared[b])
                    .then(self.images[b].image_id.cmp(&self.images[a].image_id))
            });
        let scale_image_id = second.map(|s| {
            let centre =
                |i: usize| -(self.state.rotations[i].inverse() * self.state.translations[i]);
            let direction = self.state.rotations[s] * (centre(s) - centre(first));
            let coordinate = (0..3)
                .max_by(|&a, &b| direction[a].abs().total_cmp(&direction[b].abs()))
                .unwrap_or(0);
            self.images[s].freedom = PoseFreedom::FixedTranslationCoordinate(coordinate);
            (self.images[s].image_id, coordinate)
        });
        self.gauge = Some(GaugeFix {
            fixed_pose_image_id: self.images[first].image_id,
            scale_image_id,
        });
    }

    /// Number of observations (each gives two residuals).
    pub fn num_observations(&self) -> usize {
        self.observations.len()
    }

    /// Writes poses, points and intrinsics back into `rec` (quaternions as COLMAP
    /// keeps them: unit, w >= 0).
    pub fn write_back(&self, rec: &mut Reconstruction) {
        for (i, block) in self.images.iter().enumerate() {
            if let Some(image) = rec.images.get_mut(&block.image_id) {
                let q = self.state.rotations[i].quaternion();
                let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
                image.qvec = [sign * q.w, sign * q.i, sign * q.j, sign * q.k];
                let t = self.state.translations[i];
                image.tvec = [t.x, t.y, t.z];
            }
        }
        for (c, block) in self.cameras.iter().enumerate() {
            if let Some(camera) = rec.cameras.get_mut(&block.camera_id) {
                camera.params.clone_from(&self.state.camera_params[c]);
            }
        }
        for (p, &id) in self.point_ids.iter().enumerate() {
            if let Some(point) = rec.points3d.get_mut(&id) {
                let x = self.state.points[p];
                point.xyz = [x.x, x.y, x.z];
            }
        }
    }
}

fn check_camera(model: CameraModel, params: &[f64]) -> Result<(), CameraModelError> {
    model.img_from_cam(params, [0.0, 0.0]).map(|_| ())
}

/// Parameters refined with intrinsics: focal length(s) and distortion, plus the
/// principal point when asked.
pub fn refined_param_idxs(
    model: CameraModel,
    principal_point: bool,
) -> Result<Vec<usize>, CameraModelError> {
    let mut idxs: Vec<usize> = model.focal_length_idxs()?.to_vec();
    if principal_point {
        idxs.extend_from_slice(model.principal_point_idxs()?);
    }
    idxs.extend_from_slice(model.extra_params_idxs()?);
    idxs.sort_unstable();
    Ok(idxs)
}
