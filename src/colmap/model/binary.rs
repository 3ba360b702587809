//! COLMAP 3.8's binary sparse model, all little-endian:
//!
//! - `cameras.bin`: u64 count; per camera: u32 camera_id, i32 model_id, u64 width,
//!   u64 height, f64 params[num_params(model)].
//! - `images.bin`: u64 count; per image: u32 image_id, f64 qvec[4] (w, x, y, z),
//!   f64 tvec[3] (both of `cam_from_world`), u32 camera_id, name bytes ending in NUL,
//!   u64 num_points2D; per point: f64 x, f64 y (COLMAP pixels, first pixel centre at
//!   0.5), u64 point3D_id (2^64 − 1 for none).
//! - `points3D.bin`: u64 count; per point: u64 point3D_id, f64 xyz[3], u8 rgb[3],
//!   f64 error, u64 track_length; per element: u32 image_id, u32 point2D_idx.
//!
//! Doubles are copied bit for bit. Counts are checked against the bytes left before
//! anything is allocated.
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::{read_file, ModelError};
use crate::colmap::reconstruction::INVALID_POINT3D_ID;
use crate::colmap::{Camera, CameraModel, Image, Point2D, Point3D, Reconstruction, TrackElement};

/// A bounds-checked little-endian cursor over a whole file.
struct Cursor<'a> {
    path: &'a Path,
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(path: &'a Path, data: &'a [u8]) -> Self {
        Cursor { path, data, pos: 0 }
    }

    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn take(&mut self, n: usize, what: &dyn Fn() -> String) -> Result<&'a [u8], ModelError> {
        if self.remaining() < n {
            return Err(ModelError::Truncated {
                path: self.path.to_path_buf(),
                what: what(),
                offset: self.pos,
                needed: n,
                available: self.remaining(),
            });
        }
        let bytes = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    fn array<const N: usize>(&mut self, what: &dyn Fn() -> String) -> Result<[u8; N], ModelError> {
        let bytes = self.take(N, what)?;
        let mut out = [0u8; N];
        out.copy_from_slice(bytes);
        Ok(out)
    }

    fn u8(&mut self, what: &dyn Fn() -> String) -> Result<u8, ModelError> {
        Ok(self.array::<1>(what)?[0])
    }
    fn u32(&mut self, what: &dyn Fn() -> String) -> Result<u32, ModelError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    fn i32(&mut self, what: &dyn Fn() -> String) -> Result<i32, ModelError> {
        Ok(i32::from_le_bytes(self.array(what)?))
    }
    fn u64(&mut self, what: &dyn Fn() -> String) -> Result<u64, ModelError> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }
    fn f64(&mut self, what: &dyn Fn() -> String) -> Result<f64, ModelError> {
        Ok(f64::from_le_bytes(self.array(what)?))
    }
    fn f64s<const N: usize>(&mut self, what: &dyn Fn() -> String) -> Result<[f64; N], ModelError> {
        let mut out = [0.0; N];
        for v in out.iter_mut() {
            *v = self.f64(what)?;
        }
        Ok(out)
    }

    /// Reads a count and checks that the bytes left can hold `count` records of at
    /// least `min_record` bytes each.
    fn count(&mut self, what: &dyn Fn() -> String, min_record: usize) -> Result<usize, ModelError> {
        let offset = self.pos;
        let count = self.u64(what)?;
        let max = self.remaining() / min_record.max(1);
        if count > max as u64 {
            return Err(ModelError::ImpossibleCount {
                path: self.path.to_path_buf(),
                what: what(),
                count,
                offset,
                available: self.remaining(),
                max,
            });
        }
        Ok(count as usize)
    }

    /// A NUL-terminated UTF-8 string.
    fn c_string(&mut self, what: &dyn Fn() -> String) -> Result<String, ModelError> {
        let rest = &self.data[self.pos..];
        let Some(len) = rest.iter().position(|&b| b == 0) else {
            return Err(ModelError::Truncated {
                path: self.path.to_path_buf(),
                what: format!("{} (no terminating NUL)", what()),
                offset: self.pos,
                needed: rest.len() + 1,
                available: rest.len(),
            });
        };
        let offset = self.pos;
        let text = std::str::from_utf8(&rest[..len]).map_err(|_| ModelError::Invalid {
            path: self.path.to_path_buf(),
            message: format!("{} at offset {offset} is not UTF-8", what()),
        })?;
        self.pos += len + 1;
        Ok(text.to_string())
    }

    fn finish(&self) -> Result<(), ModelError> {
        if self.remaining() != 0 {
            return Err(ModelError::Invalid {
                path: self.path.to_path_buf(),
                message: format!(
                    "{} unexpected bytes after the last record (offset {})",
                    self.remaining(),
                    self.pos
                ),
            });
        }
        Ok(())
    }
}

