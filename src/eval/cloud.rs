//! Cloud-to-cloud distance (the paper's Fig. 16 metric).
//!
//! Decided: for every point of the evaluated cloud, the Euclidean distance to its
//! nearest neighbour in the reference cloud (exact search in a kiddo kd-tree over the
//! reference); reported as mean and population standard deviation (divided by n),
//! with median and max. Both clouds must be in the same frame (the caller aligns
//! them, e.g. by the camera-centre similarity of `eval::model`).
//!
//! Reference clouds are read with [`crate::colmap::model::ply::read_ply`].
use kiddo::{ImmutableKdTree, SquaredEuclidean};

#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    #[error("the reference cloud is empty")]
    EmptyReference,
    #[error("the evaluated cloud is empty")]
    EmptyCloud,
    #[error("point {index} of the {which} cloud is not finite")]
    NotFinite { which: &'static str, index: usize },
    #[error("building the kd-tree of the reference cloud: {0}")]
    Tree(String),
}

/// Distances from a cloud to a reference cloud, in the clouds' units.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CloudDistance {
    pub num_points: usize,
    pub num_reference_points: usize,
    pub mean: f64,
    pub std: f64,
    pub median: f64,
    pub max: f64,
}

fn check_finite(points: &[[f64; 3]], which: &'static str) -> Result<(), CloudError> {
    match points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        Some(index) => Err(CloudError::NotFinite { which, index }),
        None => Ok(()),
    }
}

/// Nearest-neighbour distance of every point of `points` to `reference`.
pub fn nearest_distances(
    points: &[[f64; 3]],
    reference: &[[f64; 3]],
) -> Result<Vec<f64>, CloudError> {
    if reference.is_empty() {
        return Err(CloudError::EmptyReference);
    }
    check_finite(points, "evaluated")?;
    check_finite(reference, "reference")?;
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(reference)
        .map_err(|e| CloudError::Tree(format!("{e:?}")))?;
    Ok(points
        .iter()
        .map(|p| {
            tree.query(p)
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute()
                .distance
                .sqrt()
        })
        .collect())
}

/// Cloud-to-cloud distance statistics (see the module docs).
pub fn cloud_to_cloud(
    points: &[[f64; 3]],
    reference: &[[f64; 3]],
) -> Result<CloudDistance, CloudError> {
    if points.is_empty() {
        return Err(CloudError::EmptyCloud);
    }
    let mut distances = nearest_distances(points, reference)?;
    let n = distances.len() as f64;
    let mean = distances.iter().sum::<f64>() / n;
    let variance = distances
        .iter()
        .map(|d| (d - mean) * (d - mean))
        .sum::<f64>()
        / n;
    distances.sort_by(f64::total_cmp);
    let k = distances.len();
    let median = if k % 2 == 1 {
        distances[k / 2]
    } else {
        0.5 * (distances[k / 2 - 1] + distances[k / 2])
    };
    Ok(CloudDistance {
        num_points: k,
        num_reference_points: reference.len(),
        mean,
        std: variance.sqrt(),
        median,
        max: distances[k - 1],
    })
}
