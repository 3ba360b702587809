//! Multi-view track refinement on image patches against an independent ground truth:
//! a textured plane (a sum of sinusoids, so point sampling is exact) is ray-cast into
//! three cameras, the images are written as PNG files, and a model with the exact
//! cameras and exact 3D points is built. Observations perturbed by 1–2 px must come
//! back to the exact projections; exact ones must stay; observations on a textureless
//! part of the plane, or covered by an occluder in one image, must not move.
use std::path::Path;

use nalgebra::{Matrix3, Vector2, Vector3};
use tiepoint::colmap::{
    Camera, CameraModel, Image, Point2D, Point3D, Reconstruction, TrackElement,
};
use tiepoint::geometry::Rigid3;
use tiepoint::refine::track::{
    plane_induced_affine, refine_tracks_on_patches, PatchRefineOptions, PatchTrackRefinement,
    ReferenceRule, View,
};
use tiepoint::refine::TrackRefinement;
use tiepoint::util::rng::Rng;

const WIDTH: u32 = 640;
const HEIGHT: u32 = 480;

/// Sum of sinusoids on the plane Z = 0, metres in, grey level out; constant grey for
/// X > 0.25 (the textureless part).
struct Texture {
    waves: Vec<(f64, f64, f64)>,
}

impl Texture {
    fn new(seed: u64, min_wavelength: f64, max_wavelength: f64) -> Self {
        let mut rng = Rng::new(seed);
        let waves = (0..24)
            .map(|_| {
                let angle = rng.uniform() * std::f64::consts::TAU;
                let wavelength = min_wavelength + rng.uniform() * (max_wavelength - min_wavelength);
                let k = std::f64::consts::TAU / wavelength;
                (
                    k * angle.cos(),
                    k * angle.sin(),
                    rng.uniform() * std::f64::consts::TAU,
                )
            })
            .collect();
        Self { waves }
    }

    fn value(&self, x: f64, y: f64) -> f64 {
        let s: f64 = self
            .waves
            .iter()
            .map(|(kx, ky, p)| (kx * x + ky * y + p).sin())
            .sum();
        (128.0 + 100.0 * s / (self.waves.len() as f64).sqrt()).clamp(0.0, 255.0)
    }
}

fn look_at(centre: Vector3<f64>, target: Vector3<f64>) -> Rigid3 {
    let z = (target - centre).normalize();
    let x = Vector3::new(0.0, 1.0, 0.0).cross(&z).normalize();
    let y = z.cross(&x);
    let rotation = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    Rigid3::from_rotation_matrix(&rotation, -(rotation * centre))
}

struct Setup {
    rec: Reconstruction,
    /// Exact projections of every observation.
    truth: Vec<(TrackElement, [f64; 2])>,
    textured_points: Vec<u64>,
    textureless_points: Vec<u64>,
    occluded: Vec<TrackElement>,
}

fn render(
    camera: &Camera,
    cam_from_world: &Rigid3,
    texture: &Texture,
    occluders: &[(Vector2<f64>, f64)],
    occluder_texture: &Texture,
) -> image::GrayImage {
    let world_from_cam = cam_from_world.inverse();
    let centre = cam_from_world.camera_center_in_world();
    image::GrayImage::from_fn(WIDTH, HEIGHT, |c, r| {
        let xy = [c as f64 + 0.5, r as f64 + 0.5];
        if let Some((_, _)) = occluders
            .iter()
            .find(|(o, radius)| (Vector2::from(xy) - o).norm() < *radius)
        {
            return image::Luma([occluder_texture.value(xy[0] * 0.001, xy[1] * 0.001) as u8]);
        }
        let uv = camera.model.cam_from_img(&camera.params, xy).unwrap();
        let ray = world_from_cam.rotation * Vector3::new(uv[0], uv[1], 1.0);
        let s = -centre.z / ray.z;
        let p = centre + s * ray;
        let v = if p.x > 0.25 {
            128.0
        } else {
            texture.value(p.x, p.y)
        };
        image::Luma([v.round() as u8])
    })
}

