//! Two-view estimators: the essential matrix by the five-point method and the
//! fundamental matrix by the seven- and eight-point methods, each inside RANSAC;
//! pose decomposition of an essential matrix with the cheirality test; epipolar
//! distances.
//!
//! Decided:
//! - Five-point solver: the epipolar constraints give a 4-dimensional null space
//!   `E = x X + y Y + z Z + W`; `det E = 0` and `2 E E^T E - tr(E E^T) E = 0` give ten
//!   cubics in (x, y, z) over 20 monomials; Gauss–Jordan elimination of the ten cubic
//!   monomials leaves the action matrix of multiplication by `x` on the quotient basis
//!   {x², xy, xz, y², yz, z², x, y, z, 1}, whose real eigenvectors are the solutions
//!   (Stewénius, Engels, Nistér 2006). Up to 10 solutions.
//! - RANSAC follows the classic (OpenCV-style) loop that the LoFTR/SuperGlue pose
//!   protocol uses: a model's score is its inlier count, an inlier has a Sampson
//!   distance at most the threshold, the iteration count adapts to the best inlier
//!   ratio for the requested confidence, capped by `max_iterations`. The essential
//!   matrix is not re-fitted after RANSAC (as in that protocol); the fundamental
//!   matrix is re-fitted on its inliers by the eight-point method and the re-fit is
//!   kept when it has at least as many inliers.
//! - Pose decomposition: the four (R, ±t) candidates of `E = U diag(1,1,0) V^T`; the one
//!   with the most inlier points triangulated in front of both cameras (depth in
//!   (0, 50·|t|), OpenCV's `recoverPose` rule) wins.
//! - Sampling is seeded ([`crate::util::rng::Rng`]): results are deterministic.
//!
//! Conventions: `x1`/`x2` are corresponding points of image 1 and image 2, and every
//! matrix `M` here satisfies `x2^T M x1 = 0`. The relative pose is `cam2_from_cam1`
//! (`x_cam2 = R x_cam1 + t`), so `E = [t]x R`.
use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3};

use super::rigid3::skew;
use super::triangulation::{depth, projection_matrix, triangulate_point};
use super::Rigid3;
use crate::util::rng::Rng;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TwoViewError {
    #[error("two-view estimation: {len1} points in image 1 but {len2} in image 2")]
    LengthMismatch { len1: usize, len2: usize },
    #[error("two-view estimation: point {index} is not finite")]
    NotFinite { index: usize },
    #[error("two-view estimation: {name} must be {requirement}, got {value}")]
    BadOption {
        name: &'static str,
        requirement: &'static str,
        value: f64,
    },
}

fn homogeneous(p: &Vector2<f64>) -> Vector3<f64> {
    Vector3::new(p.x, p.y, 1.0)
}

/// Squared Sampson distance of a correspondence to `x2^T M x1 = 0` (first-order
/// geometric error, in the units of the points).
pub fn sampson_distance_sq(m: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
    let h1 = homogeneous(x1);
    let h2 = homogeneous(x2);
    let m_x1 = m * h1;
    let mt_x2 = m.transpose() * h2;
    let c = h2.dot(&m_x1);
    let denominator = m_x1.x * m_x1.x + m_x1.y * m_x1.y + mt_x2.x * mt_x2.x + mt_x2.y * mt_x2.y;
    if denominator > 0.0 {
        c * c / denominator
    } else {
        f64::INFINITY
    }
}

