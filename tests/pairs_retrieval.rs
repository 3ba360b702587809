//! `--pairs retrieval:N` and `lowres:N`, unions of pair specs, and `spatial:N` from
//! EXIF GPS and from the database's pose priors.
//!
//! The retrieval tests run the real XFeat weights on OpenCV's sample photographs
//! (Debian package `opencv-doc`); the EXIF tests write their JPEGs here, the GPS block
//! by `kamadak-exif`'s writer, and compare with numbers derived by hand from the WGS84
//! radii of curvature. A missing prerequisite fails under `CI=true` (tests/support).
mod support;

use std::path::Path;
use std::process::Command;

use exif::{experimental::Writer, Field, In, Rational, Tag, Value};
use support::texture::value_noise;
use support::{opencv_images, weights};
use tiepoint::colmap::database::{CameraRecord, Database, ImagePriors, ImageRecord};
use tiepoint::colmap::CameraModel;
use tiepoint::matcher::device::{self, Device};
use tiepoint::matcher::exif::{read_jpeg_gps, GpsPosition};
use tiepoint::matcher::features::{Extractor, ImageSource};
use tiepoint::matcher::network::xfeat::XFeat;
use tiepoint::matcher::network::StateDict;
use tiepoint::matcher::pair_selection::{
    gps_to_enu, make_pairs, make_pairs_with, PairImage, PairSpec, Retriever,
};
use tiepoint::matcher::retrieval::FeatureRetriever;

/// OpenCV samples of unrelated scenes; the last is also added turned by 90°.
const PHOTOS: [&str; 6] = [
    "baboon.jpg",
    "fruits.jpg",
    "home.jpg",
    "messi5.jpg",
    "aero1.jpg",
    "building.jpg",
];

/// The photos (longest side 320 px) and a 90° turn of the last, as PNGs in `dir`.
fn write_photos(source: &Path, dir: &Path) -> Vec<ImageSource> {
    let mut out = Vec::new();
    for name in PHOTOS {
        let img = image::open(source.join(name)).unwrap().to_rgb8();
        let img = image::imageops::thumbnail(&img, 320, 320);
        let png = name.replace(".jpg", ".png");
        img.save(dir.join(&png)).unwrap();
        out.push(ImageSource {
            name: png.clone(),
            path: dir.join(&png),
        });
        if name == PHOTOS[PHOTOS.len() - 1] {
            image::imageops::rotate90(&img)
                .save(dir.join("turned.png"))
                .unwrap();
        }
    }
    out.push(ImageSource {
        name: "turned.png".into(),
        path: dir.join("turned.png"),
    });
    out
}

/// The CPU backend on the real weights, or `None` after the CI rule's notice.
fn cpu_device() -> Option<device::Compute> {
    let path = weights()?;
    let state_dict = StateDict::load(&path).unwrap();
    let net = XFeat::from_state_dict(&state_dict).unwrap();
    Some(device::open(Device::Cpu, net, &state_dict).unwrap())
}

/// The photos written into a temporary folder (kept while the tuple lives) and the CPU
/// backend, or `None` after the CI rule's notice.
fn photos_on_cpu() -> Option<(tempfile::TempDir, Vec<ImageSource>, device::Compute)> {
    let source = opencv_images(&PHOTOS)?;
    let device = cpu_device()?;
    let dir = tempfile::tempdir().unwrap();
    let images = write_photos(source, dir.path());
    Some((dir, images, device))
}

