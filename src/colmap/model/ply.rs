//! PLY point clouds: a writer for a model's 3D points (binary little-endian, vertex
//! `x y z` as float or double plus `red green blue` as uchar — what MeshLab and
//! Open3D read) and a reader for reference clouds.
//!
//! The reader takes `ascii` and `binary_little_endian` 1.0 files whose `vertex`
//! element has `x`, `y`, `z` (any numeric type) and optionally `red`, `green`, `blue`
//! (uchar as is; float/double taken as 0..1 and scaled to 0..255). Other properties
//! and other elements (faces, lists included) are skipped. `binary_big_endian` is
//! refused with an error naming the file. Counts are checked against the bytes left.
use std::path::Path;

use super::{read_file, ModelError};
use crate::colmap::Reconstruction;
use crate::util::fs::write_file_atomically;

/// Precision of the vertex coordinates written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlyPrecision {
    /// 32-bit float x, y, z (`property float x`, MeshLab's and COLMAP's choice).
    #[value(name = "float")]
    F32,
    /// 64-bit double x, y, z (`property double x`).
    #[value(name = "double")]
    F64,
}

/// Points with optional per-point colour.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<[f64; 3]>,
    /// One colour per point when the file had `red green blue`.
    pub colors: Option<Vec<[u8; 3]>>,
}

impl PointCloud {
    /// The model's 3D points (world frame) with their colours, in id order.
    pub fn from_reconstruction(rec: &Reconstruction) -> Self {
        PointCloud {
            points: rec.points3d.values().map(|p| p.xyz).collect(),
            colors: Some(rec.points3d.values().map(|p| p.rgb).collect()),
        }
    }
}

/// The PLY bytes of `cloud` (binary little-endian); points without colour get grey.
pub fn encode_ply(cloud: &PointCloud, precision: PlyPrecision) -> Vec<u8> {
    let ty = match precision {
        PlyPrecision::F32 => "float",
        PlyPrecision::F64 => "double",
    };
    let mut buf = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by tiepoint\nelement vertex {}\n\
         property {ty} x\nproperty {ty} y\nproperty {ty} z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        cloud.points.len()
    )
    .into_bytes();
    for (i, p) in cloud.points.iter().enumerate() {
        for &c in p {
            match precision {
                PlyPrecision::F32 => buf.extend_from_slice(&(c as f32).to_le_bytes()),
                PlyPrecision::F64 => buf.extend_from_slice(&c.to_le_bytes()),
            }
        }
        let rgb = cloud
            .colors
            .as_ref()
            .and_then(|c| c.get(i).copied())
            .unwrap_or([128, 128, 128]);
        buf.extend_from_slice(&rgb);
    }
    buf
}

