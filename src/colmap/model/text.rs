//! COLMAP's text sparse model (`cameras.txt`, `images.txt`, `points3D.txt`), with the
//! header comments COLMAP writes.
//!
//! - `cameras.txt`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS...` (model by name).
//! - `images.txt`: two lines per image: `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`
//!   (`cam_from_world`), then `X Y POINT3D_ID` triples (COLMAP pixels, first pixel
//!   centre at 0.5; `-1` for no 3D point). The second line may be empty.
//! - `points3D.txt`: `POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...`.
//!
//! Lines starting with `#` and blank lines are skipped, except the 2D-point line that
//! follows an image line, which is always taken as is (COLMAP reads it the same way).
//! Doubles are written in the shortest form that parses back to the same bits (an
//! exponent only for very small or large magnitudes), so text round-trips exactly.
//! Image names may not hold whitespace: COLMAP's text reader splits on spaces.
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::str::FromStr;

use super::binary::{check_camera, write_bytes};
use super::{read_file, ModelError};
use crate::colmap::{Camera, CameraModel, Image, Point2D, Point3D, Reconstruction, TrackElement};

/// Formats a double so that parsing the text gives back the same bits.
pub fn format_f64(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() || (1e-5..1e16).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Reads the three `.txt` files from `dir`.
pub fn read_text(dir: &Path) -> Result<Reconstruction, ModelError> {
    Ok(Reconstruction {
        cameras: read_cameras_txt(&dir.join("cameras.txt"))?,
        images: read_images_txt(&dir.join("images.txt"))?,
        points3d: read_points3d_txt(&dir.join("points3D.txt"))?,
        extra_files: BTreeMap::new(),
    })
}

fn read_string(path: &Path) -> Result<String, ModelError> {
    let bytes = read_file(path)?;
    String::from_utf8(bytes).map_err(|e| ModelError::Invalid {
        path: path.to_path_buf(),
        message: format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
    })
}

/// Tokens of one line, with the file and line number for errors.
struct Fields<'a> {
    path: &'a Path,
    line: usize,
    tokens: std::str::SplitWhitespace<'a>,
}

impl<'a> Fields<'a> {
    fn new(path: &'a Path, line: usize, text: &'a str) -> Self {
        Fields {
            path,
            line,
            tokens: text.split_whitespace(),
        }
    }

    fn err(&self, message: String) -> ModelError {
        ModelError::Parse {
            path: self.path.to_path_buf(),
            line: self.line,
            message,
        }
    }

    fn next_str(&mut self, what: &str) -> Result<&'a str, ModelError> {
        self.tokens
            .next()
            .ok_or_else(|| self.err(format!("missing {what}")))
    }

    fn next<T: FromStr>(&mut self, what: &str) -> Result<T, ModelError> {
        let tok = self.next_str(what)?;
        tok.parse()
            .map_err(|_| self.err(format!("{what}: cannot parse {tok:?}")))
    }

    fn end(&mut self) -> Result<(), ModelError> {
        match self.tokens.next() {
            None => Ok(()),
            Some(tok) => Err(self.err(format!("unexpected extra field {tok:?}"))),
        }
    }
}

fn is_skipped(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
}

fn duplicate(path: &Path, line: usize, what: &str, id: u64) -> ModelError {
    ModelError::Parse {
        path: path.to_path_buf(),
        line,
        message: format!("{what} id {id} appears twice"),
    }
}

pub fn read_cameras_txt(path: &Path) -> Result<BTreeMap<u32, Camera>, ModelError> {
    let text = read_string(path)?;
    parse_cameras_txt(path, &text)
}

pub fn parse_cameras_txt(path: &Path, text: &str) -> Result<BTreeMap<u32, Camera>, ModelError> {
    let mut cameras = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        if is_skipped(line) {
            continue;
        }
        let mut f = Fields::new(path, i + 1, line);
        let camera_id: u32 = f.next("CAMERA_ID")?;
        let name = f.next_str("MODEL")?;
        let model = CameraModel::from_name(name).ok_or_else(|| ModelError::UnknownCameraModel {
            path: path.to_path_buf(),
            camera_id,
            model: format!("{name:?} (line {})", i + 1),
        })?;
        let width = f.next("WIDTH")?;
        let height = f.next("HEIGHT")?;
        let mut params = Vec::with_capacity(model.num_params());
        for k in 0..model.num_params() {
            params.push(f.next::<f64>(&format!("parameter {k} of {model}"))?);
        }
        f.end()?;
        let cam = Camera {
            camera_id,
            model,
            width,
            height,
            params,
        };
        if cameras.insert(camera_id, cam).is_some() {
            return Err(duplicate(path, i + 1, "camera", u64::from(camera_id)));
        }
    }
    Ok(cameras)
}

