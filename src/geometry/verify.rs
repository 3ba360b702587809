//! Geometric verification of one image pair, as the database writer
//! (`tracks::writer`) runs it on every pair it writes.
//!
//! Decided:
//! - Seven-point RANSAC on the fundamental matrix with the Sampson distance at 1.0 px
//!   (the paper's threshold; COLMAP's own verification also uses Sampson), refit by
//!   the eight-point method.
//! - With `calibrated`, the cameras' intrinsics unproject the keypoints (distortion
//!   removed, [`crate::colmap::CameraModel::cam_from_img`]) and five-point RANSAC on
//!   the essential matrix decides the inliers (threshold 1.0 px divided by the pair's
//!   mean focal length): config 2 CALIBRATED with E, F (the F of the pixel RANSAC,
//!   when it found one) and `cam2_from_cam1`. Otherwise config 3 UNCALIBRATED with F.
//!   A pair where no model was found gets config 1 DEGENERATE without inliers.
//! - Sampling is seeded per pair (`seed ^ pair_id`), so the result does not depend
//!   on the order pairs are verified in.
use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector2};

use super::two_view::{
    estimate_essential_ransac, estimate_fundamental_ransac, pose_from_essential, EpipolarDistance,
    RansacOptions, TwoViewError,
};
use crate::colmap::database::{
    image_ids_to_pair_id, Mat3, RelativePose, TwoViewConfig, TwoViewGeometry,
};
use crate::colmap::CameraModel;
use crate::util::options::{require, InvalidOption};

/// Options of the geometric verification.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerifyOptions {
    /// Inlier threshold in pixels (the paper's 1.0).
    pub max_error_px: f64,
    /// RANSAC confidence for the adaptive number of samples.
    pub confidence: f64,
    /// Cap on RANSAC samples per pair.
    pub max_iterations: usize,
    /// Verify with the essential matrix and the database cameras' intrinsics.
    pub calibrated: bool,
    /// Seed of the samplers (each pair's is `seed ^ pair_id`).
    pub seed: u64,
}

impl VerifyOptions {
    /// Checks the options (as COLMAP's `Options::Check`).
    pub fn check(&self) -> Result<(), InvalidOption> {
        require(
            self.max_error_px > 0.0,
            "max_error_px",
            self.max_error_px,
            "positive",
        )?;
        require(
            self.confidence > 0.0 && self.confidence < 1.0,
            "confidence",
            self.confidence,
            "in (0, 1)",
        )?;
        require(
            self.max_iterations >= 1,
            "max_iterations",
            self.max_iterations,
            "at least 1",
        )
    }
}

impl Default for VerifyOptions {
    fn default() -> Self {
        Self {
            max_error_px: 1.0,
            confidence: 0.9999,
            max_iterations: 10_000,
            calibrated: false,
            seed: 0,
        }
    }
}

/// One image's camera, for calibrated verification.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraIntrinsics {
    pub camera_id: u32,
    pub model: CameraModel,
    pub params: Vec<f64>,
    pub mean_focal: f64,
}

/// The verified geometry of one pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Verified {
    pub geometry: TwoViewGeometry,
    /// Sum over the inliers of the mean of both point-to-epipolar-line distances to
    /// the pair's estimated F (pixels); `None` without an F.
    pub epipolar_error_sum_px: Option<f64>,
}

