//! Least-squares similarity between two point sets (Umeyama 1991).
//!
//! Decided: the closed form of Umeyama's paper, with the reflection guard (`S`) so the
//! result is always a proper rotation; the scale minimises the error in the
//! *destination* frame (the transform maps source onto destination). Assumed: the
//! source points are not all collinear (a rank-2 cross-covariance at least), else the
//! rotation about that line is undetermined and an error is returned.
use nalgebra::{Matrix3, Vector3};

/// A similarity `b_from_a`: `x_b = scale * rotation * x_a + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimilarityError {
    #[error(
        "similarity alignment: {source_len} source points but {destination_len} destination points"
    )]
    LengthMismatch {
        source_len: usize,
        destination_len: usize,
    },
    #[error("similarity alignment needs at least 3 point pairs, got {count}")]
    TooFewPoints { count: usize },
    #[error("similarity alignment: the {count} source points are coincident or collinear")]
    Degenerate { count: usize },
    #[error("similarity alignment: a coordinate is not finite")]
    NotFinite,
}

impl Sim3 {
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    pub fn transform_point(&self, point_in_a: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * point_in_a) + self.translation
    }
}

/// The similarity `destination_from_source` minimising
/// `sum_i |destination_i - (s R source_i + t)|^2`.
pub fn umeyama(
    source: &[Vector3<f64>],
    destination: &[Vector3<f64>],
) -> Result<Sim3, SimilarityError> {
    if source.len() != destination.len() {
        return Err(SimilarityError::LengthMismatch {
            source_len: source.len(),
            destination_len: destination.len(),
        });
    }
    let count = source.len();
    if count < 3 {
        return Err(SimilarityError::TooFewPoints { count });
    }
    if source
        .iter()
        .chain(destination)
        .any(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(SimilarityError::NotFinite);
    }
    let n = count as f64;
    let mean_source = source.iter().fold(Vector3::zeros(), |acc, p| acc + p) / n;
    let mean_destination = destination.iter().fold(Vector3::zeros(), |acc, p| acc + p) / n;
    let mut covariance = Matrix3::zeros();
    let mut source_variance = 0.0;
    for (s, d) in source.iter().zip(destination) {
        let sc = s - mean_source;
        let dc = d - mean_destination;
        covariance += dc * sc.transpose();
        source_variance += sc.norm_squared();
    }
    covariance /= n;
    source_variance /= n;
    let svd = covariance.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(SimilarityError::Degenerate { count });
    };
    let singular = svd.singular_values;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| singular[b].total_cmp(&singular[a]));
    // Rank < 2 means the points are collinear or coincident.
    if !(source_variance > 0.0) || singular[order[1]] <= singular[order[0]] * 1e-12 {
        return Err(SimilarityError::Degenerate { count });
    }
    // Reflection guard: flip the sign of the smallest singular direction when U V^T
    // would be a reflection.
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(order[2], order[2])] = -1.0;
    }
    let rotation = u * s * v_t;
    let trace_ds: f64 = (0..3).map(|i| singular[i] * s[(i, i)]).sum();
    let scale = trace_ds / source_variance;
    let translation = mean_destination - scale * (rotation * mean_source);
    Ok(Sim3 {
        scale,
        rotation,
        translation,
    })
}
