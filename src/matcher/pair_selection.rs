//! Which image pairs to match (`--pairs`).
//!
//! - `exhaustive` (default): every unordered pair.
//! - `sequential:N`: each image with the next N in name order (video frames).
//! - `spatial:N`: each image with its N nearest neighbours by position: the pose
//!   prior position (`prior_tx/ty/tz`) of the database's `images` row, taken as
//!   Cartesian metres, when every image has one; else the EXIF GPS of the JPEGs
//!   (`matcher::exif::read_jpeg_gps`) in metres east, north and up of the first image
//!   with GPS ([`gps_to_enu`]), when every image has that. The two sources are never
//!   mixed (their frames differ); an image with neither is an error naming it.
//! - `retrieval:N`: each image with its N most similar images by a global descriptor
//!   of its XFeat features (`matcher::retrieval`), given by the caller as a
//!   [`Retriever`].
//! - `database:OTHER.db`: the pairs with at least [`MIN_DATABASE_INLIERS`] inliers in
//!   `two_view_geometries` of another COLMAP database (e.g. a SIFT run, the paper's
//!   protocol), matched by image name. OTHER.db is opened read-only and never written.
//! - anything else is the path of a text file, one `name1 name2` per line (COLMAP's
//!   and hloc's format); blank lines and lines starting with `#` are skipped.
//!
//! - `A+B+…`: the union of the pairs of each term (e.g. `retrieval:20+spatial:10`). `+`
//!   rather than `,`: file names hold commas more often than plus signs, and a value
//!   that names an existing file is read as that file even when it holds a `+`.
//!
//! Pairs are unordered, returned as `(i, j)` indices into the image list with `i < j`,
//! sorted and without duplicates; a pair of an image with itself is dropped. Names of a
//! pair source that are not in the image list are returned as notices (the caller names
//! them on stderr) rather than failing the run.
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::str::FromStr;

use thiserror::Error;

use crate::colmap::database::{Database, DatabaseError};

/// A pair of another database counts with at least this many inliers (COLMAP's
/// mapper's own minimum, `min_num_matches = 15`).
pub const MIN_DATABASE_INLIERS: usize = crate::colmap::MAPPER_MIN_NUM_MATCHES;

/// A `--pairs` value.
#[derive(Clone, Debug, PartialEq)]
pub enum PairSpec {
    Exhaustive,
    Sequential(usize),
    Spatial(usize),
    Retrieval(usize),
    Database(PathBuf),
    File(PathBuf),
    /// The union of the terms' pairs (`A+B`; never nested, at least two terms).
    Union(Vec<PairSpec>),
}

impl PairSpec {
    /// The terms of the spec: its own for a union, else itself.
    pub fn terms(&self) -> &[PairSpec] {
        match self {
            PairSpec::Union(terms) => terms,
            one => std::slice::from_ref(one),
        }
    }

    /// Whether some term needs image positions (`spatial:N`).
    pub fn needs_positions(&self) -> bool {
        self.terms()
            .iter()
            .any(|t| matches!(t, PairSpec::Spatial(_)))
    }

    /// Whether some term needs the images' features (`retrieval:N`).
    pub fn needs_retrieval(&self) -> bool {
        self.terms()
            .iter()
            .any(|t| matches!(t, PairSpec::Retrieval(_)))
    }
}

/// The pairs of `retrieval:N`: each image with its `n` most similar ones (canonical),
/// over the images of the [`make_pairs_with`] call, in their order.
pub trait Retriever {
    fn retrieve(&self, n: usize) -> Result<PairList, PairsError>;
}

#[derive(Debug, Error)]
pub enum PairsError {
    #[error("--pairs {value}: {reason}")]
    BadSpec { value: String, reason: String },
    #[error("pairs file {}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("pairs file {}, line {line}: expected `name1 name2`, got {text:?}", path.display())]
    BadLine {
        path: PathBuf,
        line: usize,
        text: String,
    },
    #[error("pairs database {}: {source}", path.display())]
    Database {
        path: PathBuf,
        #[source]
        source: Box<DatabaseError>,
    },
    #[error("spatial pairs need a position for every image, all from one source (pose prior positions in the database, else EXIF GPS of the JPEGs); {name} has neither a pose prior position nor EXIF GPS")]
    NoPosition { name: String },
    #[error("spatial pairs take every position from one source: {database} has a pose prior position in the database but no EXIF GPS, {exif} EXIF GPS but no database position")]
    MixedPositions { database: String, exif: String },
    #[error("--pairs retrieval:N needs the images' features, which this caller does not give")]
    NoRetriever,
}