pub fn read_images_txt(path: &Path) -> Result<BTreeMap<u32, Image>, ModelError> {
    let text = read_string(path)?;
    parse_images_txt(path, &text)
}

pub fn parse_images_txt(path: &Path, text: &str) -> Result<BTreeMap<u32, Image>, ModelError> {
    let mut images = BTreeMap::new();
    let mut lines = text.lines().enumerate();
    while let Some((i, line)) = lines.next() {
        if is_skipped(line) {
            continue;
        }
        let mut f = Fields::new(path, i + 1, line);
        let image_id: u32 = f.next("IMAGE_ID")?;
        let mut qvec = [0.0; 4];
        for (q, name) in qvec.iter_mut().zip(["QW", "QX", "QY", "QZ"]) {
            *q = f.next(name)?;
        }
        let mut tvec = [0.0; 3];
        for (t, name) in tvec.iter_mut().zip(["TX", "TY", "TZ"]) {
            *t = f.next(name)?;
        }
        let camera_id = f.next("CAMERA_ID")?;
        let name = f.next_str("NAME")?.to_string();
        f.end()?;
        let Some((j, points_line)) = lines.next() else {
            return Err(ModelError::Parse {
                path: path.to_path_buf(),
                line: i + 1,
                message: format!("image {image_id}: the line of 2D points is missing"),
            });
        };
        let mut f = Fields::new(path, j + 1, points_line);
        let mut points2d = Vec::new();
        while let Some(tok) = f.tokens.next() {
            let x: f64 = tok
                .parse()
                .map_err(|_| f.err(format!("X: cannot parse {tok:?}")))?;
            let y: f64 = f.next("Y")?;
            let id: i64 = f.next("POINT3D_ID")?;
            let point3d_id = match id {
                -1 => None,
                id if id >= 0 => Some(id as u64),
                id => return Err(f.err(format!("POINT3D_ID {id} is neither -1 nor an id"))),
            };
            points2d.push(Point2D {
                xy: [x, y],
                point3d_id,
            });
        }
        let image = Image {
            image_id,
            qvec,
            tvec,
            camera_id,
            name,
            points2d,
        };
        if images.insert(image_id, image).is_some() {
            return Err(duplicate(path, i + 1, "image", u64::from(image_id)));
        }
    }
    Ok(images)
}

pub fn read_points3d_txt(path: &Path) -> Result<BTreeMap<u64, Point3D>, ModelError> {
    let text = read_string(path)?;
    parse_points3d_txt(path, &text)
}

pub fn parse_points3d_txt(path: &Path, text: &str) -> Result<BTreeMap<u64, Point3D>, ModelError> {
    let mut points = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        if is_skipped(line) {
            continue;
        }
        let mut f = Fields::new(path, i + 1, line);
        let point3d_id: u64 = f.next("POINT3D_ID")?;
        let xyz = [f.next("X")?, f.next("Y")?, f.next("Z")?];
        let rgb = [f.next("R")?, f.next("G")?, f.next("B")?];
        let error = f.next("ERROR")?;
        let mut track = Vec::new();
        while let Some(tok) = f.tokens.next() {
            let image_id: u32 = tok
                .parse()
                .map_err(|_| f.err(format!("IMAGE_ID: cannot parse {tok:?}")))?;
            let point2d_idx = f.next("POINT2D_IDX")?;
            track.push(TrackElement {
                image_id,
                point2d_idx,
            });
        }
        let point = Point3D {
            point3d_id,
            xyz,
            rgb,
            error,
            track,
        };
        if points.insert(point3d_id, point).is_some() {
            return Err(duplicate(path, i + 1, "3D point", point3d_id));
        }
    }
    Ok(points)
}