/// Squared symmetric epipolar distance: the squared distance of `x2` to the line
/// `M x1` plus that of `x1` to the line `M^T x2` (in the units of the points).
pub fn symmetric_epipolar_distance_sq(
    m: &Matrix3<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> f64 {
    let h1 = homogeneous(x1);
    let h2 = homogeneous(x2);
    let m_x1 = m * h1;
    let mt_x2 = m.transpose() * h2;
    let c = h2.dot(&m_x1);
    let n1 = m_x1.x * m_x1.x + m_x1.y * m_x1.y;
    let n2 = mt_x2.x * mt_x2.x + mt_x2.y * mt_x2.y;
    if n1 > 0.0 && n2 > 0.0 {
        c * c * (1.0 / n1 + 1.0 / n2)
    } else {
        f64::INFINITY
    }
}

/// The mean of the two point-to-epipolar-line distances of a correspondence in
/// pixels: `n1 ↔ n2` in normalised (homogeneous) camera coordinates under the
/// essential matrix `e`, each distance scaled by the focal length of the image it is
/// measured in (`f1`, `f2`); infinity where a line is undefined.
pub fn mean_epipolar_distance_px(
    e: &Matrix3<f64>,
    n1: &Vector3<f64>,
    n2: &Vector3<f64>,
    (f1, f2): (f64, f64),
) -> f64 {
    let l2 = e * n1;
    let l1 = e.transpose() * n2;
    let r = n2.dot(&l2).abs();
    let d2 = r / l2.x.hypot(l2.y) * f2;
    let d1 = r / l1.x.hypot(l1.y) * f1;
    let d = 0.5 * (d1 + d2);
    if d.is_finite() {
        d
    } else {
        f64::INFINITY
    }
}

/// Which distance decides a fundamental-matrix inlier.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpipolarDistance {
    /// Sampson distance (first-order geometric error).
    Sampson,
    /// Square root of the symmetric epipolar distance (both point-to-line distances).
    Symmetric,
}

impl EpipolarDistance {
    pub fn distance_sq(self, m: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
        match self {
            EpipolarDistance::Sampson => sampson_distance_sq(m, x1, x2),
            EpipolarDistance::Symmetric => symmetric_epipolar_distance_sq(m, x1, x2),
        }
    }
}

// ---------------------------------------------------------------------------------
// Five-point solver.

/// Monomials of degree <= 3 in (x, y, z), in the order the elimination needs: the ten
/// cubics first, then the quotient basis.
const MONOMIALS: [[u8; 3]; 20] = [
    [3, 0, 0],
    [2, 1, 0],
    [2, 0, 1],
    [1, 2, 0],
    [1, 1, 1],
    [1, 0, 2],
    [0, 3, 0],
    [0, 2, 1],
    [0, 1, 2],
    [0, 0, 3],
    [2, 0, 0],
    [1, 1, 0],
    [1, 0, 1],
    [0, 2, 0],
    [0, 1, 1],
    [0, 0, 2],
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [0, 0, 0],
];

fn monomial_index(e: [u8; 3]) -> Option<usize> {
    MONOMIALS.iter().position(|m| *m == e)
}

/// A polynomial of degree <= 3 in (x, y, z), coefficients in [`MONOMIALS`] order.
#[derive(Clone, Copy)]
struct Poly([f64; 20]);

impl Poly {
    fn linear(x: f64, y: f64, z: f64, one: f64) -> Self {
        let mut c = [0.0; 20];
        c[16] = x;
        c[17] = y;
        c[18] = z;
        c[19] = one;
        Poly(c)
    }

    fn zero() -> Self {
        Poly([0.0; 20])
    }

    fn add(&self, other: &Poly) -> Poly {
        let mut c = self.0;
        for (a, b) in c.iter_mut().zip(other.0.iter()) {
            *a += b;
        }
        Poly(c)
    }

    fn scale(&self, s: f64) -> Poly {
        let mut c = self.0;
        for a in c.iter_mut() {
            *a *= s;
        }
        Poly(c)
    }

