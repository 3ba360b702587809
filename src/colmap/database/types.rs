//! Rows of a COLMAP database as Rust values, pair ids, and the inversion of a
//! two-view geometry when a pair is read or written in the other order.
//!
//! Conventions (COLMAP's): keypoints are in pixels with the centre of the first pixel
//! at (0.5, 0.5); a match `[i, j]` of pair (image1, image2) pairs keypoint `i` of
//! image1 with keypoint `j` of image2; F, E and H are 3×3 row-major with
//! `x2ᵀ F x1 = 0`, `x2ᵀ E x1 = 0` (normalised coordinates) and `x2 ~ H x1`;
//! `cam2_from_cam1` maps a point in camera 1's frame into camera 2's frame.
use crate::colmap::CameraModel;

/// Largest image count COLMAP allows; also the multiplier of the pair id.
pub const MAX_NUM_IMAGES: u64 = 2_147_483_647;

/// COLMAP's id of an unordered image pair: `2147483647 * min + max`.
pub fn image_ids_to_pair_id(image_id1: u32, image_id2: u32) -> u64 {
    let (lo, hi) = if image_id1 > image_id2 {
        (image_id2, image_id1)
    } else {
        (image_id1, image_id2)
    };
    MAX_NUM_IMAGES * u64::from(lo) + u64::from(hi)
}

/// The two image ids of a pair id, smaller first (COLMAP's `PairIdToImagePair`).
/// Valid for image ids below [`MAX_NUM_IMAGES`], as COLMAP's `images` table enforces.
pub fn pair_id_to_image_ids(pair_id: u64) -> (u32, u32) {
    let image_id2 = pair_id % MAX_NUM_IMAGES;
    let image_id1 = (pair_id - image_id2) / MAX_NUM_IMAGES;
    // Both are < 2^32 for any pair id made from two u32 ids below MAX_NUM_IMAGES;
    // larger (corrupt) values are clamped rather than wrapped.
    (
        u32::try_from(image_id1).unwrap_or(u32::MAX),
        u32::try_from(image_id2).unwrap_or(u32::MAX),
    )
}

/// Two image ids; as returned for stored rows, the smaller first.
pub type ImagePair = (u32, u32);

/// Whether COLMAP stores the pair (image_id1, image_id2) swapped: when id1 > id2.
pub fn should_swap_image_pair(image_id1: u32, image_id2: u32) -> bool {
    image_id1 > image_id2
}

/// A row of `cameras`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraRecord {
    pub camera_id: u32,
    pub model: CameraModel,
    pub width: u64,
    pub height: u64,
    /// Parameters in COLMAP's order for the model, `model.num_params()` of them.
    pub params: Vec<f64>,
    /// Whether the focal length is a prior (from EXIF or the user) to be trusted.
    pub prior_focal_length: bool,
}

/// The pose priors a COLMAP 3.8/3.9 `images` row holds (`prior_qw` … `prior_tz`).
/// NaN stands for a NULL column, as in COLMAP. COLMAP 3.8's feature extractor stores
/// EXIF GPS latitude, longitude and altitude in `tvec`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImagePriors {
    /// Quaternion (w, x, y, z).
    pub qvec: [f64; 4],
    pub tvec: [f64; 3],
}

impl ImagePriors {
    /// All seven values, in column order (qw, qx, qy, qz, tx, ty, tz).
    pub fn values(&self) -> [f64; 7] {
        let [qw, qx, qy, qz] = self.qvec;
        let [tx, ty, tz] = self.tvec;
        [qw, qx, qy, qz, tx, ty, tz]
    }
}

/// A row of `images`.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageRecord {
    pub image_id: u32,
    /// Path relative to the image folder, unique in the database.
    pub name: String,
    pub camera_id: u32,
    /// Priors, only where the schema keeps them in `images` (3.8/3.9); `None` when
    /// every prior column is NULL or the schema has none.
    pub priors: Option<ImagePriors>,
}

/// Keypoints of one image: N rows of 2 (x, y), 4 (x, y, scale, orientation) or
/// 6 (x, y, a11, a12, a21, a22) float32 values, row-major, COLMAP pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Keypoints {
    cols: usize,
    data: Vec<f32>,
}

impl Keypoints {
    /// Row-major values; `cols` must be 2, 4 or 6 and divide `data.len()`.
    pub fn new(cols: usize, data: Vec<f32>) -> Option<Self> {
        if matches!(cols, 2 | 4 | 6) && data.len().is_multiple_of(cols) {
            Some(Self { cols, data })
        } else {
            None
        }
    }

    /// Two-column keypoints from positions (COLMAP pixels, first pixel centre 0.5).
    pub fn from_xy(points: &[[f32; 2]]) -> Self {
        Self {
            cols: 2,
            data: points.iter().flat_map(|p| [p[0], p[1]]).collect(),
        }
    }