impl FromStr for PairSpec {
    type Err = PairsError;

    fn from_str(value: &str) -> Result<Self, Self::Err> {
        if value.contains('+') && !Path::new(value).is_file() {
            let terms = value
                .split('+')
                .map(|t| {
                    if t.is_empty() {
                        return Err(PairsError::BadSpec {
                            value: value.to_owned(),
                            reason: "an empty term between `+` signs".to_owned(),
                        });
                    }
                    parse_term(t)
                })
                .collect::<Result<Vec<_>, _>>()?;
            return Ok(PairSpec::Union(terms));
        }
        parse_term(value)
    }
}

/// One term of a `--pairs` value (no `+`).
fn parse_term(value: &str) -> Result<PairSpec, PairsError> {
    let bad = |reason: &str| PairsError::BadSpec {
        value: value.to_owned(),
        reason: reason.to_owned(),
    };
    let count = |n: &str| -> Result<usize, PairsError> {
        match n.parse::<usize>() {
            Ok(n) if n > 0 => Ok(n),
            _ => Err(bad("N must be a positive whole number")),
        }
    };
    if value == "exhaustive" {
        return Ok(PairSpec::Exhaustive);
    }
    if let Some(n) = value.strip_prefix("sequential:") {
        return Ok(PairSpec::Sequential(count(n)?));
    }
    if let Some(n) = value.strip_prefix("spatial:") {
        return Ok(PairSpec::Spatial(count(n)?));
    }
    if let Some(n) = value.strip_prefix("retrieval:") {
        return Ok(PairSpec::Retrieval(count(n)?));
    }
    if let Some(p) = value.strip_prefix("database:") {
        if p.is_empty() {
            return Err(bad("database: needs the path of a COLMAP database"));
        }
        return Ok(PairSpec::Database(PathBuf::from(p)));
    }
    if value.is_empty() {
        return Err(bad(
                "expected exhaustive, sequential:N, spatial:N, retrieval:N, database:PATH, a pairs file, or terms joined by +",
            ));
    }
    Ok(PairSpec::File(PathBuf::from(value)))
}

/// An image a pair may use.
#[derive(Clone, Debug, PartialEq)]
pub struct PairImage {
    /// Name in the database (path relative to the image folder).
    pub name: String,
    /// Position for `spatial:N` (metres, any Cartesian frame), when known.
    pub position: Option<[f64; 3]>,
}

/// The pairs chosen and the notices about names not in the image list.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PairList {
    pub pairs: Vec<(usize, usize)>,
    pub notices: Vec<String>,
}

/// Pairs as `(i, j)` with `i < j`, sorted, without duplicates or self-pairs.
pub(crate) fn canonical(pairs: impl IntoIterator<Item = (usize, usize)>) -> Vec<(usize, usize)> {
    pairs
        .into_iter()
        .filter(|(i, j)| i != j)
        .map(|(i, j)| (i.min(j), i.max(j)))
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect()
}

/// Every unordered pair.
pub fn exhaustive(n: usize) -> Vec<(usize, usize)> {
    canonical((0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j))))
}

/// Each image with the next `overlap` images in the list's order.
pub fn sequential(n: usize, overlap: usize) -> Vec<(usize, usize)> {
    canonical((0..n).flat_map(|i| (i + 1..n.min(i + 1 + overlap)).map(move |j| (i, j))))
}

/// Each image with its `neighbours` nearest by position (ties by index).
pub fn spatial(images: &[PairImage], neighbours: usize) -> Result<Vec<(usize, usize)>, PairsError> {
    let positions: Vec<[f64; 3]> = images
        .iter()
        .map(|im| {
            im.position
                .filter(|p| p.iter().all(|v| v.is_finite()))
                .ok_or_else(|| PairsError::NoPosition {
                    name: im.name.clone(),
                })
        })
        .collect::<Result<_, _>>()?;
    let mut out = Vec::new();
    for (i, p) in positions.iter().enumerate() {
        let mut others: Vec<(f64, usize)> = positions
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(j, q)| {
                let d: f64 = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum();
                (d, j)
            })
            .collect();
        others.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out.extend(others.iter().take(neighbours).map(|&(_, j)| (i, j)));
    }
    Ok(canonical(out))
}