    /// Product; terms of degree > 3 cannot occur for the products the solver forms
    /// (linear × linear × linear) and are dropped.
    fn mul(&self, other: &Poly) -> Poly {
        let mut c = [0.0; 20];
        for (i, a) in self.0.iter().enumerate() {
            if *a == 0.0 {
                continue;
            }
            for (j, b) in other.0.iter().enumerate() {
                if *b == 0.0 {
                    continue;
                }
                let e = [
                    MONOMIALS[i][0] + MONOMIALS[j][0],
                    MONOMIALS[i][1] + MONOMIALS[j][1],
                    MONOMIALS[i][2] + MONOMIALS[j][2],
                ];
                if let Some(k) = monomial_index(e) {
                    c[k] += a * b;
                }
            }
        }
        Poly(c)
    }
}

/// Essential matrices (up to 10) consistent with five correspondences in normalised
/// coordinates. Each is scaled to unit Frobenius norm.
pub fn essential_five_point(x1: &[Vector2<f64>; 5], x2: &[Vector2<f64>; 5]) -> Vec<Matrix3<f64>> {
    let Some(basis) = essential_null_space(x1, x2) else {
        return Vec::new();
    };
    let equations = essential_constraints(&basis);
    let Some(action) = action_matrix(&equations) else {
        return Vec::new();
    };
    let eigenvalues = action.complex_eigenvalues();
    let mut solutions = Vec::new();
    for lambda in eigenvalues.iter() {
        if lambda.im.abs() > 1e-8 * (1.0 + lambda.re.abs()) || !lambda.re.is_finite() {
            continue;
        }
        let shifted = action - SMatrix::<f64, 10, 10>::identity() * lambda.re;
        let svd = shifted.svd(false, true);
        let Some(v_t) = svd.v_t else { continue };
        let Some(smallest) =
            (0..10).min_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]))
        else {
            continue;
        };
        let v = v_t.row(smallest);
        if v[9].abs() < 1e-12 {
            continue;
        }
        let (x, y, z) = (v[6] / v[9], v[7] / v[9], v[8] / v[9]);
        let mut m = Matrix3::zeros();
        for i in 0..3 {
            for j in 0..3 {
                let k = 3 * i + j;
                m[(i, j)] = x * basis[0][k] + y * basis[1][k] + z * basis[2][k] + basis[3][k];
            }
        }
        let norm = m.norm();
        if norm > 0.0 && norm.is_finite() {
            solutions.push(m / norm);
        }
    }
    solutions
}

/// The 4-dimensional null space of the five epipolar constraints (`E` row-major as a
/// 9-vector): the right singular vectors of the four smallest singular values.
fn essential_null_space(
    x1: &[Vector2<f64>; 5],
    x2: &[Vector2<f64>; 5],
) -> Option<Vec<SVector<f64, 9>>> {
    // Epipolar constraint rows: x2^T E x1 = sum_ij x2_i x1_j E_ij (E row-major).
    let mut q = SMatrix::<f64, 9, 9>::zeros();
    for k in 0..5 {
        let a = homogeneous(&x1[k]);
        let b = homogeneous(&x2[k]);
        for i in 0..3 {
            for j in 0..3 {
                q[(k, 3 * i + j)] = b[i] * a[j];
            }
        }
    }
    let svd = q.svd(false, true);
    let v_t = svd.v_t?;
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]));
    // The four smallest singular values span the null space.
    Some(order[..4].iter().map(|&r| v_t.row(r).transpose()).collect())
}