    pub fn rows(&self) -> usize {
        self.data.len() / self.cols
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Row-major values.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Row `i` (all its columns).
    pub fn row(&self, i: usize) -> Option<&[f32]> {
        let start = i.checked_mul(self.cols)?;
        self.data.get(start..start.checked_add(self.cols)?)
    }

    /// Position of keypoint `i` in COLMAP pixels.
    pub fn xy(&self, i: usize) -> Option<[f32; 2]> {
        self.row(i).map(|r| [r[0], r[1]])
    }
}

/// Descriptors of one image: N rows of `cols` bytes (128 for SIFT), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptors {
    cols: usize,
    data: Vec<u8>,
    /// `descriptors.type` of COLMAP 4.x (feature extractor type: SIFT = 0,
    /// ALIKED_N16ROT = 1, ALIKED_N32 = 2); `None` where the schema has no such column.
    /// Writing into a 4.x database requires it.
    pub feature_type: Option<i64>,
}

impl Descriptors {
    /// Row-major bytes; `cols` must be positive and divide `data.len()`.
    pub fn new(cols: usize, data: Vec<u8>, feature_type: Option<i64>) -> Option<Self> {
        if cols > 0 && data.len().is_multiple_of(cols) {
            Some(Self {
                cols,
                data,
                feature_type,
            })
        } else {
            None
        }
    }

    pub fn rows(&self) -> usize {
        self.data.len() / self.cols
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub fn data(&self) -> &[u8] {
        &self.data
    }

    pub fn row(&self, i: usize) -> Option<&[u8]> {
        let start = i.checked_mul(self.cols)?;
        self.data.get(start..start.checked_add(self.cols)?)
    }
}

/// A feature match of a pair (image1, image2): `[index in image1, index in image2]`.
pub type FeatureMatch = [u32; 2];

/// `two_view_geometries.config`: COLMAP's `TwoViewGeometry::ConfigurationType`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TwoViewConfig {
    Undefined = 0,
    /// No overlap or too few inliers.
    Degenerate = 1,
    /// Essential matrix.
    Calibrated = 2,
    /// Fundamental matrix.
    Uncalibrated = 3,
    /// Homography, planar scene with baseline.
    Planar = 4,
    /// Homography, pure rotation.
    Panoramic = 5,
    PlanarOrPanoramic = 6,
    /// Pure 2D translation in the image borders.
    Watermark = 7,
    /// Inliers from several configurations.
    Multiple = 8,
}

impl TwoViewConfig {
    pub fn from_id(id: i64) -> Option<Self> {
        use TwoViewConfig::*;
        Some(match id {
            0 => Undefined,
            1 => Degenerate,
            2 => Calibrated,
            3 => Uncalibrated,
            4 => Planar,
            5 => Panoramic,
            6 => PlanarOrPanoramic,
            7 => Watermark,
            8 => Multiple,
            _ => return None,
        })
    }

    pub fn id(self) -> i64 {
        self as i64
    }
}

/// The relative pose of a pair: `cam2_from_cam1`, quaternion (w, x, y, z) + translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativePose {
    pub qvec: [f64; 4],
    pub tvec: [f64; 3],
}

/// A 3×3 matrix, row-major.
pub type Mat3 = [f64; 9];

/// A row of `two_view_geometries`, oriented as (image1, image2).
///
/// `None` for F, E, H or the pose means "not stored" (a NULL or empty blob). COLMAP
/// 3.8 has no such state: it writes zeros for what it did not estimate, and tiepoint
/// does the same on 3.x schemas (NULL on 4.x, whose readers take NULL as unset).
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewGeometry {
    pub config: TwoViewConfig,
    /// Verified matches; the mapper reads only these.
    pub inlier_matches: Vec<FeatureMatch>,
    /// Fundamental matrix, `x2ᵀ F x1 = 0` in pixels.
    pub f: Option<Mat3>,
    /// Essential matrix, `x2ᵀ E x1 = 0` in normalised camera coordinates.
    pub e: Option<Mat3>,
    /// Homography, `x2 ~ H x1`.
    pub h: Option<Mat3>,
    pub cam2_from_cam1: Option<RelativePose>,
}

impl TwoViewGeometry {
    /// A geometry with inliers only (config as given), nothing else estimated.
    pub fn from_inliers(config: TwoViewConfig, inlier_matches: Vec<FeatureMatch>) -> Self {
        Self {
            config,
            inlier_matches,
            f: None,
            e: None,
            h: None,
            cam2_from_cam1: None,
        }
    }

    /// The same geometry seen as (image2, image1), computed as COLMAP 3.8's
    /// `TwoViewGeometry::Invert`: F and E transposed, H inverted (Eigen's 3×3 cofactor
    /// inverse), the pose inverted (`q⁻¹ = (w, −x, −y, −z)` unnormalised,
    /// `t⁻¹ = −R(q⁻¹) t`), match columns swapped.
    ///
    /// One deliberate difference: a singular H (e.g. the all-zero "not estimated"
    /// marker) stays as it is, where COLMAP would store infinities or NaN.
    pub fn inverted(&self) -> Self {
        Self {
            config: self.config,
            inlier_matches: self.inlier_matches.iter().map(|m| [m[1], m[0]]).collect(),
            f: self.f.map(transpose3),
            e: self.e.map(transpose3),
            h: self.h.map(|h| invert3_like_eigen(&h).unwrap_or(h)),
            cam2_from_cam1: self.cam2_from_cam1.map(|p| invert_pose_like_colmap_3_8(&p)),
        }
    }
}

