//! Shared helpers of the `model_*` tests: a seeded hand-made sparse model. Locating
//! and running `colmap` and tiepoint's binary are the parent module's.
use tiepoint::colmap::{
    Camera, CameraModel, Image, Point2D, Point3D, Reconstruction, TrackElement,
};
use tiepoint::util::rng::Rng;

/// Distortion parameters used for each COLMAP 3.8 model in the tests: moderate,
/// so that every point stays well inside the image and undistortion is well posed.
pub fn test_params(model: CameraModel, width: u64, height: u64) -> Vec<f64> {
    let mut params = model
        .initialize_params(0.9 * width as f64, width, height)
        .expect("COLMAP 3.8 model");
    let extra: &[f64] = match model {
        CameraModel::SimpleRadial => &[-0.05],
        CameraModel::Radial => &[-0.05, 0.01],
        CameraModel::OpenCv => &[-0.05, 0.01, 0.001, -0.0005],
        CameraModel::OpenCvFisheye => &[0.02, -0.01, 0.003, -0.001],
        CameraModel::FullOpenCv => &[-0.05, 0.01, 0.001, -0.0005, 0.002, 0.01, -0.003, 0.001],
        CameraModel::Fov => &[0.8],
        CameraModel::SimpleRadialFisheye => &[0.03],
        CameraModel::RadialFisheye => &[0.03, -0.01],
        CameraModel::ThinPrismFisheye => {
            &[0.02, -0.01, 0.001, -0.0005, 0.002, -0.001, 0.0005, -0.0003]
        }
        _ => &[],
    };
    let idxs = model.extra_params_idxs().expect("COLMAP 3.8 model");
    for (&i, &v) in idxs.iter().zip(extra) {
        params[i] = v;
    }
    // Two focal lengths differ a little and the principal point is off-centre, so a
    // swapped index would show.
    let f = model.focal_length_idxs().expect("COLMAP 3.8 model");
    if f.len() == 2 {
        params[f[1]] *= 1.02;
    }
    let c = model.principal_point_idxs().expect("COLMAP 3.8 model");
    params[c[0]] += 3.25;
    params[c[1]] -= 2.5;
    params
}

/// Quaternion (w, x, y, z) of a rotation matrix given by rows (proper rotation).
fn quat_from_rows(r: [[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let (w, x, y, z);
    if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        w = 0.25 * s;
        x = (r[2][1] - r[1][2]) / s;
        y = (r[0][2] - r[2][0]) / s;
        z = (r[1][0] - r[0][1]) / s;
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        w = (r[2][1] - r[1][2]) / s;
        x = 0.25 * s;
        y = (r[0][1] + r[1][0]) / s;
        z = (r[0][2] + r[2][0]) / s;
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        w = (r[0][2] - r[2][0]) / s;
        x = (r[0][1] + r[1][0]) / s;
        y = 0.25 * s;
        z = (r[1][2] + r[2][1]) / s;
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        w = (r[1][0] - r[0][1]) / s;
        x = (r[0][2] + r[2][0]) / s;
        y = (r[1][2] + r[2][1]) / s;
        z = 0.25 * s;
    }
    [w, x, y, z]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

/// A seeded model: `num_images` images on a ring of radius 6 around a cube of
/// `num_points` points (side 2), looking at the centre; image `i` uses camera
/// `models[i % models.len()]` (one camera per model). Observations are exact
/// projections plus Gaussian noise of `noise_px`, and each image has a few 2D points
/// without a 3D point. Stored errors are −1 (unknown) unless `noise_px` is 0.
pub fn synthetic_model(
    seed: u64,
    models: &[CameraModel],
    num_images: usize,
    num_points: usize,
    noise_px: f64,
) -> Reconstruction {
    let mut rng = Rng::new(seed);
    let (width, height) = (640u64, 480u64);
    let mut rec = Reconstruction::default();
    for (k, &model) in models.iter().enumerate() {
        let camera_id = k as u32 + 1;
        rec.cameras.insert(
            camera_id,
            Camera {
                camera_id,
                model,
                width,
                height,
                params: test_params(model, width, height),
            },
        );
    }
    let points: Vec<[f64; 3]> = (0..num_points)
        .map(|_| {
            [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            ]
        })
        .collect();
    let mut tracks: Vec<Vec<TrackElement>> = vec![Vec::new(); num_points];
    for i in 0..num_images {
        let image_id = i as u32 + 1;
        let camera_id = (i % models.len()) as u32 + 1;
        let camera = &rec.cameras[&camera_id];
        let angle = i as f64 * 0.35 + rng.range(-0.05, 0.05);
        let centre = [6.0 * angle.cos(), rng.range(-0.5, 0.5), 6.0 * angle.sin()];
        // Rows of cam_from_world's rotation: x right, y down, z towards the origin.
        let z = normalize(sub([0.0, 0.0, 0.0], centre));
        let x = normalize(cross([0.0, 1.0, 0.0], z));
        let y = cross(z, x);
        let r = [x, y, z];
        let tvec = [-dot(x, centre), -dot(y, centre), -dot(z, centre)];
        let mut points2d = Vec::new();
        for (j, p) in points.iter().enumerate() {
            let point_in_cam = [
                dot(x, *p) + tvec[0],
                dot(y, *p) + tvec[1],
                dot(z, *p) + tvec[2],
            ];
            let Some(xy) = camera.model.project(&camera.params, point_in_cam) else {
                continue;
            };
            let xy = [
                xy[0] + noise_px * rng.normal(),
                xy[1] + noise_px * rng.normal(),
            ];
            if !(0.0..width as f64).contains(&xy[0]) || !(0.0..height as f64).contains(&xy[1]) {
                continue;
            }
            tracks[j].push(TrackElement {
                image_id,
                point2d_idx: points2d.len() as u32,
            });
            points2d.push(Point2D {
                xy,
                point3d_id: Some(j as u64 + 1),
            });
        }
        for _ in 0..3 {
            points2d.push(Point2D {
                xy: [
                    rng.range(0.5, width as f64 - 0.5),
                    rng.range(0.5, height as f64 - 0.5),
                ],
                point3d_id: None,
            });
        }
        rec.images.insert(
            image_id,
            Image {
                image_id,
                qvec: quat_from_rows(r),
                tvec,
                camera_id,
                name: format!("img_{image_id:03}.png"),
                points2d,
            },
        );
    }
    for (j, (p, track)) in points.iter().zip(tracks).enumerate() {
        let point3d_id = j as u64 + 1;
        rec.points3d.insert(
            point3d_id,
            Point3D {
                point3d_id,
                xyz: *p,
                rgb: [
                    (j * 37 % 256) as u8,
                    (j * 91 % 256) as u8,
                    (j * 13 % 256) as u8,
                ],
                error: if noise_px == 0.0 { 0.0 } else { -1.0 },
                track,
            },
        );
    }
    rec
}
