//! Which image pairs to match (`--pairs`).
//!
//! - `exhaustive` (default): every unordered pair.
//! - `sequential:N`: each image with the next N in name order (video frames).
//! - `spatial:N`: each image with its N nearest neighbours by position
//!   ([`set_positions`]). By default the pose prior position (`prior_tx/ty/tz`) of the
//!   database's `images` row is WGS84 latitude, longitude (degrees) and altitude
//!   (metres), as COLMAP's feature extractor writes EXIF GPS there and its spatial
//!   matcher reads it (`SpatialMatching.is_gps 1`); an image without one takes the
//!   EXIF GPS of its JPEG (`matcher::exif::read_jpeg_gps`), and all are then in metres
//!   east, north and up of the first image ([`gps_to_enu`]). With `is_gps` off
//!   (`--spatial_is_gps 0`) priors are Cartesian metres, used when every image has one,
//!   else every image's EXIF GPS; the two are then never mixed (their frames differ).
//!   An image with neither is an error naming it.
//! - `retrieval:N`: each image with its N most similar images by a global descriptor
//!   of its XFeat features (`matcher::retrieval`), given by the caller as a
//!   [`Retriever`].
//! - `lowres:N`: each image with the N images whose coarse match at the rotation
//!   search's scoring size (256 px) has the most mutual matches, the best of eight
//!   turns of one image: every pair matched small (`matcher::retrieval`, the same
//!   [`Retriever`]).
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
    Lowres(usize),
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

    /// Whether some term needs the images' features (`retrieval:N`, `lowres:N`).
    pub fn needs_retrieval(&self) -> bool {
        self.terms()
            .iter()
            .any(|t| matches!(t, PairSpec::Retrieval(_) | PairSpec::Lowres(_)))
    }
}

