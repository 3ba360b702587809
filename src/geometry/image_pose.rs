//! The pose of a model image as a [`Rigid3`]. COLMAP stores `qvec`/`tvec`, and the
//! model readers and writers keep them bit for bit (a round trip through a
//! normalised quaternion could change bits of a written model), so an image keeps
//! them and converts here, in one place.
use super::Rigid3;
use crate::colmap::Image;

impl Image {
    /// `cam_from_world` of the stored `qvec` (normalised) and `tvec`.
    pub fn cam_from_world(&self) -> Rigid3 {
        Rigid3::from_colmap(self.qvec, self.tvec)
    }
}