fn duplicate(path: &Path, what: &str, id: u64) -> ModelError {
    ModelError::Invalid {
        path: path.to_path_buf(),
        message: format!("{what} id {id} appears twice"),
    }
}

/// Reads `cameras.bin`, `images.bin`, `points3D.bin` from `dir`.
pub fn read_binary(dir: &Path) -> Result<Reconstruction, ModelError> {
    Ok(Reconstruction {
        cameras: read_cameras_bin(&dir.join("cameras.bin"))?,
        images: read_images_bin(&dir.join("images.bin"))?,
        points3d: read_points3d_bin(&dir.join("points3D.bin"))?,
        extra_files: BTreeMap::new(),
    })
}

pub fn read_cameras_bin(path: &Path) -> Result<BTreeMap<u32, Camera>, ModelError> {
    let data = read_file(path)?;
    parse_cameras_bin(path, &data)
}

pub fn parse_cameras_bin(path: &Path, data: &[u8]) -> Result<BTreeMap<u32, Camera>, ModelError> {
    let mut cur = Cursor::new(path, data);
    // Smallest camera record: id, model, width, height and two parameters.
    let n = cur.count(&|| "camera".to_string(), 4 + 4 + 8 + 8 + 16)?;
    let mut cameras = BTreeMap::new();
    for i in 0..n {
        let what = || format!("camera record {i}");
        let camera_id = cur.u32(&what)?;
        let model_id = cur.i32(&what)?;
        let model = CameraModel::from_id(i64::from(model_id)).ok_or_else(|| {
            ModelError::UnknownCameraModel {
                path: path.to_path_buf(),
                camera_id,
                model: format!("id {model_id}"),
            }
        })?;
        let width = cur.u64(&what)?;
        let height = cur.u64(&what)?;
        let what = || format!("parameters of camera {camera_id} ({model})");
        let mut params = Vec::with_capacity(model.num_params());
        for _ in 0..model.num_params() {
            params.push(cur.f64(&what)?);
        }
        let camera = Camera {
            camera_id,
            model,
            width,
            height,
            params,
        };
        if cameras.insert(camera_id, camera).is_some() {
            return Err(duplicate(path, "camera", u64::from(camera_id)));
        }
    }
    cur.finish()?;
    Ok(cameras)
}

pub fn read_images_bin(path: &Path) -> Result<BTreeMap<u32, Image>, ModelError> {
    let data = read_file(path)?;
    parse_images_bin(path, &data)
}