/// The pairs of `retrieval:N`: each image with its `n` most similar ones (canonical),
/// over the images of the [`make_pairs_with`] call, in their order.
pub trait Retriever {
    fn retrieve(&self, n: usize) -> Result<PairList, PairsError>;
    /// The pairs of `lowres:N`: each image with the `n` whose small coarse match has
    /// the most mutual matches (canonical).
    fn retrieve_lowres(&self, n: usize) -> Result<PairList, PairsError>;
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
    #[error("spatial pairs need a position for every image (its pose prior position in the database, else its EXIF GPS); {name} has neither a pose prior position nor EXIF GPS")]
    NoPosition { name: String },
    #[error("with --spatial_is_gps 0 spatial pairs take every position from one source (Cartesian pose priors and EXIF GPS are in different frames): {database} has a pose prior position in the database but no EXIF GPS, {exif} EXIF GPS but no database position")]
    MixedPositions { database: String, exif: String },
    #[error("spatial pairs read the database's pose prior positions as WGS84 latitude and longitude in degrees and altitude in metres (COLMAP's SpatialMatching.is_gps 1): {name} has latitude {latitude} and longitude {longitude}, outside [-90, 90] and [-180, 180]; give --spatial_is_gps 0 if the priors are Cartesian metres")]
    PriorNotGps {
        name: String,
        latitude: f64,
        longitude: f64,
    },
    #[error("--pairs retrieval:N and lowres:N need the images' features, which this caller does not give")]
    NoRetriever,
    #[error("--pairs lowres:N: {reason}")]
    Features { reason: String },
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
    if let Some(n) = value.strip_prefix("lowres:") {
        return Ok(PairSpec::Lowres(count(n)?));
    }
    if let Some(p) = value.strip_prefix("database:") {
        if p.is_empty() {
            return Err(bad("database: needs the path of a COLMAP database"));
        }
        return Ok(PairSpec::Database(PathBuf::from(p)));
    }
    if value.is_empty() {
        return Err(bad(
                "expected exhaustive, sequential:N, spatial:N, retrieval:N, lowres:N, database:PATH, a pairs file, or terms joined by +",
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

/// Sets the positions of `images` for `spatial:N` from `priors` (the database's pose
/// prior positions, by image; a non-finite one counts as none) and `exif_gps` (the
/// EXIF GPS of the image of that name as latitude, longitude in degrees and altitude
/// in metres, asked only when needed); returns a line naming where they came from.
///
/// With `is_gps` (COLMAP's `SpatialMatching.is_gps`, on by default there and here) a
/// prior is latitude, longitude, altitude and each image takes its prior, else its
/// EXIF GPS, all in metres east, north and up of the first image: the two sources are
/// one frame, so they mix. Without, priors are Cartesian metres and are used when every
/// image has one, else every image's EXIF GPS, never a mix of both.
pub fn set_positions(
    images: &mut [PairImage],
    priors: &[Option<[f64; 3]>],
    is_gps: bool,
    mut exif_gps: impl FnMut(&str) -> Option<[f64; 3]>,
) -> Result<String, PairsError> {
    let priors: Vec<Option<[f64; 3]>> = priors
        .iter()
        .map(|p| p.filter(|t| t.iter().all(|v| v.is_finite())))
        .collect();
    let origin = images.first().map_or("", |im| im.name.as_str()).to_owned();
    let in_enu = |images: &mut [PairImage], gps: &[[f64; 3]], source: &str| {
        for (im, p) in images.iter_mut().zip(gps_to_enu(gps)) {
            im.position = Some(p);
        }
        format!("positions from {source}, in metres east, north and up of {origin}")
    };
    if is_gps {
        // Both sources are WGS84 here, so they mix: each prior, else that image's EXIF GPS.
        let mut gps = Vec::with_capacity(images.len());
        let mut from_exif = 0;
        for (im, prior) in images.iter().zip(&priors) {
            // Latitude and longitude 0 is no prior: COLMAP's spatial matcher skips it too.
            let prior = prior.filter(|p| p[0] != 0.0 || p[1] != 0.0);
            let gps_of_image = match prior {
                Some(p) => {
                    let (latitude, longitude) = (p[0], p[1]);
                    if !(-90.0..=90.0).contains(&latitude) || !(-180.0..=180.0).contains(&longitude)
                    {
                        return Err(PairsError::PriorNotGps {
                            name: im.name.clone(),
                            latitude,
                            longitude,
                        });
                    }
                    p
                }
                None => {
                    from_exif += 1;
                    exif_gps(&im.name).ok_or_else(|| PairsError::NoPosition {
                        name: im.name.clone(),
                    })?
                }
            };
            gps.push(gps_of_image);
        }
        let source = match from_exif {
            0 => "the database's pose priors as WGS84 latitude, longitude, altitude".to_owned(),
            n if n == images.len() => "EXIF GPS".to_owned(),
            n => format!(
                "the database's pose priors as WGS84 latitude, longitude, altitude for {} images and EXIF GPS for {n}",
                images.len() - n
            ),
        };
        return Ok(in_enu(images, &gps, &source));
    }
    if let Some(all) = priors.iter().copied().collect::<Option<Vec<_>>>() {
        for (im, p) in images.iter_mut().zip(all) {
            im.position = Some(p);
        }
        return Ok("positions from the database's pose priors as Cartesian metres".to_owned());
    }
    let gps: Vec<Option<[f64; 3]>> = images.iter().map(|im| exif_gps(&im.name)).collect();
    if let Some(all) = gps.iter().copied().collect::<Option<Vec<_>>>() {
        return Ok(in_enu(images, &all, "EXIF GPS"));
    }
    let mut neither = images.iter().zip(priors.iter().zip(&gps));
    if let Some((im, _)) = neither.find(|(_, (p, g))| p.is_none() && g.is_none()) {
        return Err(PairsError::NoPosition {
            name: im.name.clone(),
        });
    }
    // Each image has one of the two, and some lack each.
    let database = images.iter().zip(&gps).find(|(_, g)| g.is_none());
    let exif = images.iter().zip(&priors).find(|(_, p)| p.is_none());
    match (database, exif) {
        (Some((a, _)), Some((b, _))) => Err(PairsError::MixedPositions {
            database: a.name.clone(),
            exif: b.name.clone(),
        }),
        _ => unreachable!("some image lacks a prior and some lacks EXIF GPS"),
    }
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

/// The pairs of `spec` over `images` (a `retrieval:N` or `lowres:N` term is an error: it needs
/// [`make_pairs_with`]).
pub fn make_pairs(spec: &PairSpec, images: &[PairImage]) -> Result<PairList, PairsError> {
    make_pairs_with(spec, images, None)
}

/// The pairs of `spec` over `images`, `retrieval:N` and `lowres:N` terms from `retriever`; a union's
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
            PairSpec::Lowres(n) => retriever
                .ok_or(PairsError::NoRetriever)?
                .retrieve_lowres(*n)?,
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

    /// Four images 500 m up at 47° N, 8.5° E, laid out in metres east and north: 0 at
    /// the origin, 1 at 100 m east, 2 at 120 m north, 3 at 190 m east. By hand, the
    /// nearest of each: 0 → 1 (100 m against 120), 1 → 3 (90), 2 → 0 (120), 3 → 1.
    const LAYOUT: [[f64; 2]; 4] = [[0.0, 0.0], [100.0, 0.0], [0.0, 120.0], [190.0, 0.0]];
    const LAYOUT_PAIRS: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 3)];

    /// The layout as latitude, longitude, altitude, by the small-offset formula with
    /// the WGS84 radii at 47° and 500 m up: dlat = dn / (M + h), dlon = de / ((N + h)
    /// cos 47°), with M = a(1 − e²)/(1 − e² sin²φ)^1.5 and N = a/(1 − e² sin²φ)^0.5.
    fn layout_as_gps() -> Vec<Option<[f64; 3]>> {
        let (a, f) = (6_378_137.0_f64, 1.0 / 298.257_223_563);
        let e2 = f * (2.0 - f);
        let (lat0, lon0) = (47.0_f64, 8.5_f64);
        let w = 1.0 - e2 * lat0.to_radians().sin().powi(2);
        let h = 500.0;
        let (m, n) = (a * (1.0 - e2) / w.powf(1.5) + h, a / w.sqrt() + h);
        LAYOUT
            .iter()
            .map(|&[e, north]| {
                Some([
                    lat0 + (north / m).to_degrees(),
                    lon0 + (e / (n * lat0.to_radians().cos())).to_degrees(),
                    h,
                ])
            })
            .collect()
    }

    fn no_exif(name: &str) -> Option<[f64; 3]> {
        panic!("EXIF GPS of {name} asked for")
    }

    #[test]
    fn gps_priors_pick_the_metric_nearest() {
        let mut ims = images(&["a", "b", "c", "d"]);
        let line = set_positions(&mut ims, &layout_as_gps(), true, no_exif).unwrap();
        assert!(line.contains("WGS84") && line.contains("of a"), "{line}");
        for (im, [e, n]) in ims.iter().zip(LAYOUT) {
            let p = im.position.unwrap();
            // Curvature puts the points a few millimetres off the tangent plane.
            assert!(
                (p[0] - e).abs() < 0.01 && (p[1] - n).abs() < 0.01 && p[2].abs() < 0.01,
                "{} at {p:?}",
                im.name
            );
        }
        assert_eq!(spatial(&ims, 1).unwrap(), LAYOUT_PAIRS);
    }

    #[test]
    fn cartesian_priors_are_taken_as_metres() {
        // The same numbers as metres: a degree of latitude and of longitude count
        // alike, so 0 → 2 (0.00108 against 0.00132) and 1 → 3, 2 → 0, 3 → 1.
        let mut ims = images(&["a", "b", "c", "d"]);
        let priors = layout_as_gps();
        let line = set_positions(&mut ims, &priors, false, no_exif).unwrap();
        assert!(line.contains("Cartesian"), "{line}");
        for (im, p) in ims.iter().zip(&priors) {
            assert_eq!(im.position, *p);
        }
        assert_eq!(spatial(&ims, 1).unwrap(), vec![(0, 2), (1, 3)]);
        // Metres, latitude out of range as degrees: used as they are.
        let priors = [
            Some([0.0, 0.0, 0.0]),
            Some([1.0, 500.0, 0.0]),
            Some([300.0, 0.0, 0.0]),
        ];
        set_positions(&mut ims[..3], &priors, false, no_exif).unwrap();
        assert_eq!(ims[2].position, Some([300.0, 0.0, 0.0]));
        assert_eq!(spatial(&ims[..3], 1).unwrap(), vec![(0, 1), (0, 2)]);
    }

    #[test]
    fn gps_priors_mix_with_exif_gps_and_cartesian_ones_do_not() {
        // d has no prior; its EXIF GPS is its layout position.
        let gps = layout_as_gps();
        let mut priors = gps.clone();
        priors[3] = None;
        let exif = |name: &str| (name == "d").then(|| gps[3].unwrap());
        let mut ims = images(&["a", "b", "c", "d"]);
        let line = set_positions(&mut ims, &priors, true, exif).unwrap();
        assert!(line.contains("for 3 images and EXIF GPS for 1"), "{line}");
        assert!((ims[3].position.unwrap()[0] - 190.0).abs() < 0.01);
        assert_eq!(spatial(&ims, 1).unwrap(), LAYOUT_PAIRS);
        // As Cartesian priors, d's EXIF GPS is another frame: an error naming a of
        // the database and d of EXIF.
        let e = set_positions(&mut images(&["a", "b", "c", "d"]), &priors, false, exif)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("a has a pose prior") && e.contains("d EXIF GPS"),
            "{e}"
        );
        // Latitude and longitude 0 is no prior (COLMAP's spatial matcher skips it too).
        priors[3] = Some([0.0, 0.0, 0.0]);
        set_positions(&mut ims, &priors, true, exif).unwrap();
        assert!((ims[3].position.unwrap()[0] - 190.0).abs() < 0.01);
        let e = set_positions(&mut ims, &priors, true, |_| None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("d has neither"), "{e}");
    }

    #[test]
    fn gps_priors_out_of_range_name_the_image() {
        let mut priors = layout_as_gps();
        priors[2] = Some([120.0, 8.5, 500.0]);
        let e = set_positions(&mut images(&["a", "b", "c", "d"]), &priors, true, no_exif)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("c has latitude 120") && e.contains("--spatial_is_gps 0"),
            "{e}"
        );
        priors[2] = Some([47.0, -180.5, 500.0]);
        let e = set_positions(&mut images(&["a", "b", "c", "d"]), &priors, true, no_exif)
            .unwrap_err()
            .to_string();
        assert!(e.contains("c has latitude 47 and longitude -180.5"), "{e}");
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