#[test]
fn a_turned_copy_is_retrieved_and_descriptors_are_deterministic() {
    let Some((_dir, images, device)) = photos_on_cpu() else {
        return;
    };
    let (original, turned) = (PHOTOS.len() - 1, PHOTOS.len());
    let first = Extractor::new(device.backend(), images.clone(), None);
    let retriever = FeatureRetriever::new(&first, 256);
    let (a, notices) = retriever.descriptors();
    assert!(notices.is_empty(), "{notices:?}");
    // A second extractor recomputes every feature: the same descriptors bit for bit.
    let second = Extractor::new(device.backend(), images, None);
    let (b, _) = FeatureRetriever::new(&second, 256).descriptors();
    assert_eq!(a, b);
    // With one neighbour each, the original and its turned copy choose each other.
    let scores = tiepoint::matcher::retrieval::similarity_matrix(&a);
    let n = a.len();
    for (query, partner) in [(original, turned), (turned, original)] {
        let best = (0..n)
            .filter(|&j| j != query)
            .max_by(|&x, &y| scores[query * n + x].total_cmp(&scores[query * n + y]))
            .unwrap();
        assert_eq!(
            best,
            partner,
            "row {query}: {:?}",
            &scores[query * n..(query + 1) * n]
        );
    }
    let list = retriever.retrieve(1).unwrap();
    assert!(list.pairs.contains(&(original, turned)), "{:?}", list.pairs);
    // Unions: retrieval plus sequential is the canonical union of both.
    let pair_images: Vec<PairImage> = (0..n)
        .map(|i| PairImage {
            name: format!("{i}"),
            position: None,
        })
        .collect();
    let spec: PairSpec = "retrieval:1+sequential:1".parse().unwrap();
    let union = make_pairs_with(&spec, &pair_images, Some(&retriever)).unwrap();
    let mut expected = list.pairs.clone();
    expected.extend((0..n - 1).map(|i| (i, i + 1)));
    expected.sort();
    expected.dedup();
    assert_eq!(union.pairs, expected);
    assert!(make_pairs(&spec, &pair_images).is_err());
}