/// `cameras.txt` text.
pub fn encode_cameras_txt(
    path: &Path,
    cameras: &BTreeMap<u32, Camera>,
) -> Result<String, ModelError> {
    let mut s = String::new();
    s.push_str("# Camera list with one line of data per camera:\n");
    s.push_str("#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let _ = writeln!(s, "# Number of cameras: {}", cameras.len());
    for cam in cameras.values() {
        check_camera(path, cam)?;
        let _ = write!(
            s,
            "{} {} {} {}",
            cam.camera_id,
            cam.model.name(),
            cam.width,
            cam.height
        );
        for &p in &cam.params {
            s.push(' ');
            s.push_str(&format_f64(p));
        }
        s.push('\n');
    }
    Ok(s)
}

/// Mean number of 2D points with a 3D point per image (COLMAP's header figure).
fn mean_observations_per_image(images: &BTreeMap<u32, Image>) -> f64 {
    if images.is_empty() {
        return 0.0;
    }
    let obs: usize = images
        .values()
        .map(|im| {
            im.points2d
                .iter()
                .filter(|p| p.point3d_id.is_some())
                .count()
        })
        .sum();
    obs as f64 / images.len() as f64
}

/// `images.txt` text. Fails on a name that is empty or holds whitespace.
pub fn encode_images_txt(path: &Path, images: &BTreeMap<u32, Image>) -> Result<String, ModelError> {
    let mut s = String::new();
    s.push_str("# Image list with two lines of data per image:\n");
    s.push_str("#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n");
    s.push_str("#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let _ = writeln!(
        s,
        "# Number of images: {}, mean observations per image: {}",
        images.len(),
        mean_observations_per_image(images)
    );
    for img in images.values() {
        if img.name.is_empty() || img.name.chars().any(char::is_whitespace) {
            return Err(ModelError::Invalid {
                path: path.to_path_buf(),
                message: format!(
                    "image {}: name {:?} is empty or holds whitespace, which COLMAP's text \
                     format cannot store (write the binary format instead)",
                    img.image_id, img.name
                ),
            });
        }
        let _ = write!(s, "{}", img.image_id);
        for &v in img.qvec.iter().chain(img.tvec.iter()) {
            s.push(' ');
            s.push_str(&format_f64(v));
        }
        let _ = writeln!(s, " {} {}", img.camera_id, img.name);
        let mut first = true;
        for p in &img.points2d {
            if !first {
                s.push(' ');
            }
            first = false;
            s.push_str(&format_f64(p.xy[0]));
            s.push(' ');
            s.push_str(&format_f64(p.xy[1]));
            match p.point3d_id {
                Some(id) => {
                    let _ = write!(s, " {id}");
                }
                None => s.push_str(" -1"),
            }
        }
        s.push('\n');
    }
    Ok(s)
}

/// `points3D.txt` text.
pub fn encode_points3d_txt(points: &BTreeMap<u64, Point3D>) -> String {
    let mut s = String::new();
    s.push_str("# 3D point list with one line of data per point:\n");
    s.push_str("#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    let mean_track = if points.is_empty() {
        0.0
    } else {
        points.values().map(|p| p.track.len()).sum::<usize>() as f64 / points.len() as f64
    };
    let _ = writeln!(
        s,
        "# Number of points: {}, mean track length: {}",
        points.len(),
        mean_track
    );
    for p in points.values() {
        let _ = write!(s, "{}", p.point3d_id);
        for &x in &p.xyz {
            s.push(' ');
            s.push_str(&format_f64(x));
        }
        let _ = write!(
            s,
            " {} {} {} {}",
            p.rgb[0],
            p.rgb[1],
            p.rgb[2],
            format_f64(p.error)
        );
        for el in &p.track {
            let _ = write!(s, " {} {}", el.image_id, el.point2d_idx);
        }
        s.push('\n');
    }
    s
}

/// Writes the three `.txt` files into the existing folder `dir` (not atomic by itself:
/// see [`super::write_model`]).
pub fn write_text(rec: &Reconstruction, dir: &Path) -> Result<(), ModelError> {
    let cameras_path = dir.join("cameras.txt");
    let images_path = dir.join("images.txt");
    let cameras = encode_cameras_txt(&cameras_path, &rec.cameras)?;
    let images = encode_images_txt(&images_path, &rec.images)?;
    let points = encode_points3d_txt(&rec.points3d);
    write_bytes(cameras_path, cameras.as_bytes())?;
    write_bytes(images_path, images.as_bytes())?;
    write_bytes(dir.join("points3D.txt"), points.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubles_round_trip_through_text() {
        let values = [
            0.0,
            -0.0,
            1.0,
            0.1,
            1.0 / 3.0,
            -2.5e-7,
            6.02214076e23,
            f64::MIN_POSITIVE,
            f64::MAX,
            5e-324,
            1234567.8901234567,
        ];
        for v in values {
            let s = format_f64(v);
            let back: f64 = s.parse().unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{v} -> {s}");
        }
    }

    #[test]
    fn empty_points_line_and_invalid_point_id() {
        let text = "# c\n1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 0 0 0 1 b.png\n0.5 1.5 -1 2 3 7\n";
        let images = parse_images_txt(Path::new("images.txt"), text).unwrap();
        assert!(images[&1].points2d.is_empty());
        assert_eq!(images[&2].points2d.len(), 2);
        assert_eq!(images[&2].points2d[0].point3d_id, None);
        assert_eq!(images[&2].points2d[1].point3d_id, Some(7));
    }
}