pub fn parse_images_bin(path: &Path, data: &[u8]) -> Result<BTreeMap<u32, Image>, ModelError> {
    let mut cur = Cursor::new(path, data);
    // Smallest image record: id, qvec, tvec, camera id, NUL, point count.
    let n = cur.count(&|| "image".to_string(), 4 + 56 + 4 + 1 + 8)?;
    let mut images = BTreeMap::new();
    for i in 0..n {
        let what = || format!("image record {i}");
        let image_id = cur.u32(&what)?;
        let what = || format!("image {image_id}");
        let qvec = cur.f64s::<4>(&what)?;
        let tvec = cur.f64s::<3>(&what)?;
        let camera_id = cur.u32(&what)?;
        let name = cur.c_string(&|| format!("name of image {image_id}"))?;
        let what = || format!("2D points of image {image_id}");
        let num_points = cur.count(&what, 24)?;
        let mut points2d = Vec::with_capacity(num_points);
        for _ in 0..num_points {
            let xy = cur.f64s::<2>(&what)?;
            let id = cur.u64(&what)?;
            points2d.push(Point2D {
                xy,
                point3d_id: (id != INVALID_POINT3D_ID).then_some(id),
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
            return Err(duplicate(path, "image", u64::from(image_id)));
        }
    }
    cur.finish()?;
    Ok(images)
}

pub fn read_points3d_bin(path: &Path) -> Result<BTreeMap<u64, Point3D>, ModelError> {
    let data = read_file(path)?;
    parse_points3d_bin(path, &data)
}

pub fn parse_points3d_bin(path: &Path, data: &[u8]) -> Result<BTreeMap<u64, Point3D>, ModelError> {
    let mut cur = Cursor::new(path, data);
    // Smallest point record: id, xyz, rgb, error, track length.
    let n = cur.count(&|| "3D point".to_string(), 8 + 24 + 3 + 8 + 8)?;
    let mut points = BTreeMap::new();
    for i in 0..n {
        let what = || format!("3D point record {i}");
        let point3d_id = cur.u64(&what)?;
        let what = || format!("3D point {point3d_id}");
        let xyz = cur.f64s::<3>(&what)?;
        let rgb = [cur.u8(&what)?, cur.u8(&what)?, cur.u8(&what)?];
        let error = cur.f64(&what)?;
        let what = || format!("track of 3D point {point3d_id}");
        let len = cur.count(&what, 8)?;
        let mut track = Vec::with_capacity(len);
        for _ in 0..len {
            track.push(TrackElement {
                image_id: cur.u32(&what)?,
                point2d_idx: cur.u32(&what)?,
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
            return Err(duplicate(path, "3D point", point3d_id));
        }
    }
    cur.finish()?;
    Ok(points)
}

fn put_u32(buf: &mut Vec<u8>, v: u32) {
    buf.extend_from_slice(&v.to_le_bytes());
}
fn put_u64(buf: &mut Vec<u8>, v: u64) {
    buf.extend_from_slice(&v.to_le_bytes());
}
fn put_f64(buf: &mut Vec<u8>, v: f64) {
    buf.extend_from_slice(&v.to_le_bytes());
}

/// `cameras.bin` bytes. Fails when a camera's parameter count does not match its model.
pub fn encode_cameras_bin(
    path: &Path,
    cameras: &BTreeMap<u32, Camera>,
) -> Result<Vec<u8>, ModelError> {
    let mut buf = Vec::new();
    put_u64(&mut buf, cameras.len() as u64);
    for cam in cameras.values() {
        check_camera(path, cam)?;
        put_u32(&mut buf, cam.camera_id);
        buf.extend_from_slice(&cam.model.id().to_le_bytes());
        put_u64(&mut buf, cam.width);
        put_u64(&mut buf, cam.height);
        for &p in &cam.params {
            put_f64(&mut buf, p);
        }
    }
    Ok(buf)
}

pub(crate) fn check_camera(path: &Path, cam: &Camera) -> Result<(), ModelError> {
    if cam.params.len() != cam.model.num_params() {
        return Err(ModelError::Invalid {
            path: path.to_path_buf(),
            message: format!(
                "camera {} ({}) has {} parameters, the model takes {}",
                cam.camera_id,
                cam.model,
                cam.params.len(),
                cam.model.num_params()
            ),
        });
    }
    Ok(())
}

/// `images.bin` bytes. Fails on a name holding a NUL byte.
pub fn encode_images_bin(
    path: &Path,
    images: &BTreeMap<u32, Image>,
) -> Result<Vec<u8>, ModelError> {
    let mut buf = Vec::new();
    put_u64(&mut buf, images.len() as u64);
    for img in images.values() {
        if img.name.as_bytes().contains(&0) {
            return Err(ModelError::Invalid {
                path: path.to_path_buf(),
                message: format!(
                    "image {}: name {:?} holds a NUL byte",
                    img.image_id, img.name
                ),
            });
        }
        put_u32(&mut buf, img.image_id);
        for &q in &img.qvec {
            put_f64(&mut buf, q);
        }
        for &t in &img.tvec {
            put_f64(&mut buf, t);
        }
        put_u32(&mut buf, img.camera_id);
        buf.extend_from_slice(img.name.as_bytes());
        buf.push(0);
        put_u64(&mut buf, img.points2d.len() as u64);
        for p in &img.points2d {
            put_f64(&mut buf, p.xy[0]);
            put_f64(&mut buf, p.xy[1]);
            put_u64(&mut buf, p.point3d_id.unwrap_or(INVALID_POINT3D_ID));
        }
    }
    Ok(buf)
}

/// `points3D.bin` bytes.
pub fn encode_points3d_bin(points: &BTreeMap<u64, Point3D>) -> Vec<u8> {
    let mut buf = Vec::new();
    put_u64(&mut buf, points.len() as u64);
    for p in points.values() {
        put_u64(&mut buf, p.point3d_id);
        for &x in &p.xyz {
            put_f64(&mut buf, x);
        }
        buf.extend_from_slice(&p.rgb);
        put_f64(&mut buf, p.error);
        put_u64(&mut buf, p.track.len() as u64);
        for el in &p.track {
            put_u32(&mut buf, el.image_id);
            put_u32(&mut buf, el.point2d_idx);
        }
    }
    buf
}

pub(crate) fn write_bytes(path: PathBuf, bytes: &[u8]) -> Result<(), ModelError> {
    let result = std::fs::File::create(&path).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    result.map_err(|source| ModelError::Write { path, source })
}

/// Writes the three `.bin` files into the existing folder `dir` (not atomic by itself:
/// see [`super::write_model`]).
pub fn write_binary(rec: &Reconstruction, dir: &Path) -> Result<(), ModelError> {
    let cameras_path = dir.join("cameras.bin");
    let images_path = dir.join("images.bin");
    let cameras = encode_cameras_bin(&cameras_path, &rec.cameras)?;
    let images = encode_images_bin(&images_path, &rec.images)?;
    let points = encode_points3d_bin(&rec.points3d);
    write_bytes(cameras_path, &cameras)?;
    write_bytes(images_path, &images)?;
    write_bytes(dir.join("points3D.bin"), &points)?;
    Ok(())
}