#[test]
fn lowres_pairs_find_a_turned_copy_and_are_symmetric_and_deterministic() {
    let Some((_dir, images, device)) = photos_on_cpu() else {
        return;
    };
    let (original, turned) = (PHOTOS.len() - 1, PHOTOS.len());
    let first = Extractor::new(device.backend(), images.clone(), None);
    let retriever = FeatureRetriever::new(&first, 256);
    let (scores, notices) = retriever.lowres_scores().unwrap();
    assert!(notices.is_empty(), "{notices:?}");
    let n = images.len();
    for i in 0..n {
        assert!(scores[i * n + i].is_nan());
        for j in (0..n).filter(|&j| j != i) {
            assert_eq!(scores[i * n + j], scores[j * n + i], "{i} {j}");
            assert!(scores[i * n + j] >= 0.0, "{i} {j}");
        }
    }
    // The photo and its copy turned by 90° (two of the eight turns) match each other
    // better than any two different photos do.
    let pair = scores[original * n + turned];
    for i in 0..n {
        for j in (i + 1..n).filter(|&j| (i, j) != (original, turned)) {
            assert!(
                scores[i * n + j] < pair,
                "{i} {j}: {} against the turned copy's {pair}",
                scores[i * n + j]
            );
        }
    }
    // Recomputed from nothing: the same scores bit for bit.
    let second = Extractor::new(device.backend(), images, None);
    let (again, _) = FeatureRetriever::new(&second, 256).lowres_scores().unwrap();
    assert_eq!(
        scores.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        again.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    let list = retriever.retrieve_lowres(1).unwrap();
    assert!(list.pairs.contains(&(original, turned)), "{:?}", list.pairs);
    let pair_images: Vec<PairImage> = (0..n)
        .map(|i| PairImage {
            name: format!("{i}"),
            position: None,
        })
        .collect();
    let spec: PairSpec = "lowres:1+retrieval:1".parse().unwrap();
    let union = make_pairs_with(&spec, &pair_images, Some(&retriever)).unwrap();
    let mut expected = list.pairs.clone();
    expected.extend(retriever.retrieve(1).unwrap().pairs);
    expected.sort();
    expected.dedup();
    assert_eq!(union.pairs, expected);
    assert!(make_pairs(&"lowres:2".parse().unwrap(), &pair_images).is_err());
}

#[test]
fn union_syntax() {
    let spec: PairSpec = "retrieval:20+spatial:10".parse().unwrap();
    assert_eq!(
        spec,
        PairSpec::Union(vec![PairSpec::Retrieval(20), PairSpec::Spatial(10)])
    );
    assert!(spec.needs_positions() && spec.needs_retrieval());
    assert_eq!(
        "sequential:2+pairs.txt+database:a.db"
            .parse::<PairSpec>()
            .unwrap(),
        PairSpec::Union(vec![
            PairSpec::Sequential(2),
            PairSpec::File("pairs.txt".into()),
            PairSpec::Database("a.db".into()),
        ])
    );
    assert_eq!(
        "retrieval:5".parse::<PairSpec>().unwrap(),
        PairSpec::Retrieval(5)
    );
    let lowres: PairSpec = "lowres:5".parse().unwrap();
    assert_eq!(lowres, PairSpec::Lowres(5));
    assert!(lowres.needs_retrieval() && !lowres.needs_positions());
    for bad in [
        "lowres:0",
        "lowres:x",
        "retrieval:0",
        "retrieval:",
        "sequential:3+",
        "+spatial:2",
        "a++b",
    ] {
        assert!(bad.parse::<PairSpec>().is_err(), "{bad}");
    }
    // A pairs file whose name holds a `+` is that file.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("day1+day2.txt");
    std::fs::write(&path, "a b\n").unwrap();
    let value = path.to_str().unwrap();
    assert_eq!(
        value.parse::<PairSpec>().unwrap(),
        PairSpec::File(path.clone())
    );
    // The union of overlapping terms: canonical, sorted, deduplicated.
    let images: Vec<PairImage> = (0..5)
        .map(|i| PairImage {
            name: format!("{i}"),
            position: Some([[0.0, 1.0, 10.0, 11.0, 30.0][i], 0.0, 0.0]),
        })
        .collect();
    let spec: PairSpec = "sequential:1+spatial:1".parse().unwrap();
    assert_eq!(
        make_pairs(&spec, &images).unwrap().pairs,
        vec![(0, 1), (1, 2), (2, 3), (3, 4)]
    );
}

/// Degrees, minutes, seconds as EXIF rationals (seconds in 1/10000).
fn dms(deg: f64) -> Vec<Rational> {
    let d = deg.abs().floor();
    let m = ((deg.abs() - d) * 60.0).floor();
    let s = ((deg.abs() - d) * 60.0 - m) * 60.0;
    vec![
        Rational::from((d as u32, 1)),
        Rational::from((m as u32, 1)),
        Rational::from(((s * 10_000.0).round() as u32, 10_000)),
    ]
}

/// A 96×72 crop, `shift` px to the right, of one smooth texture as a JPEG with the GPS
/// position `gps` (or none) in its EXIF: any two crops overlap.
fn jpeg_with_gps(shift: u32, gps: Option<GpsPosition>) -> Vec<u8> {
    let img = image::GrayImage::from_fn(96, 72, |x, y| {
        let x = f64::from(x + shift);
        image::Luma([value_noise(x, f64::from(y), &[24.0, 9.0, 4.0])])
    });
    let mut jpeg = Vec::new();
    image::DynamicImage::ImageLuma8(img)
        .write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    let Some(g) = gps else {
        return jpeg;
    };
    let ascii = |s: &str| Value::Ascii(vec![s.as_bytes().to_vec()]);
    let field = |tag, value| Field {
        tag,
        ifd_num: In::PRIMARY,
        value,
    };
    let fields = [
        field(
            Tag::GPSLatitudeRef,
            ascii(if g.latitude_deg < 0.0 { "S" } else { "N" }),
        ),
        field(Tag::GPSLatitude, Value::Rational(dms(g.latitude_deg))),
        field(
            Tag::GPSLongitudeRef,
            ascii(if g.longitude_deg < 0.0 { "W" } else { "E" }),
        ),
        field(Tag::GPSLongitude, Value::Rational(dms(g.longitude_deg))),
        field(
            Tag::GPSAltitudeRef,
            Value::Byte(vec![u8::from(g.altitude_m < 0.0)]),
        ),
        field(
            Tag::GPSAltitude,
            Value::Rational(vec![Rational::from((
                (g.altitude_m.abs() * 100.0).round() as u32,
                100,
            ))]),
        ),
    ];
    let mut writer = Writer::new();
    for f in &fields {
        writer.push_field(f);
    }
    let mut tiff = std::io::Cursor::new(Vec::new());
    writer.write(&mut tiff, false).unwrap();
    let tiff = tiff.into_inner();
    // APP1 right after SOI: marker, big-endian length (itself included), Exif header.
    let mut out = jpeg[..2].to_vec();
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&((tiff.len() + 8) as u16).to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(&tiff);
    out.extend_from_slice(&jpeg[2..]);
    out
}

fn gps(latitude_deg: f64, longitude_deg: f64, altitude_m: f64) -> GpsPosition {
    GpsPosition {
        latitude_deg,
        longitude_deg,
        altitude_m,
    }
}

#[test]
fn exif_gps_in_local_metres() {
    // Read back as written, signs from the Ref tags.
    let p = read_jpeg_gps(&jpeg_with_gps(0, Some(gps(-33.5, -70.25, -12.5)))).unwrap();
    assert!((p.latitude_deg + 33.5).abs() < 1e-7, "{p:?}");
    assert!((p.longitude_deg + 70.25).abs() < 1e-7, "{p:?}");
    assert!((p.altitude_m + 12.5).abs() < 1e-9, "{p:?}");
    assert_eq!(read_jpeg_gps(&jpeg_with_gps(0, None)), None);
    // East, north, up of the first point at 45° N, 7° E, 100 m. By hand, with WGS84
    // (a = 6378137 m, e² = f(2 − f), f = 1/298.257223563): 0.001° of latitude is
    // M·0.001·π/180 with the meridian radius M = a(1 − e²)/(1 − e² sin²45°)^1.5 =
    // 6367381.8 m, so 111.132 m (the 6371 km sphere gives 111.195 m); 0.001° of
    // longitude is N cos 45°·0.001·π/180 with N = a/(1 − e² sin²45°)^0.5 = 6388838.3
    // m, so 78.847 m.
    let enu = gps_to_enu(&[
        [45.0, 7.0, 100.0],
        [45.001, 7.0, 100.0],
        [45.0, 7.001, 100.0],
        [45.0, 7.0, 110.0],
    ]);
    let close = |a: [f64; 3], b: [f64; 3], tol: f64| {
        assert!(
            (0..3).all(|i| (a[i] - b[i]).abs() < tol),
            "{a:?} against {b:?}"
        );
    };
    close(enu[0], [0.0, 0.0, 0.0], 1e-9);
    close(enu[1], [0.0, 111.132, 0.0], 0.01);
    assert!((enu[1][1] - 111.195).abs() < 0.1);
    close(enu[2], [78.847, 0.0, 0.0], 0.01);
    close(enu[3], [0.0, 0.0, 10.0], 1e-6);
}

/// Runs `tiepoint match` on `images` into `db` with `pairs`.
fn run_match(db: &Path, images: &Path, pairs: &str) -> std::process::Output {
    run_match_with(db, images, pairs, &[])
}

/// [`run_match`] with `extra` arguments.
fn run_match_with(db: &Path, images: &Path, pairs: &str, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .arg("match")
        .arg("--database_path")
        .arg(db)
        .arg("--image_path")
        .arg(images)
        .args([
            "--pairs",
            pairs,
            "--max_image_size",
            "96",
            "--device",
            "cpu",
        ])
        .args([
            "--tracks",
            "none",
            "--view_graph",
            "none",
            "--subpixel",
            "none",
        ])
        .args(["--rotation", "none", "--scale", "none"])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn spatial_pairs_from_exif_gps_end_to_end() {
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    // a and b 11 m apart, c and d too, the two groups 1.1 km apart.
    let at = [
        ("a.jpg", 46.0),
        ("b.jpg", 46.0001),
        ("c.jpg", 46.01),
        ("d.jpg", 46.0101),
    ];
    for (seed, (name, lat)) in at.iter().enumerate() {
        let bytes = jpeg_with_gps(4 * seed as u32, Some(gps(*lat, 8.0, 400.0)));
        std::fs::write(images.join(name), bytes).unwrap();
    }
    let db = dir.path().join("db.db");
    let out = run_match(&db, &images, "spatial:1");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("positions from EXIF GPS"), "{stderr}");
    assert_eq!(
        matched_pairs(&db),
        named(&[("a.jpg", "b.jpg"), ("c.jpg", "d.jpg")])
    );
    // An image with neither a database position nor GPS stops the run, named.
    std::fs::write(images.join("e.jpg"), jpeg_with_gps(9, None)).unwrap();
    let out = run_match(&dir.path().join("db2.db"), &images, "spatial:1");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("e.jpg has neither"), "{stderr}");
}