/// The ten cubic constraints on `E = x X + y Y + z Z + W`: `det E = 0` and
/// `2 E E^T E - tr(E E^T) E = 0`.
fn essential_constraints(basis: &[SVector<f64, 9>]) -> Vec<Poly> {
    let mut e = [[Poly::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let k = 3 * i + j;
            e[i][j] = Poly::linear(basis[0][k], basis[1][k], basis[2][k], basis[3][k]);
        }
    }
    let mut equations = Vec::with_capacity(10);
    // det(E) = 0.
    let det = e[0][0]
        .mul(
            &e[1][1]
                .mul(&e[2][2])
                .add(&e[1][2].mul(&e[2][1]).scale(-1.0)),
        )
        .add(
            &e[0][1]
                .mul(
                    &e[1][0]
                        .mul(&e[2][2])
                        .add(&e[1][2].mul(&e[2][0]).scale(-1.0)),
                )
                .scale(-1.0),
        )
        .add(
            &e[0][2].mul(
                &e[1][0]
                    .mul(&e[2][1])
                    .add(&e[1][1].mul(&e[2][0]).scale(-1.0)),
            ),
        );
    equations.push(det);
    // 2 E E^T E - tr(E E^T) E = 0.
    let mut eet = [[Poly::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let mut s = Poly::zero();
            for k in 0..3 {
                s = s.add(&e[i][k].mul(&e[j][k]));
            }
            eet[i][j] = s;
        }
    }
    let trace = eet[0][0].add(&eet[1][1]).add(&eet[2][2]);
    for i in 0..3 {
        for j in 0..3 {
            let mut s = Poly::zero();
            for k in 0..3 {
                s = s.add(&eet[i][k].mul(&e[k][j]));
            }
            equations.push(s.scale(2.0).add(&trace.mul(&e[i][j]).scale(-1.0)));
        }
    }
    equations
}

/// Gauss–Jordan elimination of the ten cubic monomials, then the action matrix of
/// multiplication by `x` on the quotient basis; `None` when the elimination fails.
fn action_matrix(equations: &[Poly]) -> Option<SMatrix<f64, 10, 10>> {
    let mut left = SMatrix::<f64, 10, 10>::zeros();
    let mut right = SMatrix::<f64, 10, 10>::zeros();
    for (r, eq) in equations.iter().enumerate() {
        for c in 0..10 {
            left[(r, c)] = eq.0[c];
            right[(r, c)] = eq.0[10 + c];
        }
    }
    let reduced = left.lu().solve(&right)?;
    if !reduced.iter().all(|v| v.is_finite()) {
        return None;
    }
    // Action matrix of multiplication by x on the basis [x², xy, xz, y², yz, z², x, y, z, 1].
    let mut action = SMatrix::<f64, 10, 10>::zeros();
    for r in 0..6 {
        for c in 0..10 {
            action[(r, c)] = -reduced[(r, c)];
        }
    }
    action[(6, 0)] = 1.0;
    action[(7, 1)] = 1.0;
    action[(8, 2)] = 1.0;
    action[(9, 6)] = 1.0;
    Some(action)
}

// ---------------------------------------------------------------------------------
// Fundamental matrix: seven- and eight-point solvers.

/// Isotropic normalisation (Hartley): centroid to the origin, mean distance √2.
fn normalizing_transform(points: &[Vector2<f64>]) -> Matrix3<f64> {
    let n = points.len() as f64;
    let centroid = points.iter().fold(Vector2::zeros(), |acc, p| acc + p) / n;
    let mean_distance = points.iter().map(|p| (p - centroid).norm()).sum::<f64>() / n;
    let s = if mean_distance > 0.0 {
        std::f64::consts::SQRT_2 / mean_distance
    } else {
        1.0
    };
    Matrix3::new(
        s,
        0.0,
        -s * centroid.x,
        0.0,
        s,
        -s * centroid.y,
        0.0,
        0.0,
        1.0,
    )
}

fn apply(t: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    let h = t * homogeneous(p);
    Vector2::new(h.x / h.z, h.y / h.z)
}