/// WGS84 latitude, longitude (degrees) and altitude (metres) to Earth-centred,
/// Earth-fixed metres.
pub fn gps_to_ecef(latitude_deg: f64, longitude_deg: f64, altitude_m: f64) -> [f64; 3] {
    const A: f64 = 6_378_137.0;
    const F: f64 = 1.0 / 298.257_223_563;
    let e2 = F * (2.0 - F);
    let (lat, lon) = (latitude_deg.to_radians(), longitude_deg.to_radians());
    let n = A / (1.0 - e2 * lat.sin().powi(2)).sqrt();
    [
        (n + altitude_m) * lat.cos() * lon.cos(),
        (n + altitude_m) * lat.cos() * lon.sin(),
        (n * (1.0 - e2) + altitude_m) * lat.sin(),
    ]
}

/// WGS84 positions (latitude, longitude in degrees, altitude in metres) in metres
/// east, north and up of the first one: each point's ECEF offset from the first,
/// turned into the first point's local tangent frame (exact, no flat-earth step).
pub fn gps_to_enu(points: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let Some(origin) = points.first() else {
        return Vec::new();
    };
    let o = gps_to_ecef(origin[0], origin[1], origin[2]);
    let (lat, lon) = (origin[0].to_radians(), origin[1].to_radians());
    let (sl, cl, so, co) = (lat.sin(), lat.cos(), lon.sin(), lon.cos());
    points
        .iter()
        .map(|p| {
            let e = gps_to_ecef(p[0], p[1], p[2]);
            let d = [e[0] - o[0], e[1] - o[1], e[2] - o[2]];
            [
                -so * d[0] + co * d[1],
                -sl * co * d[0] - sl * so * d[1] + cl * d[2],
                cl * co * d[0] + cl * so * d[1] + sl * d[2],
            ]
        })
        .collect()
}

fn index_by_name(images: &[PairImage]) -> HashMap<&str, usize> {
    images
        .iter()
        .enumerate()
        .map(|(i, im)| (im.name.as_str(), i))
        .collect()
}

/// Pairs named in a text file of `name1 name2` lines.
pub fn from_file(path: &Path, images: &[PairImage]) -> Result<PairList, PairsError> {
    let text = std::fs::read_to_string(path).map_err(|source| PairsError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let index = index_by_name(images);
    let mut list = PairList::default();
    let mut raw = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_whitespace();
        let (Some(a), Some(b)) = (words.next(), words.next()) else {
            return Err(PairsError::BadLine {
                path: path.to_path_buf(),
                line: n + 1,
                text: line.to_owned(),
            });
        };
        match (index.get(a), index.get(b)) {
            (Some(&i), Some(&j)) => raw.push((i, j)),
            _ => {
                for name in [a, b] {
                    if !index.contains_key(name) {
                        list.notices.push(format!(
                            "{}, line {}: image {name} is not among the images to match; pair skipped",
                            path.display(),
                            n + 1
                        ));
                    }
                }
            }
        }
    }
    list.pairs = canonical(raw);
    Ok(list)
}

/// Pairs with at least [`MIN_DATABASE_INLIERS`] inliers in another database.
pub fn from_database(path: &Path, images: &[PairImage]) -> Result<PairList, PairsError> {
    let err = |source| PairsError::Database {
        path: path.to_path_buf(),
        source: Box::new(source),
    };
    let other = Database::open_read_only(path).map_err(err)?;
    let names: HashMap<u32, String> = other
        .images()
        .map_err(err)?
        .into_iter()
        .map(|im| (im.image_id, im.name))
        .collect();
    let index = index_by_name(images);
    let mut list = PairList::default();
    let mut raw = Vec::new();
    let mut missing = BTreeSet::new();
    for ((id1, id2), geometry) in other.all_two_view_geometries().map_err(err)? {
        if geometry.inlier_matches.len() < MIN_DATABASE_INLIERS {
            continue;
        }
        let found = |id: u32| names.get(&id).and_then(|n| index.get(n.as_str()).copied());
        match (found(id1), found(id2)) {
            (Some(i), Some(j)) => raw.push((i, j)),
            _ => {
                for id in [id1, id2] {
                    if found(id).is_none() {
                        missing.insert(
                            names
                                .get(&id)
                                .cloned()
                                .unwrap_or_else(|| format!("image id {id}")),
                        );
                    }
                }
            }
        }
    }
    for name in missing {
        list.notices.push(format!(
            "{}: image {name} is not among the images to match; its pairs skipped",
            path.display()
        ));
    }
    list.pairs = canonical(raw);
    Ok(list)
}