pub(crate) fn transpose3(m: Mat3) -> Mat3 {
    [m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8]]
}

/// Eigen's fixed-size 3×3 inverse, operation for operation (cofactors of column 0,
/// determinant along column 0, then the adjugate times 1/det). `None` when singular.
pub(crate) fn invert3_like_eigen(m: &Mat3) -> Option<Mat3> {
    let at = |r: usize, c: usize| m[3 * r + c];
    let cofactor = |i: usize, j: usize| {
        let (i1, i2, j1, j2) = ((i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3);
        at(i1, j1) * at(i2, j2) - at(i1, j2) * at(i2, j1)
    };
    let c0 = [cofactor(0, 0), cofactor(1, 0), cofactor(2, 0)];
    let det = (c0[0] * at(0, 0) + c0[1] * at(1, 0)) + c0[2] * at(2, 0);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let invdet = 1.0 / det;
    let mut out = [0.0; 9];
    // inverse(j, i) = cofactor(i, j) / det
    for i in 0..3 {
        for j in 0..3 {
            let c = if j == 0 { c0[i] } else { cofactor(i, j) };
            out[3 * j + i] = c * invdet;
        }
    }
    Some(out)
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// COLMAP 3.8's `NormalizeQuaternion`: divide by the norm; a zero quaternion becomes
/// (1, x, y, z). The squared norm is summed in the order of Eigen's SSE2 reduction.
fn normalize_quaternion_3_8(q: [f64; 4]) -> [f64; 4] {
    let norm = ((q[0] * q[0] + q[2] * q[2]) + (q[1] * q[1] + q[3] * q[3])).sqrt();
    if norm == 0.0 {
        [1.0, q[1], q[2], q[3]]
    } else {
        [q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm]
    }
}

/// Rotates `v` by the unit quaternion `q` (w, x, y, z) as Eigen's
/// `Quaternion * Vector3` does: `v + w·uv + q×uv` with `uv = 2 (q×v)`.
pub(crate) fn rotate_like_eigen(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let qv = [q[1], q[2], q[3]];
    let mut uv = cross(qv, v);
    for x in &mut uv {
        *x += *x;
    }
    let c = cross(qv, uv);
    [
        v[0] + q[0] * uv[0] + c[0],
        v[1] + q[0] * uv[1] + c[1],
        v[2] + q[0] * uv[2] + c[2],
    ]
}

/// COLMAP 3.8's `InvertPose`.
pub(crate) fn invert_pose_like_colmap_3_8(p: &RelativePose) -> RelativePose {
    let inv_q = [p.qvec[0], -p.qvec[1], -p.qvec[2], -p.qvec[3]];
    let r = rotate_like_eigen(normalize_quaternion_3_8(inv_q), p.tvec);
    RelativePose {
        qvec: inv_q,
        tvec: [-r[0], -r[1], -r[2]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_id_matches_colmap_formula() {
        assert_eq!(image_ids_to_pair_id(1, 2), 2_147_483_649);
        assert_eq!(image_ids_to_pair_id(2, 1), 2_147_483_649);
        assert_eq!(image_ids_to_pair_id(3, 4), 3 * 2_147_483_647 + 4);
        assert_eq!(pair_id_to_image_ids(6_442_450_945), (3, 4));
        let big = 2_147_483_646;
        assert_eq!(
            pair_id_to_image_ids(image_ids_to_pair_id(big, big - 1)),
            (big - 1, big)
        );
    }

    #[test]
    fn eigen_inverse_is_an_inverse() {
        let h = [2.0, 0.1, 3.0, -0.2, 1.5, 4.0, 0.001, 0.002, 1.0];
        let inv = invert3_like_eigen(&h).expect("regular");
        for r in 0..3 {
            for c in 0..3 {
                let v: f64 = (0..3).map(|k| h[3 * r + k] * inv[3 * k + c]).sum();
                let want = if r == c { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-12, "{r},{c}: {v}");
            }
        }
        assert!(invert3_like_eigen(&[0.0; 9]).is_none());
    }

    #[test]
    fn zero_pose_inverts_to_negative_zeros_as_colmap_stores_them() {
        // COLMAP 3.8's exhaustive matcher stores exactly these bits for pairs without
        // a pose: qvec (0, -0, -0, -0), tvec (-0, -0, -0).
        let p = invert_pose_like_colmap_3_8(&RelativePose {
            qvec: [0.0; 4],
            tvec: [0.0; 3],
        });
        let bits: Vec<u64> = p.qvec.iter().chain(&p.tvec).map(|v| v.to_bits()).collect();
        let neg = (-0.0f64).to_bits();
        assert_eq!(bits, vec![0, neg, neg, neg, neg, neg, neg]);
    }
}