/// Fundamental matrices (1 or 3) through seven correspondences: the two-dimensional
/// null space `a F1 + (1 − a) F2` and the real roots of `det = 0`. Each is scaled to
/// unit Frobenius norm.
pub fn fundamental_seven_point(
    x1: &[Vector2<f64>; 7],
    x2: &[Vector2<f64>; 7],
) -> Vec<Matrix3<f64>> {
    let t1 = normalizing_transform(x1);
    let t2 = normalizing_transform(x2);
    let mut a = SMatrix::<f64, 9, 9>::zeros();
    for k in 0..7 {
        let p = homogeneous(&apply(&t1, &x1[k]));
        let q = homogeneous(&apply(&t2, &x2[k]));
        for i in 0..3 {
            for j in 0..3 {
                a[(k, 3 * i + j)] = q[i] * p[j];
            }
        }
    }
    let svd = a.svd(false, true);
    let Some(v_t) = svd.v_t else {
        return Vec::new();
    };
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]));
    let f1 = Matrix3::from_row_iterator(v_t.row(order[0]).iter().copied());
    let f2 = Matrix3::from_row_iterator(v_t.row(order[1]).iter().copied());
    // det(a F1 + (1-a) F2) = det(F2 + a (F1 - F2)) = c3 a^3 + c2 a^2 + c1 a + c0,
    // recovered exactly from four evaluations.
    let d = f1 - f2;
    let det_at = |a: f64| (f2 + d * a).determinant();
    let (p0, p1, pm1, p2) = (det_at(0.0), det_at(1.0), det_at(-1.0), det_at(2.0));
    let c0 = p0;
    let c2 = (p1 + pm1) / 2.0 - c0;
    // p1 - pm1 = 2 (c3 + c1); p2 = 8 c3 + 4 c2 + 2 c1 + c0.
    let odd = (p1 - pm1) / 2.0; // c3 + c1
    let c3 = (p2 - 4.0 * c2 - c0 - 2.0 * odd) / 6.0;
    let c1 = odd - c3;
    let mut solutions = Vec::new();
    for root in real_cubic_roots(c3, c2, c1, c0) {
        let f_normalized = f2 + d * root;
        let f = t2.transpose() * f_normalized * t1;
        let norm = f.norm();
        if norm > 0.0 && norm.is_finite() {
            solutions.push(f / norm);
        }
    }
    solutions
}

/// Real roots of `c3 a³ + c2 a² + c1 a + c0`, by the companion matrix (degenerating to
/// lower degrees when the leading coefficients vanish).
fn real_cubic_roots(c3: f64, c2: f64, c1: f64, c0: f64) -> Vec<f64> {
    let scale = c3.abs().max(c2.abs()).max(c1.abs()).max(c0.abs());
    if !(scale > 0.0) || !scale.is_finite() {
        return Vec::new();
    }
    let eps = 1e-12 * scale;
    if c3.abs() > eps {
        let companion = Matrix3::new(-c2 / c3, -c1 / c3, -c0 / c3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        companion
            .complex_eigenvalues()
            .iter()
            .filter(|r| r.im.abs() <= 1e-9 * (1.0 + r.re.abs()))
            .map(|r| r.re)
            .collect()
    } else if c2.abs() > eps {
        let disc = c1 * c1 - 4.0 * c2 * c0;
        if disc < 0.0 {
            Vec::new()
        } else {
            let s = disc.sqrt();
            vec![(-c1 + s) / (2.0 * c2), (-c1 - s) / (2.0 * c2)]
        }
    } else if c1.abs() > eps {
        vec![-c0 / c1]
    } else {
        Vec::new()
    }
}

/// The normalised eight-point fundamental matrix (least squares over all given
/// correspondences, at least 8, rank 2 enforced), scaled to unit Frobenius norm.
pub fn fundamental_eight_point(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    if x1.len() < 8 || x1.len() != x2.len() {
        return None;
    }
    let t1 = normalizing_transform(x1);
    let t2 = normalizing_transform(x2);
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (a, b) in x1.iter().zip(x2) {
        let p = homogeneous(&apply(&t1, a));
        let q = homogeneous(&apply(&t2, b));
        let mut row = SVector::<f64, 9>::zeros();
        for i in 0..3 {
            for j in 0..3 {
                row[3 * i + j] = q[i] * p[j];
            }
        }
        ata += row * row.transpose();
    }
    let eigen = ata.symmetric_eigen();
    let smallest = (0..9).min_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]))?;
    let f_normalized =
        Matrix3::from_row_iterator(eigen.eigenvectors.column(smallest).iter().copied());
    let svd = f_normalized.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut s = svd.singular_values;
    let smallest_sv = (0..3).min_by(|&a, &b| s[a].total_cmp(&s[b]))?;
    s[smallest_sv] = 0.0;
    let f_rank2 = u * Matrix3::from_diagonal(&s) * v_t;
    let f = t2.transpose() * f_rank2 * t1;
    let norm = f.norm();
    (norm > 0.0 && norm.is_finite()).then(|| f / norm)
}