/// The pairs of `spec` over `images` (a `retrieval:N` term is an error: it needs
/// [`make_pairs_with`]).
pub fn make_pairs(spec: &PairSpec, images: &[PairImage]) -> Result<PairList, PairsError> {
    make_pairs_with(spec, images, None)
}

/// The pairs of `spec` over `images`, `retrieval:N` terms from `retriever`; a union's
/// pairs are canonical and its notices those of its terms in order.
pub fn make_pairs_with(
    spec: &PairSpec,
    images: &[PairImage],
    retriever: Option<&dyn Retriever>,
) -> Result<PairList, PairsError> {
    let mut list = PairList::default();
    for term in spec.terms() {
        let one = match term {
            PairSpec::Exhaustive => PairList {
                pairs: exhaustive(images.len()),
                notices: Vec::new(),
            },
            PairSpec::Sequential(n) => PairList {
                pairs: sequential(images.len(), *n),
                notices: Vec::new(),
            },
            PairSpec::Spatial(n) => PairList {
                pairs: spatial(images, *n)?,
                notices: Vec::new(),
            },
            PairSpec::Retrieval(n) => retriever.ok_or(PairsError::NoRetriever)?.retrieve(*n)?,
            PairSpec::Database(path) => from_database(path, images)?,
            PairSpec::File(path) => from_file(path, images)?,
            PairSpec::Union(terms) => {
                return Err(PairsError::BadSpec {
                    value: format!("{terms:?}"),
                    reason: "a union inside a union".to_owned(),
                })
            }
        };
        list.pairs.extend(one.pairs);
        for notice in one.notices {
            if !list.notices.contains(&notice) {
                list.notices.push(notice);
            }
        }
    }
    list.pairs = canonical(list.pairs);
    Ok(list)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn images(names: &[&str]) -> Vec<PairImage> {
        names
            .iter()
            .map(|n| PairImage {
                name: n.to_string(),
                position: None,
            })
            .collect()
    }

    #[test]
    fn specs_parse() {
        assert_eq!(
            "exhaustive".parse::<PairSpec>().unwrap(),
            PairSpec::Exhaustive
        );
        assert_eq!(
            "sequential:3".parse::<PairSpec>().unwrap(),
            PairSpec::Sequential(3)
        );
        assert_eq!(
            "spatial:5".parse::<PairSpec>().unwrap(),
            PairSpec::Spatial(5)
        );
        assert_eq!(
            "database:/x/sift.db".parse::<PairSpec>().unwrap(),
            PairSpec::Database("/x/sift.db".into())
        );
        assert_eq!(
            "pairs.txt".parse::<PairSpec>().unwrap(),
            PairSpec::File("pairs.txt".into())
        );
        assert!("sequential:0".parse::<PairSpec>().is_err());
        assert!("spatial:x".parse::<PairSpec>().is_err());
        assert!("database:".parse::<PairSpec>().is_err());
    }

    #[test]
    fn exhaustive_and_sequential_counts() {
        assert_eq!(exhaustive(8).len(), 28);
        assert_eq!(exhaustive(1), vec![]);
        assert_eq!(
            sequential(5, 2),
            vec![(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]
        );
        assert_eq!(sequential(3, 10), exhaustive(3));
    }

    #[test]
    fn spatial_takes_nearest_and_names_a_missing_position() {
        let mut ims = images(&["a", "b", "c", "d"]);
        let xs = [0.0, 1.0, 10.0, 11.5];
        for (im, x) in ims.iter_mut().zip(xs) {
            im.position = Some([x, 0.0, 0.0]);
        }
        assert_eq!(spatial(&ims, 1).unwrap(), vec![(0, 1), (2, 3)]);
        assert_eq!(
            spatial(&ims, 2).unwrap(),
            vec![(0, 1), (0, 2), (1, 2), (1, 3), (2, 3)]
        );
        ims[2].position = None;
        let e = spatial(&ims, 1).unwrap_err().to_string();
        assert!(e.contains(" c ") || e.contains("c has none"), "{e}");
    }

    #[test]
    fn ecef_of_known_points() {
        // Independent values: the equator at Greenwich is (a, 0, 0); the north pole is
        // (0, 0, b) with b = a (1 - f) = 6356752.314 m.
        let p = gps_to_ecef(0.0, 0.0, 0.0);
        assert!((p[0] - 6_378_137.0).abs() < 1e-6 && p[1].abs() < 1e-6 && p[2].abs() < 1e-6);
        let p = gps_to_ecef(90.0, 0.0, 0.0);
        assert!(p[0].abs() < 1e-6 && (p[2] - 6_356_752.314_245).abs() < 1e-3);
    }

    #[test]
    fn file_pairs_dedupe_and_name_unknown_images() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pairs.txt");
        std::fs::write(
            &path,
            "# comment\na.jpg b.jpg\nb.jpg a.jpg\n\nc.jpg a.jpg\na.jpg zz.jpg\nb.jpg b.jpg\n",
        )
        .unwrap();
        let ims = images(&["a.jpg", "b.jpg", "c.jpg"]);
        let list = from_file(&path, &ims).unwrap();
        assert_eq!(list.pairs, vec![(0, 1), (0, 2)]);
        assert_eq!(list.notices.len(), 1);
        assert!(list.notices[0].contains("zz.jpg") && list.notices[0].contains("line 6"));
        std::fs::write(&path, "a.jpg\n").unwrap();
        assert!(matches!(
            from_file(&path, &ims),
            Err(PairsError::BadLine { line: 1, .. })
        ));
    }

    #[test]
    fn database_pairs_need_15_inliers_and_leave_the_source_unchanged() {
        use crate::colmap::database::{CameraRecord, ImageRecord, TwoViewConfig, TwoViewGeometry};
        use crate::colmap::CameraModel;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sift.db");
        {
            let mut db = Database::create(&path).unwrap();
            let mut w = db.writer(false).unwrap();
            let cam = w
                .add_camera(&CameraRecord {
                    camera_id: 0,
                    model: CameraModel::SimpleRadial,
                    width: 100,
                    height: 80,
                    params: vec![120.0, 50.0, 40.0, 0.0],
                    prior_focal_length: false,
                })
                .unwrap();
            let mut ids = Vec::new();
            for name in ["a.jpg", "b.jpg", "c.jpg", "gone.jpg"] {
                let (id, _) = w
                    .add_image(&ImageRecord {
                        image_id: 0,
                        name: name.into(),
                        camera_id: cam,
                        priors: None,
                    })
                    .unwrap();
                ids.push(id);
            }
            let geometry = |n: u32| {
                TwoViewGeometry::from_inliers(
                    TwoViewConfig::Uncalibrated,
                    (0..n).map(|i| [i, i]).collect(),
                )
            };
            // a-b 15 inliers (kept), c-b 30 (kept, stored swapped), a-c 14 (dropped),
            // a-gone 40 (gone.jpg is not to be matched: a notice).
            w.write_two_view_geometry(ids[0], ids[1], &geometry(15))
                .unwrap();
            w.write_two_view_geometry(ids[2], ids[1], &geometry(30))
                .unwrap();
            w.write_two_view_geometry(ids[0], ids[2], &geometry(14))
                .unwrap();
            w.write_two_view_geometry(ids[0], ids[3], &geometry(40))
                .unwrap();
            w.commit().unwrap();
        }
        let before = std::fs::read(&path).unwrap();
        let ims = images(&["a.jpg", "b.jpg", "c.jpg"]);
        let list = from_database(&path, &ims).unwrap();
        assert_eq!(list.pairs, vec![(0, 1), (1, 2)]);
        assert_eq!(list.notices.len(), 1);
        assert!(list.notices[0].contains("gone.jpg"));
        assert_eq!(std::fs::read(&path).unwrap(), before);
        let spec: PairSpec = format!("database:{}", path.display()).parse().unwrap();
        assert_eq!(make_pairs(&spec, &ims).unwrap().pairs, vec![(0, 1), (1, 2)]);
    }
}
