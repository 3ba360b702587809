//! COLMAP camera models: ids, names, parameter counts.
//!
//! Ids 0–10 are the models COLMAP 3.8 knows; 11–17 were added by later COLMAP
//! versions and are carried through as parameters only.

/// A COLMAP camera model, by its numeric id (`cameras.model` in the database).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CameraModel {
    SimplePinhole = 0,
    Pinhole = 1,
    SimpleRadial = 2,
    Radial = 3,
    OpenCv = 4,
    OpenCvFisheye = 5,
    FullOpenCv = 6,
    Fov = 7,
    SimpleRadialFisheye = 8,
    RadialFisheye = 9,
    ThinPrismFisheye = 10,
    RadTanThinPrismFisheye = 11,
    SimpleDivision = 12,
    Division = 13,
    SimpleFisheye = 14,
    Fisheye = 15,
    Eucm = 16,
    Equirectangular = 17,
}

/// Every model, in id order.
pub const ALL_MODELS: [CameraModel; 18] = [
    CameraModel::SimplePinhole,
    CameraModel::Pinhole,
    CameraModel::SimpleRadial,
    CameraModel::Radial,
    CameraModel::OpenCv,
    CameraModel::OpenCvFisheye,
    CameraModel::FullOpenCv,
    CameraModel::Fov,
    CameraModel::SimpleRadialFisheye,
    CameraModel::RadialFisheye,
    CameraModel::ThinPrismFisheye,
    CameraModel::RadTanThinPrismFisheye,
    CameraModel::SimpleDivision,
    CameraModel::Division,
    CameraModel::SimpleFisheye,
    CameraModel::Fisheye,
    CameraModel::Eucm,
    CameraModel::Equirectangular,
];

impl CameraModel {
    /// The model with this numeric id, if any.
    pub fn from_id(id: i64) -> Option<Self> {
        usize::try_from(id).ok().and_then(|i| ALL_MODELS.get(i).copied())
    }

    /// The model with this COLMAP name (e.g. `SIMPLE_RADIAL`).
    pub fn from_name(name: &str) -> Option<Self> {
        ALL_MODELS.iter().copied().find(|m| m.name() == name)
    }

    pub fn id(self) -> i32 {
        self as i32
    }

    /// COLMAP's name of the model, as in `cameras.txt`.
    pub fn name(self) -> &'static str {
        use CameraModel::*;
        match self {
            SimplePinhole => "SIMPLE_PINHOLE",
            Pinhole => "PINHOLE",
            SimpleRadial => "SIMPLE_RADIAL",
            Radial => "RADIAL",
            OpenCv => "OPENCV",
            OpenCvFisheye => "OPENCV_FISHEYE",
            FullOpenCv => "FULL_OPENCV",
            Fov => "FOV",
            SimpleRadialFisheye => "SIMPLE_RADIAL_FISHEYE",
            RadialFisheye => "RADIAL_FISHEYE",
            ThinPrismFisheye => "THIN_PRISM_FISHEYE",
            RadTanThinPrismFisheye => "RAD_TAN_THIN_PRISM_FISHEYE",
            SimpleDivision => "SIMPLE_DIVISION",
            Division => "DIVISION",
            SimpleFisheye => "SIMPLE_FISHEYE",
            Fisheye => "FISHEYE",
            Eucm => "EUCM",
            Equirectangular => "EQUIRECTANGULAR",
        }
    }

    /// Number of parameters COLMAP stores for the model.
    pub fn num_params(self) -> usize {
        use CameraModel::*;
        match self {
            SimplePinhole => 3,
            Pinhole => 4,
            SimpleRadial => 4,
            Radial => 5,
            OpenCv => 8,
            OpenCvFisheye => 8,
            FullOpenCv => 12,
            Fov => 5,
            SimpleRadialFisheye => 4,
            RadialFisheye => 5,
            ThinPrismFisheye => 12,
            RadTanThinPrismFisheye => 16,
            SimpleDivision => 4,
            Division => 5,
            SimpleFisheye => 3,
            Fisheye => 4,
            Eucm => 6,
            Equirectangular => 2,
        }
    }

    /// Whether COLMAP 3.8 knows this model (ids 0–10); only these can be projected.
    pub fn known_to_colmap_3_8(self) -> bool {
        (self as i32) <= 10
    }
}