// ---------------------------------------------------------------------------------
// RANSAC.

/// Options shared by the RANSAC estimators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacOptions {
    /// Inlier threshold on the distance, in the units of the points.
    pub max_error: f64,
    /// Probability that at least one all-inlier sample was drawn, for the adaptive
    /// stopping rule.
    pub confidence: f64,
    /// Cap on the number of samples.
    pub max_iterations: usize,
    /// Seed of the sampler.
    pub seed: u64,
}

impl RansacOptions {
    fn check(&self) -> Result<(), TwoViewError> {
        if !(self.max_error > 0.0) || !self.max_error.is_finite() {
            return Err(TwoViewError::BadOption {
                name: "max_error",
                requirement: "positive and finite",
                value: self.max_error,
            });
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(TwoViewError::BadOption {
                name: "confidence",
                requirement: "in (0, 1)",
                value: self.confidence,
            });
        }
        if self.max_iterations == 0 {
            return Err(TwoViewError::BadOption {
                name: "max_iterations",
                requirement: "at least 1",
                value: 0.0,
            });
        }
        Ok(())
    }
}

/// A model found by RANSAC with its inliers.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacEstimate {
    /// The matrix `M` with `x2^T M x1 = 0`, unit Frobenius norm.
    pub matrix: Matrix3<f64>,
    /// Per correspondence: whether it is an inlier of `matrix`.
    pub inlier_mask: Vec<bool>,
    pub num_inliers: usize,
    /// Samples drawn.
    pub iterations: usize,
}

/// Samples needed so that an all-inlier sample was drawn with probability `confidence`.
fn required_iterations(
    inlier_ratio: f64,
    sample_size: usize,
    confidence: f64,
    cap: usize,
) -> usize {
    let p_good = inlier_ratio.powi(sample_size as i32);
    if p_good >= 1.0 {
        return 1;
    }
    if !(p_good > 0.0) {
        return cap;
    }
    let n = (1.0 - confidence).ln() / (1.0 - p_good).ln();
    if !n.is_finite() {
        return cap;
    }
    (n.ceil() as usize).clamp(1, cap)
}

