//! A model's 3D points as plain coordinates, mapped into the ground truth's frame by
//! the camera-centre similarity where one is given (what the cloud distance needs).
use nalgebra::Vector3;

use crate::colmap::Reconstruction;
use crate::geometry::similarity::Sim3;

/// The model's points (in its id order), each mapped by `gt_from_model` if given.
pub fn model_points(model: &Reconstruction, gt_from_model: Option<&Sim3>) -> Vec<[f64; 3]> {
    model
        .points3d
        .values()
        .map(|pt| match gt_from_model {
            Some(sim) => {
                let q = sim.transform_point(&Vector3::from(pt.xyz));
                [q.x, q.y, q.z]
            }
            None => pt.xyz,
        })
        .collect()
}