/// Writes `cloud` to the file `path` atomically (temporary file renamed into place);
/// an existing file is refused unless `overwrite`.
pub fn write_ply(
    path: &Path,
    cloud: &PointCloud,
    precision: PlyPrecision,
    overwrite: bool,
) -> Result<(), ModelError> {
    let bytes = encode_ply(cloud, precision);
    write_file_atomically(path, overwrite, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|source| ModelError::Write {
            path: path.to_path_buf(),
            source,
        })
    })
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }

    fn decode_le(self, b: &[u8]) -> f64 {
        match self {
            Scalar::I8 => f64::from(b[0] as i8),
            Scalar::U8 => f64::from(b[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    BinaryLe,
}

/// Reads a PLY point cloud (the `vertex` element) from `path`.
pub fn read_ply(path: &Path) -> Result<PointCloud, ModelError> {
    let data = read_file(path)?;
    parse_ply(path, &data)
}

fn invalid(path: &Path, message: String) -> ModelError {
    ModelError::Invalid {
        path: path.to_path_buf(),
        message,
    }
}

/// Parses PLY bytes; `path` only names the file in errors.
pub fn parse_ply(path: &Path, data: &[u8]) -> Result<PointCloud, ModelError> {
    let (encoding, elements, body_start) = parse_header(path, data)?;
    let vertex_idx = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| invalid(path, "no `element vertex` in the header".into()))?;
    let vertex = &elements[vertex_idx];
    let find = |n: &str| {
        vertex
            .properties
            .iter()
            .position(|p| matches!(p, Property::Scalar { name, .. } if name == n))
    };
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err(invalid(path, "the vertex element lacks x, y or z".into()));
    };
    let rgb_idx = match (find("red"), find("green"), find("blue")) {
        (Some(r), Some(g), Some(b)) => Some([r, g, b]),
        _ => None,
    };
    // Bound the allocation by the body size: every vertex takes at least one byte
    // (binary) or two characters (ascii).
    let body = &data[body_start..];
    if vertex.count > body.len() {
        return Err(ModelError::ImpossibleCount {
            path: path.to_path_buf(),
            what: "vertex".into(),
            count: vertex.count as u64,
            offset: body_start,
            available: body.len(),
            max: body.len(),
        });
    }
    let mut cloud = PointCloud {
        points: Vec::with_capacity(vertex.count),
        colors: rgb_idx.map(|_| Vec::with_capacity(vertex.count)),
    };
    let mut reader = BodyReader::new(path, encoding, data, body_start);
    let mut values: Vec<f64> = Vec::new();
    for (e_idx, element) in elements.iter().enumerate() {
        if e_idx > vertex_idx {
            break;
        }
        for row in 0..element.count {
            values.clear();
            for prop in &element.properties {
                match prop {
                    Property::Scalar { ty, .. } => {
                        values.push(reader.scalar(*ty, &element.name, row)?)
                    }
                    Property::List { count, item } => {
                        let n = reader.scalar(*count, &element.name, row)?;
                        if !(0.0..=u32::MAX as f64).contains(&n) || n.fract() != 0.0 {
                            return Err(invalid(
                                path,
                                format!("{} {row}: list length {n} is not a count", element.name),
                            ));
                        }
                        for _ in 0..n as u64 {
                            reader.scalar(*item, &element.name, row)?;
                        }
                        values.push(f64::NAN);
                    }
                }
            }
            if e_idx == vertex_idx {
                cloud.points.push([values[ix], values[iy], values[iz]]);
                if let (Some(idx), Some(colors)) = (rgb_idx, cloud.colors.as_mut()) {
                    let mut rgb = [0u8; 3];
                    for (c, &i) in rgb.iter_mut().zip(idx.iter()) {
                        let is_float = matches!(
                            vertex.properties[i],
                            Property::Scalar { ty, .. } if ty.is_float()
                        );
                        let v = if is_float {
                            values[i] * 255.0
                        } else {
                            values[i]
                        };
                        *c = v.round().clamp(0.0, 255.0) as u8;
                    }
                    colors.push(rgb);
                }
            }
        }
    }
    Ok(cloud)
}

fn parse_header(path: &Path, data: &[u8]) -> Result<(Encoding, Vec<Element>, usize), ModelError> {
    const END: &[u8] = b"end_header";
    let mut pos = 0;
    let mut lines = Vec::new();
    loop {
        let rest = &data[pos..];
        let Some(nl) = rest.iter().position(|&b| b == b'\n') else {
            return Err(invalid(path, "PLY header has no `end_header` line".into()));
        };
        let line = &rest[..nl];
        pos += nl + 1;
        let line = std::str::from_utf8(line)
            .map_err(|_| invalid(path, "PLY header is not ASCII".into()))?
            .trim_end_matches('\r')
            .trim();
        if line.as_bytes() == END {
            break;
        }
        lines.push(line.to_string());
        if lines.len() > 10_000 {
            return Err(invalid(path, "PLY header is too long".into()));
        }
    }
    if lines.first().map(String::as_str) != Some("ply") {
        return Err(invalid(path, "not a PLY file (no `ply` magic line)".into()));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(1) {
        let err = |m: String| ModelError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            message: m,
        };
        let mut tok = line.split_whitespace();
        match tok.next() {
            Some("format") => {
                let fmt = tok.next().unwrap_or("");
                let version = tok.next().unwrap_or("");
                if version != "1.0" {
                    return Err(err(format!("PLY version {version:?} is not 1.0")));
                }
                encoding = Some(match fmt {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLe,
                    other => return Err(err(format!("PLY format {other:?} is not supported"))),
                });
            }
            Some("element") => {
                let name = tok
                    .next()
                    .ok_or_else(|| err("element without a name".into()))?;
                let count = tok
                    .next()
                    .and_then(|c| c.parse::<usize>().ok())
                    .ok_or_else(|| err(format!("element {name}: bad count")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            Some("property") => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| err("property before any element".into()))?;
                let ty = tok.next().unwrap_or("");
                let prop = if ty == "list" {
                    let count = tok.next().and_then(Scalar::parse);
                    let item = tok.next().and_then(Scalar::parse);
                    match (count, item) {
                        (Some(count), Some(item)) => Property::List { count, item },
                        _ => return Err(err(format!("bad list property {line:?}"))),
                    }
                } else {
                    let ty = Scalar::parse(ty)
                        .ok_or_else(|| err(format!("unknown property type {ty:?}")))?;
                    let name = tok
                        .next()
                        .ok_or_else(|| err("property without a name".into()))?;
                    Property::Scalar {
                        name: name.to_string(),
                        ty,
                    }
                };
                element.properties.push(prop);
            }
            Some("comment") | Some("obj_info") | None => {}
            Some(other) => return Err(err(format!("unknown header keyword {other:?}"))),
        }
    }
    let encoding =
        encoding.ok_or_else(|| invalid(path, "PLY header has no `format` line".into()))?;
    Ok((encoding, elements, pos))
}

struct BodyReader<'a> {
    path: &'a Path,
    encoding: Encoding,
    data: &'a [u8],
    pos: usize,
}

impl<'a> BodyReader<'a> {
    fn new(path: &'a Path, encoding: Encoding, data: &'a [u8], pos: usize) -> Self {
        BodyReader {
            path,
            encoding,
            data,
            pos,
        }
    }

    fn scalar(&mut self, ty: Scalar, element: &str, row: usize) -> Result<f64, ModelError> {
        match self.encoding {
            Encoding::BinaryLe => {
                let n = ty.size();
                if self.data.len() - self.pos < n {
                    return Err(ModelError::Truncated {
                        path: self.path.to_path_buf(),
                        what: format!("{element} {row}"),
                        offset: self.pos,
                        needed: n,
                        available: self.data.len() - self.pos,
                    });
                }
                let v = ty.decode_le(&self.data[self.pos..self.pos + n]);
                self.pos += n;
                Ok(v)
            }
            Encoding::Ascii => {
                let rest = &self.data[self.pos..];
                let start = rest
                    .iter()
                    .position(|b| !b.is_ascii_whitespace())
                    .ok_or_else(|| ModelError::Truncated {
                        path: self.path.to_path_buf(),
                        what: format!("{element} {row}"),
                        offset: self.pos,
                        needed: 1,
                        available: 0,
                    })?;
                let len = rest[start..]
                    .iter()
                    .position(|b| b.is_ascii_whitespace())
                    .unwrap_or(rest.len() - start);
                let tok = std::str::from_utf8(&rest[start..start + len]).unwrap_or("");
                let offset = self.pos + start;
                self.pos += start + len;
                tok.parse::<f64>().map_err(|_| {
                    invalid(
                        self.path,
                        format!("{element} {row}: cannot parse {tok:?} at offset {offset}"),
                    )
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_with_faces_and_extra_properties() {
        let text = "ply\nformat ascii 1.0\ncomment x\nelement vertex 2\nproperty float x\n\
                    property float y\nproperty float z\nproperty float nx\nproperty uchar red\n\
                    property uchar green\nproperty uchar blue\nelement face 1\n\
                    property list uchar int vertex_indices\nend_header\n\
                    1 2 3 0 10 20 30\n-1.5 0 2e3 1 255 0 7\n3 0 1 1\n";
        let cloud = parse_ply(Path::new("t.ply"), text.as_bytes()).unwrap();
        assert_eq!(cloud.points, vec![[1.0, 2.0, 3.0], [-1.5, 0.0, 2000.0]]);
        assert_eq!(cloud.colors, Some(vec![[10, 20, 30], [255, 0, 7]]));
    }

    #[test]
    fn big_endian_and_truncation_are_errors() {
        let be =
            b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n";
        assert!(parse_ply(Path::new("be.ply"), be).is_err());
        let cloud = PointCloud {
            points: vec![[1.0, 2.0, 3.0]; 4],
            colors: None,
        };
        let bytes = encode_ply(&cloud, PlyPrecision::F64);
        let err = parse_ply(Path::new("cut.ply"), &bytes[..bytes.len() - 5]).unwrap_err();
        assert!(err.to_string().contains("cut.ply"), "{err}");
    }
}