fn check_points(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Result<(), TwoViewError> {
    if x1.len() != x2.len() {
        return Err(TwoViewError::LengthMismatch {
            len1: x1.len(),
            len2: x2.len(),
        });
    }
    for (index, (a, b)) in x1.iter().zip(x2).enumerate() {
        if !(a.iter().chain(b.iter()).all(|c| c.is_finite())) {
            return Err(TwoViewError::NotFinite { index });
        }
    }
    Ok(())
}

fn score(
    m: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    distance: EpipolarDistance,
    threshold_sq: f64,
) -> usize {
    x1.iter()
        .zip(x2)
        .filter(|(a, b)| distance.distance_sq(m, a, b) <= threshold_sq)
        .count()
}

fn mask(
    m: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    distance: EpipolarDistance,
    threshold_sq: f64,
) -> Vec<bool> {
    x1.iter()
        .zip(x2)
        .map(|(a, b)| distance.distance_sq(m, a, b) <= threshold_sq)
        .collect()
}

/// Draws `K` distinct indices below `n` (n >= K).
fn sample_indices<const K: usize>(rng: &mut Rng, n: usize) -> [usize; K] {
    let mut out = [0usize; K];
    let mut filled = 0;
    while filled < K {
        let candidate = rng.below(n as u64) as usize;
        if !out[..filled].contains(&candidate) {
            out[filled] = candidate;
            filled += 1;
        }
    }
    out
}

fn ransac<const K: usize>(
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    options: &RansacOptions,
    distance: EpipolarDistance,
    solver: impl Fn(&[Vector2<f64>; K], &[Vector2<f64>; K]) -> Vec<Matrix3<f64>>,
) -> Option<RansacEstimate> {
    let n = x1.len();
    if n < K {
        return None;
    }
    let threshold_sq = options.max_error * options.max_error;
    let mut rng = Rng::new(options.seed);
    let mut best: Option<(Matrix3<f64>, usize)> = None;
    let mut needed = options.max_iterations;
    let mut iterations = 0;
    while iterations < needed {
        iterations += 1;
        let idx = sample_indices::<K>(&mut rng, n);
        let s1: [Vector2<f64>; K] = std::array::from_fn(|k| x1[idx[k]]);
        let s2: [Vector2<f64>; K] = std::array::from_fn(|k| x2[idx[k]]);
        for m in solver(&s1, &s2) {
            let count = score(&m, x1, x2, distance, threshold_sq);
            if best.as_ref().is_none_or(|(_, c)| count > *c) {
                best = Some((m, count));
                needed = required_iterations(
                    count as f64 / n as f64,
                    K,
                    options.confidence,
                    options.max_iterations,
                );
            }
        }
    }
    let (matrix, num_inliers) = best?;
    if num_inliers < K {
        return None;
    }
    Some(RansacEstimate {
        inlier_mask: mask(&matrix, x1, x2, distance, threshold_sq),
        matrix,
        num_inliers,
        iterations,
    })
}

/// The essential matrix of correspondences in normalised coordinates by five-point
/// RANSAC; inliers have a Sampson distance <= `options.max_error` (normalised units:
/// a pixel threshold divided by the focal length). `Ok(None)` when there are fewer
/// than 5 correspondences or no sample gives a model with 5 inliers.
pub fn estimate_essential_ransac(
    normalized1: &[Vector2<f64>],
    normalized2: &[Vector2<f64>],
    options: &RansacOptions,
) -> Result<Option<RansacEstimate>, TwoViewError> {
    options.check()?;
    check_points(normalized1, normalized2)?;
    Ok(ransac::<5>(
        normalized1,
        normalized2,
        options,
        EpipolarDistance::Sampson,
        essential_five_point,
    ))
}

/// The fundamental matrix of pixel correspondences by seven-point RANSAC and an
/// eight-point re-fit on the inliers; `options.max_error` in pixels on `distance`.
/// `Ok(None)` when there are fewer than 8 correspondences or no model was found.
pub fn estimate_fundamental_ransac(
    px1: &[Vector2<f64>],
    px2: &[Vector2<f64>],
    options: &RansacOptions,
    distance: EpipolarDistance,
) -> Result<Option<RansacEstimate>, TwoViewError> {
    options.check()?;
    check_points(px1, px2)?;
    if px1.len() < 8 {
        return Ok(None);
    }
    let Some(mut estimate) = ransac::<7>(px1, px2, options, distance, fundamental_seven_point)
    else {
        return Ok(None);
    };
    let threshold_sq = options.max_error * options.max_error;
    let (in1, in2): (Vec<_>, Vec<_>) = px1
        .iter()
        .zip(px2)
        .zip(&estimate.inlier_mask)
        .filter(|(_, &inlier)| inlier)
        .map(|((a, b), _)| (*a, *b))
        .unzip();
    if let Some(refit) = fundamental_eight_point(&in1, &in2) {
        let count = score(&refit, px1, px2, distance, threshold_sq);
        if count >= estimate.num_inliers {
            estimate.inlier_mask = mask(&refit, px1, px2, distance, threshold_sq);
            estimate.matrix = refit;
            estimate.num_inliers = count;
        }
    }
    Ok(Some(estimate))
}

// ---------------------------------------------------------------------------------
// Pose from an essential matrix.

/// The four `cam2_from_cam1` candidates (R, ±t) of an essential matrix, |t| = 1.
pub fn decompose_essential(essential: &Matrix3<f64>) -> Option<[Rigid3; 4]> {
    let svd = essential.svd(true, true);
    let (mut u, mut v_t) = (svd.u?, svd.v_t?);
    // Order singular values descending so that the null direction is column 2.
    let s = svd.singular_values;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| s[b].total_cmp(&s[a]));
    u = Matrix3::from_columns(&[u.column(order[0]), u.column(order[1]), u.column(order[2])]);
    v_t = Matrix3::from_rows(&[v_t.row(order[0]), v_t.row(order[1]), v_t.row(order[2])]);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v_t.determinant() < 0.0 {
        v_t = -v_t;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = u * w * v_t;
    let r2 = u * w.transpose() * v_t;
    let t: Vector3<f64> = u.column(2).into_owned();
    Some([
        Rigid3::from_rotation_matrix(&r1, t),
        Rigid3::from_rotation_matrix(&r1, -t),
        Rigid3::from_rotation_matrix(&r2, t),
        Rigid3::from_rotation_matrix(&r2, -t),
    ])
}

/// A relative pose recovered from an essential matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct RelativePose {
    /// `cam2_from_cam1`, translation of unit length (its scale is unknown).
    pub cam2_from_cam1: Rigid3,
    /// Correspondences (of those considered) triangulated in front of both cameras.
    pub num_in_front: usize,
}