/// Three cameras looking at the plane Z = 0; camera 1 (closest, fronto-parallel) sees
/// every point at the finest scale and is the reference of every track.
fn setup(dir: &Path) -> Setup {
    let target = Vector3::new(-0.1, 0.0, 0.0);
    let cameras = [
        (
            1u32,
            CameraModel::Pinhole,
            vec![500.0, 500.0, 320.0, 240.0],
            Vector3::new(-0.1, 0.0, -1.9),
            true,
        ),
        (
            2,
            CameraModel::Pinhole,
            vec![500.0, 505.0, 321.0, 239.0],
            Vector3::new(0.5, 0.1, -2.3),
            false,
        ),
        (
            3,
            CameraModel::SimpleRadial,
            vec![510.0, 319.0, 241.0, 0.02],
            Vector3::new(-0.7, -0.2, -2.4),
            false,
        ),
    ];
    let mut rec = Reconstruction::default();
    let mut poses = Vec::new();
    for (id, model, params, centre, fronto) in &cameras {
        let pose = if *fronto {
            Rigid3::from_rotation_matrix(&Matrix3::identity(), -centre)
        } else {
            look_at(*centre, target)
        };
        rec.cameras.insert(
            *id,
            Camera {
                camera_id: *id,
                model: *model,
                width: WIDTH as u64,
                height: HEIGHT as u64,
                params: params.clone(),
            },
        );
        let (qvec, tvec) = pose.to_colmap();
        rec.images.insert(
            *id,
            Image {
                image_id: *id,
                qvec,
                tvec,
                camera_id: *id,
                name: format!("view{id}.png"),
                points2d: Vec::new(),
            },
        );
        poses.push(pose);
    }
    let mut points = Vec::new();
    for i in 0..6 {
        for j in 0..5 {
            points.push(Vector3::new(
                -0.5 + 0.11 * i as f64,
                -0.3 + 0.15 * j as f64,
                0.0,
            ));
        }
    }
    let num_textured = points.len();
    for j in 0..3 {
        points.push(Vector3::new(0.4, -0.2 + 0.2 * j as f64, 0.0));
    }
    let mut truth = Vec::new();
    let mut setup_points = (Vec::new(), Vec::new());
    for (k, xyz) in points.iter().enumerate() {
        let id = k as u64 + 1;
        let mut track = Vec::new();
        for (c, pose) in poses.iter().enumerate() {
            let image_id = c as u32 + 1;
            let camera = &rec.cameras[&image_id];
            let p = pose.transform_point(xyz);
            let xy = camera
                .model
                .project(&camera.params, [p.x, p.y, p.z])
                .unwrap();
            assert!(
                xy[0] > 40.0
                    && xy[0] < WIDTH as f64 - 40.0
                    && xy[1] > 40.0
                    && xy[1] < HEIGHT as f64 - 40.0,
                "{xy:?}"
            );
            let image = rec.images.get_mut(&image_id).unwrap();
            let el = TrackElement {
                image_id,
                point2d_idx: image.points2d.len() as u32,
            };
            image.points2d.push(Point2D {
                xy,
                point3d_id: Some(id),
            });
            truth.push((el, xy));
            track.push(el);
        }
        rec.points3d.insert(
            id,
            Point3D {
                point3d_id: id,
                xyz: [xyz.x, xyz.y, xyz.z],
                rgb: [128; 3],
                error: 0.0,
                track,
            },
        );
        if k < num_textured {
            setup_points.0.push(id);
        } else {
            setup_points.1.push(id);
        }
    }
    // Two points are hidden behind an occluder in view 3.
    let occluded: Vec<TrackElement> = [7u64, 18]
        .iter()
        .map(|id| rec.points3d[id].track[2])
        .collect();
    let occluders: Vec<(Vector2<f64>, f64)> = occluded
        .iter()
        .map(|el| {
            (
                Vector2::from(rec.images[&3].points2d[el.point2d_idx as usize].xy),
                12.0,
            )
        })
        .collect();
    let texture = Texture::new(5, 0.02, 0.07);
    let other = Texture::new(99, 0.004, 0.012);
    for (c, pose) in poses.iter().enumerate() {
        let image_id = c as u32 + 1;
        let occ: &[(Vector2<f64>, f64)] = if image_id == 3 { &occluders } else { &[] };
        render(&rec.cameras[&image_id], pose, &texture, occ, &other)
            .save(dir.join(&rec.images[&image_id].name))
            .unwrap();
    }
    Setup {
        rec,
        truth,
        textured_points: setup_points.0,
        textureless_points: setup_points.1,
        occluded,
    }
}