/// What can go wrong verifying a pair; each variant names the image.
#[derive(Debug, thiserror::Error)]
pub enum VerifyError {
    #[error(transparent)]
    TwoView(#[from] TwoViewError),
    #[error("image {image_id}: no intrinsics were read for this image")]
    NoIntrinsics { image_id: u32 },
    #[error("image {image_id}, camera {camera_id}: {reason}")]
    Unproject {
        image_id: u32,
        camera_id: u32,
        reason: String,
    },
}

/// `m` as a row-major [`Mat3`], the layout of the database's matrix blobs.
pub fn row_major(m: &Matrix3<f64>) -> Mat3 {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

/// Mean of the two point-to-epipolar-line distances (pixels) of `x1 ↔ x2` to `F`.
pub fn epipolar_error_px(f: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
    let h1 = nalgebra::Vector3::new(x1.x, x1.y, 1.0);
    let h2 = nalgebra::Vector3::new(x2.x, x2.y, 1.0);
    let l2 = f * h1; // line in image 2
    let l1 = f.transpose() * h2; // line in image 1
    let c = h2.dot(&l2).abs();
    let d2 = c / (l2.x * l2.x + l2.y * l2.y).sqrt();
    let d1 = c / (l1.x * l1.x + l1.y * l1.y).sqrt();
    0.5 * (d1 + d2)
}

/// One pair to verify: its images, their keypoints (pixels) and the matches
/// (keypoint indices into `keypoints1`, `keypoints2`).
pub struct PairInput<'a> {
    pub image_id1: u32,
    pub image_id2: u32,
    pub keypoints1: &'a [[f32; 2]],
    pub keypoints2: &'a [[f32; 2]],
    pub matches: &'a [[u32; 2]],
}

fn px(kps: &[[f32; 2]], i: u32) -> Vector2<f64> {
    let q = kps[i as usize];
    Vector2::new(f64::from(q[0]), f64::from(q[1]))
}

/// Verifies one pair (see the module docs); `intrinsics` holds the cameras of the
/// images, needed with `options.calibrated`.
pub fn verify_pair(
    p: &PairInput<'_>,
    options: &VerifyOptions,
    intrinsics: &BTreeMap<u32, CameraIntrinsics>,
) -> Result<Verified, VerifyError> {
    let (k1, k2) = (p.keypoints1, p.keypoints2);
    let x1: Vec<Vector2<f64>> = p.matches.iter().map(|m| px(k1, m[0])).collect();
    let x2: Vec<Vector2<f64>> = p.matches.iter().map(|m| px(k2, m[1])).collect();
    let ransac = RansacOptions {
        max_error: options.max_error_px,
        confidence: options.confidence,
        max_iterations: options.max_iterations,
        seed: options.seed ^ image_ids_to_pair_id(p.image_id1, p.image_id2),
    };
    let f_estimate = estimate_fundamental_ransac(&x1, &x2, &ransac, EpipolarDistance::Sampson)?;
    let select = |mask: &[bool]| -> Vec<[u32; 2]> {
        p.matches
            .iter()
            .zip(mask)
            .filter(|(_, &inlier)| inlier)
            .map(|(m, _)| *m)
            .collect()
    };
    let f_matrix = f_estimate.as_ref().map(|f| f.matrix);
    let calibrated = if options.calibrated {
        let cameras = (
            camera(intrinsics, p.image_id1)?,
            camera(intrinsics, p.image_id2)?,
        );
        verify_calibrated(p, &x1, &x2, cameras, &ransac, f_matrix.as_ref(), &select)?
    } else {
        None
    };
    let (geometry, f_of_inliers) = match (calibrated, &f_estimate) {
        (Some(geometry), _) => (geometry, f_matrix),
        (None, Some(f)) => (
            TwoViewGeometry {
                config: TwoViewConfig::Uncalibrated,
                inlier_matches: select(&f.inlier_mask),
                f: Some(row_major(&f.matrix)),
                e: None,
                h: None,
                cam2_from_cam1: None,
            },
            Some(f.matrix),
        ),
        (None, None) => (
            TwoViewGeometry::from_inliers(TwoViewConfig::Degenerate, Vec::new()),
            None,
        ),
    };
    let epipolar_error_sum_px = f_of_inliers.map(|f| {
        geometry
            .inlier_matches
            .iter()
            .map(|m| epipolar_error_px(&f, &px(k1, m[0]), &px(k2, m[1])))
            .sum()
    });
    Ok(Verified {
        geometry,
        epipolar_error_sum_px,
    })
}

fn camera(
    intrinsics: &BTreeMap<u32, CameraIntrinsics>,
    image_id: u32,
) -> Result<&CameraIntrinsics, VerifyError> {
    intrinsics
        .get(&image_id)
        .ok_or(VerifyError::NoIntrinsics { image_id })
}

/// The CALIBRATED geometry of the pair from five-point RANSAC on the unprojected
/// points, or `None` when RANSAC found no essential matrix.
fn verify_calibrated(
    p: &PairInput<'_>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    (c1, c2): (&CameraIntrinsics, &CameraIntrinsics),
    ransac: &RansacOptions,
    f_matrix: Option<&Matrix3<f64>>,
    select: &dyn Fn(&[bool]) -> Vec<[u32; 2]>,
) -> Result<Option<TwoViewGeometry>, VerifyError> {
    let n1 = unproject(c1, x1, p.image_id1)?;
    let n2 = unproject(c2, x2, p.image_id2)?;
    let mean_focal = 0.5 * (c1.mean_focal + c2.mean_focal);
    let e_options = RansacOptions {
        max_error: ransac.max_error / mean_focal,
        ..*ransac
    };
    let Some(e) = estimate_essential_ransac(&n1, &n2, &e_options)? else {
        return Ok(None);
    };
    let pose = pose_from_essential(&e.matrix, &n1, &n2, Some(&e.inlier_mask));
    Ok(Some(TwoViewGeometry {
        config: TwoViewConfig::Calibrated,
        inlier_matches: select(&e.inlier_mask),
        f: f_matrix.map(row_major),
        e: Some(row_major(&e.matrix)),
        h: None,
        cam2_from_cam1: pose.map(|pose| {
            let q = pose.cam2_from_cam1.rotation;
            let t = pose.cam2_from_cam1.translation;
            RelativePose {
                qvec: [q.w, q.i, q.j, q.k],
                tvec: [t.x, t.y, t.z],
            }
        }),
    }))
}

/// Camera-plane coordinates of the pixels `x` of image `image_id`.
fn unproject(
    c: &CameraIntrinsics,
    x: &[Vector2<f64>],
    image_id: u32,
) -> Result<Vec<Vector2<f64>>, VerifyError> {
    x.iter()
        .map(|q| {
            c.model
                .cam_from_img(&c.params, [q.x, q.y])
                .map(|n| Vector2::new(n[0], n[1]))
                .map_err(|e| VerifyError::Unproject {
                    image_id,
                    camera_id: c.camera_id,
                    reason: e.to_string(),
                })
        })
        .collect()
}