/// The pairs with matches in `db`, by name, each sorted and in name order.
fn matched_pairs(db: &Path) -> Vec<(String, String)> {
    let database = Database::open_read_only(db).unwrap();
    let name = |id: u32| database.image(id).unwrap().unwrap().name;
    let mut pairs: Vec<(String, String)> = database
        .all_matches()
        .unwrap()
        .into_iter()
        .map(|((a, b), _)| {
            let (a, b) = (name(a), name(b));
            if a < b {
                (a, b)
            } else {
                (b, a)
            }
        })
        .collect();
    pairs.sort();
    pairs
}

/// `pairs` as owned names.
fn named(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
    pairs
        .iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect()
}

/// A COLMAP 3.8 database at `path` with one 96×72 camera and the images of `priors`
/// with those pose prior positions (`prior_tx/ty/tz`), as COLMAP's feature extractor
/// leaves it.
fn database_with_priors(path: &Path, priors: &[(&str, [f64; 3])]) {
    let mut db = Database::create(path).unwrap();
    let mut w = db.writer(false).unwrap();
    let camera_id = w
        .add_camera(&CameraRecord {
            camera_id: 0,
            model: CameraModel::SimpleRadial,
            width: 96,
            height: 72,
            params: vec![115.2, 48.0, 36.0, 0.0],
            prior_focal_length: false,
        })
        .unwrap();
    for (name, tvec) in priors {
        w.add_image(&ImageRecord {
            image_id: 0,
            name: (*name).into(),
            camera_id,
            priors: Some(ImagePriors {
                qvec: [f64::NAN; 4],
                tvec: *tvec,
            }),
        })
        .unwrap();
    }
    w.commit().unwrap();
}