fn xy(rec: &Reconstruction, el: &TrackElement) -> [f64; 2] {
    rec.images[&el.image_id].points2d[el.point2d_idx as usize].xy
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[test]
fn plane_induced_affine_matches_ray_casting_on_the_plane() {
    let tmp = tempfile::tempdir().unwrap();
    let s = setup(tmp.path());
    let rec = &s.rec;
    let reference = View::of(rec, &rec.images[&1]).unwrap();
    for target_id in [2u32, 3] {
        let target = View::of(rec, &rec.images[&target_id]).unwrap();
        let point = &rec.points3d[&12];
        let xyz = Vector3::from(point.xyz);
        let (centre, jacobian) = plane_induced_affine(&reference, &target, &xyz)
            .unwrap()
            .unwrap();
        // Independent: cast the ray of a shifted target pixel onto Z = 0 and project it.
        let el = point.track[target_id as usize - 1];
        let target_xy = Vector2::from(s.truth.iter().find(|(e, _)| *e == el).unwrap().1);
        let ref_xy = Vector2::from(xy(rec, &point.track[0]));
        assert!((centre - ref_xy).norm() < 1e-9, "{centre} vs {ref_xy}");
        let camera = &rec.cameras[&target_id];
        let pose = target.cam_from_world;
        for delta in [
            Vector2::new(0.5, 0.0),
            Vector2::new(0.0, -0.5),
            Vector2::new(0.4, 0.3),
        ] {
            let p = target_xy + delta;
            let uv = camera
                .model
                .cam_from_img(&camera.params, [p.x, p.y])
                .unwrap();
            let ray = pose.inverse().rotation * Vector3::new(uv[0], uv[1], 1.0);
            let c = pose.camera_center_in_world();
            let on_plane = c + (-c.z / ray.z) * ray;
            let r = reference.cam_from_world.transform_point(&on_plane);
            let cam1 = &rec.cameras[&1];
            let expected =
                Vector2::from(cam1.model.project(&cam1.params, [r.x, r.y, r.z]).unwrap());
            let predicted = ref_xy + jacobian * delta;
            assert!(
                (expected - predicted).norm() < 1e-3,
                "{expected} vs {predicted}"
            );
        }
    }
}

#[test]
fn perturbed_observations_return_to_the_exact_projections_and_others_stay() {
    let tmp = tempfile::tempdir().unwrap();
    let s = setup(tmp.path());
    let mut rec = s.rec.clone();
    // Perturb the non-reference observations of every other textured point, of the
    // textureless points and the occluded ones by 1–2 px.
    let mut rng = Rng::new(11);
    let mut perturbed = Vec::new();
    let mut exact = Vec::new();
    for (k, id) in s.textured_points.iter().enumerate() {
        for el in &rec.points3d[id].track.clone()[1..] {
            if s.occluded.contains(el) {
                continue;
            }
            if k % 2 == 0 {
                perturbed.push(*el);
            } else {
                exact.push(*el);
            }
        }
    }
    let mut kept: Vec<TrackElement> = s.occluded.clone();
    for id in &s.textureless_points {
        kept.extend_from_slice(&rec.points3d[id].track[1..]);
    }
    for el in perturbed.iter().chain(&kept) {
        let angle = rng.uniform() * std::f64::consts::TAU;
        let r = 1.0 + rng.uniform();
        let p = &mut rec.images.get_mut(&el.image_id).unwrap().points2d[el.point2d_idx as usize];
        p.xy = [p.xy[0] + r * angle.cos(), p.xy[1] + r * angle.sin()];
    }
    let before = rec.clone();
    let stats = refine_tracks_on_patches(
        &mut rec,
        tmp.path(),
        &PatchRefineOptions::default(),
        &|_: &str| {},
    )
    .unwrap();
    println!("{stats:?}");
    assert_eq!(
        stats.tracks,
        s.textured_points.len() + s.textureless_points.len()
    );
    assert_eq!(stats.observations, 2 * stats.tracks);
    let truth = |el: &TrackElement| s.truth.iter().find(|(e, _)| e == el).unwrap().1;
    let mut worst = 0.0f64;
    for el in &perturbed {
        let before_err = dist(xy(&before, el), truth(el));
        assert!(before_err >= 0.99, "{before_err}");
        let after = dist(xy(&rec, el), truth(el));
        worst = worst.max(after);
        assert!(after < 0.1, "{el:?}: {before_err:.3} px -> {after:.3} px");
    }
    println!("worst perturbed observation after refinement: {worst:.4} px");
    for el in &exact {
        let after = dist(xy(&rec, el), truth(el));
        assert!(
            after < 0.05,
            "an exact observation moved away: {el:?} {after:.4} px"
        );
    }
    for el in &kept {
        assert_eq!(xy(&rec, el), xy(&before, el), "{el:?} moved");
    }
    for point in s.rec.points3d.values() {
        assert_eq!(
            xy(&rec, &point.track[0]),
            xy(&before, &point.track[0]),
            "a reference moved"
        );
    }
    assert!(
        stats.textureless >= 2 * s.textureless_points.len(),
        "{stats:?}"
    );
    assert!(
        stats.low_correlation
            + stats.peak_on_search_border
            + stats.not_converged
            + stats.move_too_large
            >= s.occluded.len(),
        "{stats:?}"
    );
    assert!(stats.moved >= perturbed.len() + exact.len(), "{stats:?}");
}

#[test]
fn the_step_reports_its_passes_and_fails_on_a_missing_image() {
    let tmp = tempfile::tempdir().unwrap();
    let s = setup(tmp.path());
    let mut rec = s.rec.clone();
    let step = PatchTrackRefinement::new(
        tmp.path(),
        PatchRefineOptions::default(),
        Box::new(|_: &str| {}),
    );
    let moved = step.refine_tracks(&mut rec).unwrap();
    let details = step.last_details().unwrap();
    assert_eq!(details["moved"].as_u64().unwrap() as usize, moved);
    assert_eq!(step.passes().len(), 1);

    std::fs::remove_file(tmp.path().join("view2.png")).unwrap();
    let before = s.rec.clone();
    let mut rec = s.rec.clone();
    let err = step.refine_tracks(&mut rec).unwrap_err().to_string();
    assert!(err.contains("view2.png"), "{err}");
    assert_eq!(rec, before, "a failed pass changed the model");
}

#[test]
fn with_the_median_scale_rule_the_finest_view_is_moved_to_the_median_one() {
    let tmp = tempfile::tempdir().unwrap();
    let s = setup(tmp.path());
    let mut rec = s.rec.clone();
    // View 1 is the closest (about 263 px/m, views 2 and 3 about 200): never the
    // median, so its observations become targets.
    let mut rng = Rng::new(12);
    let mut perturbed = Vec::new();
    for id in &s.textured_points {
        let el = rec.points3d[id].track[0];
        let angle = rng.uniform() * std::f64::consts::TAU;
        let r = 1.0 + rng.uniform();
        let p = &mut rec.images.get_mut(&el.image_id).unwrap().points2d[el.point2d_idx as usize];
        p.xy = [p.xy[0] + r * angle.cos(), p.xy[1] + r * angle.sin()];
        perturbed.push(el);
    }
    let before = rec.clone();
    let options = PatchRefineOptions {
        reference: ReferenceRule::MedianScale,
        ..PatchRefineOptions::default()
    };
    let stats = refine_tracks_on_patches(&mut rec, tmp.path(), &options, &|_: &str| {}).unwrap();
    println!("{stats:?}");
    let truth = |el: &TrackElement| s.truth.iter().find(|(e, _)| e == el).unwrap().1;
    // View 2 looks at the plane obliquely: the plane facing it is not the true plane,
    // so the warp's foreshortening is off and the match is biased by up to a few
    // tenths of a pixel (with view 1, fronto-parallel, the first test sees none).
    let errors: Vec<f64> = perturbed
        .iter()
        .filter(|el| xy(&rec, el) != xy(&before, el))
        .map(|el| dist(xy(&rec, el), truth(el)))
        .collect();
    assert!(errors.len() * 10 >= perturbed.len() * 9, "{stats:?}");
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let worst = errors.iter().cloned().fold(0.0, f64::max);
    println!("median rule, moved observations: mean {mean:.4} px, worst {worst:.4} px");
    assert!(
        mean < 0.1 && worst < 0.3,
        "mean {mean:.4} px, worst {worst:.4} px"
    );
    // The median of three is view 2 or view 3 (view 1 is the finest everywhere):
    // one of them is the reference and keeps its position exactly.
    for point in s.rec.points3d.values() {
        assert!(
            point.track[1..]
                .iter()
                .any(|el| xy(&rec, el) == xy(&before, el)),
            "no reference kept for point {}",
            point.point3d_id
        );
    }
}
