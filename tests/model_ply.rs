//! PLY export and import: tiepoint's writer (header checked line by line, read back by
//! tiepoint's reader), and tiepoint's reader on the PLY that COLMAP 3.8 itself exports
//! (`colmap model_converter --output_type PLY`) and on a hand-written ASCII file.
mod support;

use support::model::synthetic_model;
use support::{colmap, path_str, run_colmap, tiepoint};
use tiepoint::colmap::camera_models::ALL_MODELS;
use tiepoint::colmap::model::ply::read_ply;
use tiepoint::colmap::model::{write_model, ModelFormat};

fn header_lines(bytes: &[u8]) -> Vec<String> {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("end_header")
        + 11;
    String::from_utf8(bytes[..end].to_vec())
        .unwrap()
        .lines()
        .map(String::from)
        .collect()
}

#[test]
fn ply_round_trip_float_and_double() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("model");
    let rec = synthetic_model(5, &ALL_MODELS[..3], 3, 40, 0.5);
    write_model(&rec, &dir, ModelFormat::Binary, false).unwrap();
    for (coords, ty) in [("float", "float"), ("double", "double")] {
        let out = root.path().join(format!("points_{coords}.ply"));
        let res = tiepoint(&[
            "model_convert",
            "--input_path",
            path_str(&dir),
            "--output_path",
            path_str(&out),
            "--output_type",
            "PLY",
            "--ply_coordinates",
            coords,
        ]);
        assert!(
            res.status.success(),
            "{}",
            String::from_utf8_lossy(&res.stderr)
        );
        let bytes = std::fs::read(&out).unwrap();
        let header = header_lines(&bytes);
        let expected = [
            "ply".to_string(),
            "format binary_little_endian 1.0".to_string(),
            "comment written by tiepoint".to_string(),
            format!("element vertex {}", rec.points3d.len()),
            format!("property {ty} x"),
            format!("property {ty} y"),
            format!("property {ty} z"),
            "property uchar red".to_string(),
            "property uchar green".to_string(),
            "property uchar blue".to_string(),
            "end_header".to_string(),
        ];
        assert_eq!(header, expected);
        let width = if ty == "float" { 4 } else { 8 };
        let header_len: usize = header.iter().map(|l| l.len() + 1).sum();
        assert_eq!(
            bytes.len(),
            header_len + rec.points3d.len() * (3 * width + 3)
        );
        let cloud = read_ply(&out).unwrap();
        assert_eq!(cloud.points.len(), rec.points3d.len());
        let colors = cloud.colors.as_ref().unwrap();
        for ((p, q), c) in rec.points3d.values().zip(&cloud.points).zip(colors) {
            for k in 0..3 {
                let want = if ty == "float" {
                    p.xyz[k] as f32 as f64
                } else {
                    p.xyz[k]
                };
                assert_eq!(q[k].to_bits(), want.to_bits());
            }
            assert_eq!(*c, p.rgb);
        }
        // An existing file is not replaced without --overwrite.
        let res = tiepoint(&[
            "model_convert",
            "--input_path",
            path_str(&dir),
            "--output_path",
            path_str(&out),
            "--output_type",
            "PLY",
        ]);
        assert_eq!(res.status.code(), Some(2));
        assert_eq!(std::fs::read(&out).unwrap(), bytes);
    }
    // A folder as output receives points3D.ply.
    let folder = root.path().join("ply_folder");
    let res = tiepoint(&[
        "model_convert",
        "--input_path",
        path_str(&dir),
        "--output_path",
        path_str(&folder),
        "--output_type",
        "PLY",
    ]);
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert_eq!(
        read_ply(&folder.join("points3D.ply")).unwrap().points.len(),
        rec.points3d.len()
    );
}

#[test]
fn reads_the_ply_colmap_exports() {
    let Some(colmap) = colmap() else { return };
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("model");
    let rec = synthetic_model(6, &ALL_MODELS[..2], 2, 60, 0.5);
    write_model(&rec, &dir, ModelFormat::Binary, false).unwrap();
    let ply = root.path().join("colmap.ply");
    run_colmap(
        &colmap,
        &[
            "model_converter",
            "--input_path",
            path_str(&dir),
            "--output_path",
            path_str(&ply),
            "--output_type",
            "PLY",
        ],
    );
    let cloud = read_ply(&ply).unwrap();
    assert_eq!(cloud.points.len(), rec.points3d.len());
    // COLMAP's export order is its own: compare as sorted sets of (xyz as f32, rgb).
    let key = |p: [f64; 3], c: [u8; 3]| {
        (
            (p[0] as f32).to_bits(),
            (p[1] as f32).to_bits(),
            (p[2] as f32).to_bits(),
            c,
        )
    };
    let mut ours: Vec<_> = rec.points3d.values().map(|p| key(p.xyz, p.rgb)).collect();
    let mut theirs: Vec<_> = cloud
        .points
        .iter()
        .zip(cloud.colors.unwrap())
        .map(|(p, c)| key(*p, c))
        .collect();
    ours.sort();
    theirs.sort();
    assert_eq!(ours, theirs);
}

#[test]
fn reads_ascii_ply_with_normals_and_faces() {
    let root = tempfile::tempdir().unwrap();
    let path = root.path().join("ref.ply");
    std::fs::write(
        &path,
        "ply\r\nformat ascii 1.0\r\nelement vertex 3\r\nproperty double x\r\nproperty double y\r\n\
         property double z\r\nproperty float nx\r\nproperty float ny\r\nproperty float nz\r\n\
         element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
         0.125 -2 3e2 0 0 1\r\n1 1 1 0 1 0\r\n-0.5 0.25 7 1 0 0\r\n3 0 1 2\r\n",
    )
    .unwrap();
    let cloud = read_ply(&path).unwrap();
    assert_eq!(
        cloud.points,
        vec![[0.125, -2.0, 300.0], [1.0, 1.0, 1.0], [-0.5, 0.25, 7.0]]
    );
    assert_eq!(cloud.colors, None);
}