#[test]
fn spatial_pairs_from_database_gps_priors_end_to_end() {
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    // Latitude, longitude, altitude as COLMAP's feature extractor stores EXIF GPS. At
    // 47° N and 500 m up 0.001° of latitude is 111.18 m and 0.001° of longitude
    // 76.06 m (the WGS84 radii plus the altitude, derived as exif_gps_in_local_metres
    // does at 45°), so b is 98.9 m east of a, c 122.3 m north of a, d 91.3 m east of b. In metres: a → b, b → d, c → a, d → b; read as
    // Cartesian the degrees put a nearer c (0.0011 against 0.0013).
    let priors = [
        ("a.jpg", [47.0, 8.5, 500.0]),
        ("b.jpg", [47.0, 8.5013, 500.0]),
        ("c.jpg", [47.0011, 8.5, 500.0]),
        ("d.jpg", [47.0, 8.5025, 500.0]),
    ];
    for (seed, (name, _)) in priors.iter().enumerate() {
        std::fs::write(images.join(name), jpeg_with_gps(4 * seed as u32, None)).unwrap();
    }
    let db = dir.path().join("gps.db");
    database_with_priors(&db, &priors);
    let out = run_match(&db, &images, "spatial:1");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("pose priors as WGS84"), "{stderr}");
    assert_eq!(
        matched_pairs(&db),
        named(&[("a.jpg", "b.jpg"), ("a.jpg", "c.jpg"), ("b.jpg", "d.jpg")])
    );
    // --spatial_is_gps 0: the same numbers as Cartesian metres, as before.
    let db = dir.path().join("cartesian.db");
    database_with_priors(&db, &priors);
    let out = run_match_with(&db, &images, "spatial:1", &["--spatial_is_gps", "0"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("as Cartesian metres"), "{stderr}");
    assert_eq!(
        matched_pairs(&db),
        named(&[("a.jpg", "c.jpg"), ("b.jpg", "d.jpg")])
    );
    // A latitude out of range stops the run, naming the image and the option.
    let mut bad = priors;
    bad[2].1 = [147.0, 8.5, 500.0];
    let db = dir.path().join("bad.db");
    database_with_priors(&db, &bad);
    let out = run_match(&db, &images, "spatial:1");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("c.jpg has latitude 147") && stderr.contains("--spatial_is_gps 0"),
        "{stderr}"
    );
}