/// Maximum depth, in units of the baseline, of a point counted by the cheirality test.
const MAX_DEPTH_IN_BASELINES: f64 = 50.0;

/// The candidate of [`decompose_essential`] with the most correspondences (those with
/// `mask` true, or all when `mask` is `None`) in front of both cameras. `None` when no
/// candidate has any point in front.
pub fn pose_from_essential(
    essential: &Matrix3<f64>,
    normalized1: &[Vector2<f64>],
    normalized2: &[Vector2<f64>],
    mask: Option<&[bool]>,
) -> Option<RelativePose> {
    let candidates = decompose_essential(essential)?;
    let cam1 = projection_matrix(&Rigid3::identity());
    let mut best: Option<RelativePose> = None;
    for candidate in candidates {
        let cam2 = projection_matrix(&candidate);
        let baseline = candidate.translation.norm();
        let max_depth = MAX_DEPTH_IN_BASELINES * baseline;
        let mut count = 0;
        for (i, (a, b)) in normalized1.iter().zip(normalized2).enumerate() {
            if mask.is_some_and(|m| !m.get(i).copied().unwrap_or(false)) {
                continue;
            }
            let Some(point) = triangulate_point(&cam1, &cam2, a, b) else {
                continue;
            };
            let d1 = depth(&cam1, &point);
            let d2 = depth(&cam2, &point);
            if d1 > 0.0 && d2 > 0.0 && d1 < max_depth && d2 < max_depth {
                count += 1;
            }
        }
        if count > 0 && best.as_ref().is_none_or(|b| count > b.num_in_front) {
            best = Some(RelativePose {
                cam2_from_cam1: candidate,
                num_in_front: count,
            });
        }
    }
    best
}

/// The essential matrix `[t]x R` of a relative pose `cam2_from_cam1`.
pub fn essential_from_pose(cam2_from_cam1: &Rigid3) -> Matrix3<f64> {
    skew(&cam2_from_cam1.translation) * cam2_from_cam1.rotation_matrix()
}

/// The fundamental matrix `K2^-T E K1^-1` of an essential matrix and two calibrations.
pub fn fundamental_from_essential(
    essential: &Matrix3<f64>,
    k1: &Matrix3<f64>,
    k2: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    let k1_inv = k1.try_inverse()?;
    let k2_inv = k2.try_inverse()?;
    Some(k2_inv.transpose() * essential * k1_inv)
}
