//! Cloud-to-cloud distance (the paper's Fig. 16 metric) and a PLY vertex reader.
//!
//! Decided: for every point of the evaluated cloud, the Euclidean distance to its
//! nearest neighbour in the reference cloud (exact search in a kiddo kd-tree over the
//! reference); reported as mean and population standard deviation (divided by n),
//! with median and max. Both clouds must be in the same frame (the caller aligns
//! them, e.g. by the camera-centre similarity of `eval::model`).
//!
//! The PLY reader takes `x`, `y`, `z` of the `vertex` element from `ascii`,
//! `binary_little_endian` or `binary_big_endian` files; other vertex properties are
//! skipped; elements before `vertex` may only have scalar properties; elements
//! after it are not read.
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use kiddo::{ImmutableKdTree, SquaredEuclidean};

#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a readable PLY point cloud: {message}")]
    Ply { path: PathBuf, message: String },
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

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn decode(self, bytes: &[u8], little: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let mut b = [0u8; $n];
                b.copy_from_slice(&bytes[..$n]);
                (if little {
                    <$t>::from_le_bytes(b)
                } else {
                    <$t>::from_be_bytes(b)
                }) as f64
            }};
        }
        match self {
            Self::I8 => bytes[0] as i8 as f64,
            Self::U8 => bytes[0] as f64,
            Self::I16 => num!(i16, 2),
            Self::U16 => num!(u16, 2),
            Self::I32 => num!(i32, 4),
            Self::U32 => num!(u32, 4),
            Self::F32 => num!(f32, 4),
            Self::F64 => num!(f64, 8),
        }
    }
}

struct Element {
    name: String,
    count: usize,
    /// (property name, type); `None` type marks a list property.
    properties: Vec<(String, Option<ScalarType>)>,
}

/// Reads the vertex positions of a PLY file (see the module docs).
pub fn read_ply_points(path: &Path) -> Result<Vec<[f64; 3]>, CloudError> {
    let file = std::fs::File::open(path).map_err(|source| CloudError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_ply_points_from(path, BufReader::new(file))
}

/// [`read_ply_points`] from a reader; `path` only names the source in errors.
pub fn read_ply_points_from(
    path: &Path,
    mut reader: impl BufRead,
) -> Result<Vec<[f64; 3]>, CloudError> {
    let ply_error = |message: String| CloudError::Ply {
        path: path.to_path_buf(),
        message,
    };
    let io_error = |source| CloudError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut line = String::new();
    let read_line = |reader: &mut dyn BufRead, line: &mut String| -> Result<bool, CloudError> {
        line.clear();
        let n = reader.read_line(line).map_err(io_error)?;
        Ok(n > 0)
    };
    if !read_line(&mut reader, &mut line)? || line.trim_end() != "ply" {
        return Err(ply_error("the first line is not 'ply'".into()));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        if !read_line(&mut reader, &mut line)? {
            return Err(ply_error("the header has no 'end_header'".into()));
        }
        let tokens: Vec<&str> = line.split_whitespace().collect();
        match tokens.as_slice() {
            ["end_header"] => break,
            ["format", f, _version] => {
                format = Some(match *f {
                    "ascii" => PlyFormat::Ascii,
                    "binary_little_endian" => PlyFormat::BinaryLittleEndian,
                    "binary_big_endian" => PlyFormat::BinaryBigEndian,
                    other => return Err(ply_error(format!("unknown format '{other}'"))),
                })
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| ply_error(format!("element {name} has count '{count}'")))?,
                properties: Vec::new(),
            }),
            ["property", "list", _, _, name] => elements
                .last_mut()
                .ok_or_else(|| ply_error("a property before any element".into()))?
                .properties
                .push((name.to_string(), None)),
            ["property", ty, name] => {
                let ty = ScalarType::parse(ty)
                    .ok_or_else(|| ply_error(format!("unknown property type '{ty}'")))?;
                elements
                    .last_mut()
                    .ok_or_else(|| ply_error("a property before any element".into()))?
                    .properties
                    .push((name.to_string(), Some(ty)));
            }
            _ => {
                return Err(ply_error(format!(
                    "unexpected header line '{}'",
                    line.trim_end()
                )))
            }
        }
    }
    let format = format.ok_or_else(|| ply_error("the header has no 'format' line".into()))?;
    let vertex_index = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| ply_error("no 'vertex' element".into()))?;
    for element in &elements[..=vertex_index] {
        if element.properties.iter().any(|(_, t)| t.is_none()) {
            return Err(ply_error(format!(
                "element '{}' has a list property; only scalar properties are supported up to 'vertex'",
                element.name
            )));
        }
    }
    let vertex = &elements[vertex_index];
    let find = |axis: &str| {
        vertex
            .properties
            .iter()
            .position(|(n, _)| n == axis)
            .ok_or_else(|| ply_error(format!("the vertex element has no '{axis}' property")))
    };
    let axes = [find("x")?, find("y")?, find("z")?];
    let mut points = Vec::with_capacity(vertex.count.min(1 << 24));
    match format {
        PlyFormat::Ascii => {
            let skip: usize = elements[..vertex_index].iter().map(|e| e.count).sum();
            let mut rows = 0usize;
            while rows < skip + vertex.count {
                if !read_line(&mut reader, &mut line)? {
                    return Err(ply_error(format!(
                        "the file ends after {} of {} vertices",
                        rows.saturating_sub(skip),
                        vertex.count
                    )));
                }
                if line.trim().is_empty() {
                    continue;
                }
                rows += 1;
                if rows <= skip {
                    continue;
                }
                let values: Vec<&str> = line.split_whitespace().collect();
                if values.len() < vertex.properties.len() {
                    return Err(ply_error(format!(
                        "vertex {} has {} values, expected {}",
                        rows - skip - 1,
                        values.len(),
                        vertex.properties.len()
                    )));
                }
                let mut p = [0.0; 3];
                for (k, &a) in axes.iter().enumerate() {
                    p[k] = values[a].parse().map_err(|_| {
                        ply_error(format!(
                            "vertex {}: '{}' is not a number",
                            rows - skip - 1,
                            values[a]
                        ))
                    })?;
                }
                points.push(p);
            }
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let little = format == PlyFormat::BinaryLittleEndian;
            let row_size = |e: &Element| -> usize {
                e.properties
                    .iter()
                    .map(|(_, t)| t.map_or(0, |t| t.size()))
                    .sum()
            };
            for element in &elements[..vertex_index] {
                let bytes = row_size(element) as u64 * element.count as u64;
                let copied = std::io::copy(&mut (&mut reader).take(bytes), &mut std::io::sink())
                    .map_err(io_error)?;
                if copied != bytes {
                    return Err(ply_error(format!(
                        "the file ends inside element '{}'",
                        element.name
                    )));
                }
            }
            let size = row_size(vertex);
            let mut offsets = Vec::with_capacity(vertex.properties.len());
            let mut offset = 0;
            for (_, t) in &vertex.properties {
                offsets.push(offset);
                offset += t.map_or(0, |t| t.size());
            }
            let mut row = vec![0u8; size];
            for v in 0..vertex.count {
                reader.read_exact(&mut row).map_err(|_| {
                    ply_error(format!(
                        "the file ends after {v} of {} vertices",
                        vertex.count
                    ))
                })?;
                let mut p = [0.0; 3];
                for (k, &a) in axes.iter().enumerate() {
                    let ty = vertex.properties[a].1.unwrap_or(ScalarType::F64);
                    p[k] = ty.decode(&row[offsets[a]..], little);
                }
                points.push(p);
            }
        }
    }
    Ok(points)
}
