//! The database layer against the real COLMAP 3.8 binary and the `sqlite3` CLI.
//!
//! Needs: `colmap` (Debian COLMAP 3.8), `sqlite3`, and the images of `opencv-doc`:
//!     apt-get install -y colmap sqlite3 opencv-doc
//! Under `CI=true` a missing tool or image is a failure; elsewhere the test prints a
//! notice and returns.
//!
//! What is checked, and against what (never against tiepoint's own decoder):
//! 1. `schema_matches_colmap_database_creator`: `sqlite_master` rows (type, name,
//!    tbl_name, exact sql) and the header pragmas equal the binary's.
//! 2. `reads_a_colmap_feature_and_matching_database`: a database made by
//!    `colmap feature_extractor` + `exhaustive_matcher`; every camera, image,
//!    keypoint, descriptor, match and two-view geometry tiepoint reads equals what
//!    `sqlite3` prints (hex blobs decoded here), bit for bit, in both pair orders;
//!    F of the uncalibrated pairs has small epipolar distances on its inliers.
//! 3. `newer_schemas_are_left_intact`: 3.10, 3.12 and 4.x schemas (from COLMAP's
//!    source) are detected; writing keypoints, matches and geometries leaves every
//!    other row and the schema untouched and writes only columns the schema has.
//! 4. `locked_database_gives_a_clear_error`: a child `sqlite3` holding
//!    `BEGIN EXCLUSIVE` makes opening/writing fail with an error naming the file;
//!    the database is unchanged; a second writer in another thread waits and succeeds.
//! 5. `pair_swap_and_inversion_follow_geometry`: pair ids, and geometry written as
//!    (7, 3) and stored as (3, 7), checked against epipolar/homography relations
//!    derived here with nalgebra from constructed cameras and points.
mod support;

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Rotation3, Vector3};
use rusqlite::types::Value;
use rusqlite::Connection;
use support::{colmap as colmap_on_path, opencv_images, run_colmap, sqlite3, OPENCV_DATA};
use tiepoint::colmap::database::{
    image_ids_to_pair_id, pair_id_to_image_ids, CameraRecord, Database, DatabaseError, Descriptors,
    ImagePriors, ImageRecord, Keypoints, OpenOptions, RelativePose, SchemaGeneration,
    TwoViewConfig, TwoViewGeometry, WriteOutcome,
};
use tiepoint::colmap::CameraModel;

// ------------------------------------------------------------------ helpers

/// Runs the `colmap` on PATH headless; panics with its log when it fails.
fn colmap(args: &[&str]) {
    run_colmap(Path::new("colmap"), args);
}

/// Rows printed by the sqlite3 CLI, one `Vec` of fields per line (`|`-separated).
fn sqlite3_rows(db: &Path, sql: &str) -> Vec<Vec<String>> {
    let out = Command::new("sqlite3")
        .arg("-batch")
        .arg(db)
        .arg(sql)
        .output()
        .expect("sqlite3 runs");
    assert!(
        out.status.success(),
        "sqlite3 {sql}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .expect("utf8")
        .lines()
        .map(|l| l.split('|').map(str::to_string).collect())
        .collect()
}

fn hex_bytes(hex: &str) -> Vec<u8> {
    assert!(hex.len().is_multiple_of(2), "odd hex length");
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
        .collect()
}

fn le_f32_bits(bytes: &[u8]) -> Vec<u32> {
    bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn le_f64(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

fn bits64(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Every row of `table` in rowid order, for before/after comparisons.
fn table_dump(conn: &Connection, table: &str) -> Vec<Vec<Value>> {
    let mut stmt = conn
        .prepare(&format!("SELECT * FROM {table} ORDER BY rowid"))
        .expect("prepare dump");
    let n = stmt.column_count();
    let rows = stmt
        .query_map([], |row| (0..n).map(|i| row.get::<_, Value>(i)).collect())
        .expect("query dump");
    rows.collect::<Result<Vec<_>, _>>().expect("dump rows")
}

fn master(conn: &Connection) -> Vec<(String, String, String, Option<String>)> {
    let mut stmt = conn
        .prepare("SELECT type, name, tbl_name, sql FROM sqlite_master ORDER BY rowid")
        .expect("prepare master");
    let rows = stmt
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
        .expect("query master");
    rows.collect::<Result<Vec<_>, _>>().expect("master rows")
}

fn pragma(conn: &Connection, name: &str) -> Value {
    conn.query_row(&format!("PRAGMA {name}"), [], |r| r.get(0))
        .expect("pragma")
}

fn pinhole(camera_id: u32) -> CameraRecord {
    CameraRecord {
        camera_id,
        model: CameraModel::Pinhole,
        width: 640,
        height: 480,
        params: vec![500.0, 510.0, 320.0, 240.0],
        prior_focal_length: true,
    }
}

fn image(image_id: u32, name: &str, camera_id: u32) -> ImageRecord {
    ImageRecord {
        image_id,
        name: name.to_string(),
        camera_id,
        priors: None,
    }
}

// ------------------------------------------------------------------ test 1

#[test]
fn schema_matches_colmap_database_creator() {
    if colmap_on_path().is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let theirs = dir.path().join("colmap.db");
    let ours = dir.path().join("tiepoint.db");
    colmap(&[
        "database_creator",
        "--database_path",
        theirs.to_str().expect("utf8"),
    ]);
    let db = Database::create(&ours).expect("create");
    assert_eq!(db.generation(), SchemaGeneration::V3_8);
    drop(db);

    let a = Connection::open(&theirs).expect("open colmap db");
    let b = Connection::open(&ours).expect("open tiepoint db");
    let (ma, mb) = (master(&a), master(&b));
    assert!(ma.len() >= 9, "unexpectedly small COLMAP schema: {ma:?}");
    assert_eq!(ma, mb, "sqlite_master differs");
    for p in [
        "user_version",
        "journal_mode",
        "auto_vacuum",
        "encoding",
        "page_size",
    ] {
        assert_eq!(pragma(&a, p), pragma(&b, p), "PRAGMA {p}");
    }
    assert_eq!(pragma(&b, "user_version"), Value::Integer(3800));

    drop((a, b));
    let err = Database::create(&ours).expect_err("create must refuse an existing file");
    assert!(matches!(err, DatabaseError::AlreadyExists { .. }), "{err}");

    // COLMAP accepts the file tiepoint made: extracting into it works and leaves the
    // schema as it was.
    if !have_images() {
        return;
    }
    let images = dir.path().join("images");
    std::fs::create_dir_all(&images).expect("mkdir");
    std::fs::copy(
        Path::new(OPENCV_DATA).join(IMAGES[0]),
        images.join(IMAGES[0]),
    )
    .expect("copy");
    colmap(&[
        "feature_extractor",
        "--database_path",
        ours.to_str().expect("utf8"),
        "--image_path",
        images.to_str().expect("utf8"),
        "--SiftExtraction.use_gpu",
        "0",
    ]);
    let b = Connection::open(&ours).expect("reopen");
    assert_eq!(master(&b), mb, "COLMAP changed tiepoint's schema");
    let db = Database::open(&ours).expect("open");
    assert_eq!(db.images().expect("images").len(), 1);
    assert!(db.keypoints(1).expect("kp").is_some_and(|k| k.rows() > 100));
}

// ------------------------------------------------------------------ test 2

/// Two stereo pairs of the same chessboard rig, 640×480: related, and fast.
const IMAGES: [&str; 4] = ["left01.jpg", "right01.jpg", "left12.jpg", "right12.jpg"];

fn have_images() -> bool {
    opencv_images(&IMAGES).is_some()
}

fn colmap_sift_database(dir: &Path) -> PathBuf {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).expect("mkdir");
    for n in IMAGES {
        std::fs::copy(Path::new(OPENCV_DATA).join(n), images.join(n)).expect("copy image");
    }
    let db = dir.join("sift.db");
    let db_s = db.to_str().expect("utf8");
    colmap(&[
        "feature_extractor",
        "--database_path",
        db_s,
        "--image_path",
        images.to_str().expect("utf8"),
        "--ImageReader.single_camera",
        "1",
        "--SiftExtraction.use_gpu",
        "0",
    ]);
    colmap(&[
        "exhaustive_matcher",
        "--database_path",
        db_s,
        "--SiftMatching.use_gpu",
        "0",
    ]);
    db
}

#[test]
fn reads_a_colmap_feature_and_matching_database() {
    if !(colmap_on_path().is_some() && sqlite3().is_some() && have_images()) {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let path = colmap_sift_database(dir.path());
    let before = std::fs::read(&path).expect("read db");
    let db = Database::open(&path).expect("open");
    assert_eq!(db.generation(), SchemaGeneration::V3_8);
    assert_eq!(db.user_version(), 3800);

    // cameras
    let cams = sqlite3_rows(
        &path,
        "SELECT camera_id, model, width, height, hex(params), prior_focal_length FROM cameras ORDER BY camera_id",
    );
    let ours = db.cameras().expect("cameras");
    assert_eq!(cams.len(), 1, "single_camera gives one camera");
    assert_eq!(ours.len(), cams.len());
    for (row, cam) in cams.iter().zip(&ours) {
        assert_eq!(row[0].parse::<u32>().expect("id"), cam.camera_id);
        assert_eq!(row[1].parse::<i32>().expect("model"), cam.model.id());
        assert_eq!(row[2].parse::<u64>().expect("w"), cam.width);
        assert_eq!(row[3].parse::<u64>().expect("h"), cam.height);
        assert_eq!(bits64(&le_f64(&hex_bytes(&row[4]))), bits64(&cam.params));
        assert_eq!(row[5] == "1", cam.prior_focal_length);
    }

    // images (priors all NULL: no GPS in these files)
    let imgs = sqlite3_rows(&path, "SELECT image_id, name, camera_id, quote(prior_qw), quote(prior_tx) FROM images ORDER BY image_id");
    let ours = db.images().expect("images");
    assert_eq!(imgs.len(), IMAGES.len());
    assert_eq!(ours.len(), imgs.len());
    for (row, im) in imgs.iter().zip(&ours) {
        assert_eq!(row[0].parse::<u32>().expect("id"), im.image_id);
        assert_eq!(row[1], im.name);
        assert_eq!(row[2].parse::<u32>().expect("cam"), im.camera_id);
        assert_eq!((row[3].as_str(), row[4].as_str()), ("NULL", "NULL"));
        assert_eq!(im.priors, None);
        assert_eq!(
            db.image_by_name(&im.name).expect("by name").as_ref(),
            Some(im)
        );
    }

    // keypoints, bit for bit
    let mut keypoints = std::collections::BTreeMap::new();
    for row in sqlite3_rows(
        &path,
        "SELECT image_id, rows, cols, hex(data) FROM keypoints ORDER BY image_id",
    ) {
        let id: u32 = row[0].parse().expect("id");
        let (rows, cols): (usize, usize) =
            (row[1].parse().expect("rows"), row[2].parse().expect("cols"));
        let want = le_f32_bits(&hex_bytes(&row[3]));
        assert_eq!(cols, 6, "COLMAP SIFT keypoints have 6 columns");
        assert!(rows > 100, "image {id}: only {rows} keypoints");
        let kp = db.keypoints(id).expect("keypoints").expect("present");
        assert_eq!((kp.rows(), kp.cols()), (rows, cols));
        let got: Vec<u32> = kp.data().iter().map(|v| v.to_bits()).collect();
        assert_eq!(got, want, "keypoints of image {id}");
        keypoints.insert(id, kp);
    }
    assert_eq!(keypoints.len(), IMAGES.len());

    // descriptors, byte for byte
    for row in sqlite3_rows(
        &path,
        "SELECT image_id, rows, cols, hex(data) FROM descriptors ORDER BY image_id",
    ) {
        let id: u32 = row[0].parse().expect("id");
        let d = db.descriptors(id).expect("descriptors").expect("present");
        assert_eq!(d.rows(), row[1].parse::<usize>().expect("rows"));
        assert_eq!(d.cols(), 128);
        assert_eq!(row[2], "128");
        assert_eq!(
            d.data(),
            hex_bytes(&row[3]).as_slice(),
            "descriptors of image {id}"
        );
        assert_eq!(d.feature_type, None, "3.8 has no descriptors.type");
    }

    // matches: stored orientation, and both read orders
    let rows = sqlite3_rows(
        &path,
        "SELECT pair_id, rows, cols, hex(data) FROM matches ORDER BY pair_id",
    );
    assert_eq!(rows.len(), 6, "4 images give 6 pairs");
    let all = db.all_matches().expect("all matches");
    assert_eq!(all.len(), rows.len());
    for (row, ((a, b), m)) in rows.iter().zip(&all) {
        let pair_id: u64 = row[0].parse().expect("pair id");
        assert_eq!(image_ids_to_pair_id(*a, *b), pair_id);
        assert!(a < b);
        let raw: Vec<u32> = le_f32_bits(&hex_bytes(&row[3]));
        let want: Vec<[u32; 2]> = raw.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        assert_eq!(want.len(), row[1].parse::<usize>().expect("rows"));
        assert_eq!(m, &want);
        assert_eq!(db.matches(*a, *b).expect("read").as_ref(), Some(&want));
        let swapped: Vec<[u32; 2]> = want.iter().map(|x| [x[1], x[0]]).collect();
        assert_eq!(db.matches(*b, *a).expect("read"), Some(swapped));
        for x in &want {
            assert!((x[0] as usize) < keypoints[a].rows() && (x[1] as usize) < keypoints[b].rows());
        }
    }

    // two-view geometries
    let rows = sqlite3_rows(
        &path,
        "SELECT pair_id, rows, cols, hex(data), config, hex(F), hex(E), hex(H), hex(qvec), hex(tvec) \
         FROM two_view_geometries ORDER BY pair_id",
    );
    assert!(!rows.is_empty());
    let all = db.all_two_view_geometries().expect("geometries");
    assert_eq!(all.len(), rows.len());
    let mut uncalibrated_checked = 0;
    for (row, ((a, b), g)) in rows.iter().zip(&all) {
        assert_eq!(
            image_ids_to_pair_id(*a, *b),
            row[0].parse::<u64>().expect("pair id")
        );
        let raw = le_f32_bits(&hex_bytes(&row[3]));
        let inliers: Vec<[u32; 2]> = raw.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        assert_eq!(g.inlier_matches, inliers);
        assert_eq!(g.config.id(), row[4].parse::<i64>().expect("config"));
        let mat = |hex: &str| -> Vec<u64> { bits64(&le_f64(&hex_bytes(hex))) };
        assert_eq!(bits64(&g.f.expect("F")), mat(&row[5]));
        assert_eq!(bits64(&g.e.expect("E")), mat(&row[6]));
        assert_eq!(bits64(&g.h.expect("H")), mat(&row[7]));
        let pose = g.cam2_from_cam1.expect("pose");
        assert_eq!(bits64(&pose.qvec), mat(&row[8]));
        assert_eq!(bits64(&pose.tvec), mat(&row[9]));

        // Same pair asked the other way: F and E transposed exactly, inliers swapped.
        let back = db
            .two_view_geometry(*b, *a)
            .expect("read")
            .expect("present");
        let f = g.f.expect("F");
        let ft = [f[0], f[3], f[6], f[1], f[4], f[7], f[2], f[5], f[8]];
        assert_eq!(bits64(&back.f.expect("F")), bits64(&ft));
        let swapped: Vec<[u32; 2]> = inliers.iter().map(|x| [x[1], x[0]]).collect();
        assert_eq!(back.inlier_matches, swapped);
        assert_eq!(
            db.two_view_geometry(*a, *b).expect("read").as_ref(),
            Some(g)
        );

        // Row-major F with x2ᵀ F x1 = 0: inliers lie near their epipolar lines (median
        // well under COLMAP's 4 px threshold; the transposed reading does not fit).
        if g.config == TwoViewConfig::Uncalibrated {
            let median_distance = |fm: Matrix3<f64>| {
                let mut d: Vec<f64> = g
                    .inlier_matches
                    .iter()
                    .map(|m| {
                        let p1 = keypoints[a].xy(m[0] as usize).expect("kp");
                        let p2 = keypoints[b].xy(m[1] as usize).expect("kp");
                        let x1 = Vector3::new(p1[0] as f64, p1[1] as f64, 1.0);
                        let x2 = Vector3::new(p2[0] as f64, p2[1] as f64, 1.0);
                        let line = fm * x1;
                        x2.dot(&line).abs() / line[0].hypot(line[1])
                    })
                    .collect();
                d.sort_by(f64::total_cmp);
                d[d.len() / 2]
            };
            let fm = Matrix3::from_row_slice(&f);
            let (med, med_t) = (median_distance(fm), median_distance(fm.transpose()));
            assert!(med < 2.0, "pair {a}-{b}: median epipolar distance {med} px");
            assert!(
                5.0 * med < med_t,
                "pair {a}-{b}: F fits transposed too ({med} vs {med_t})"
            );
            uncalibrated_checked += 1;
        }
    }
    assert!(
        uncalibrated_checked > 0,
        "no UNCALIBRATED pair to check F against"
    );
    drop(db);
    assert_eq!(
        std::fs::read(&path).expect("read db"),
        before,
        "reading changed the file"
    );
}

// ------------------------------------------------------------------ test 3

/// COLMAP 3.10's tables (from `src/colmap/scene/database.cc` at tag 3.10), written
/// compactly: `images` without priors, `pose_priors` keyed by image.
const SCHEMA_3_10: &str = "
CREATE TABLE cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, model INTEGER NOT NULL,
  width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
CREATE TABLE images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, name TEXT NOT NULL UNIQUE,
  camera_id INTEGER NOT NULL, CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647),
  FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX index_name ON images(name);
CREATE TABLE pose_priors (image_id INTEGER PRIMARY KEY NOT NULL, position BLOB,
  coordinate_system INTEGER NOT NULL, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE keypoints (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL,
  data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE descriptors (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL,
  data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE matches (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB);
CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL,
  cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL, F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB);
PRAGMA user_version = 3900;
";

/// COLMAP 3.12's additions (tag 3.12.0): rigs, their sensors, frames and frame data,
/// and the position covariance of pose priors.
const SCHEMA_3_12_EXTRA: &str = "
CREATE TABLE rigs (rig_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, ref_sensor_id INTEGER NOT NULL,
  ref_sensor_type INTEGER NOT NULL);
CREATE UNIQUE INDEX rig_ref_sensor_assignment ON rigs(ref_sensor_id, ref_sensor_type);
CREATE TABLE rig_sensors (rig_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL,
  sensor_from_rig BLOB, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX rig_sensor_assignment ON rig_sensors(sensor_id, sensor_type);
CREATE TABLE frames (frame_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, rig_id INTEGER NOT NULL,
  FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE TABLE frame_data (frame_id INTEGER NOT NULL, data_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL,
  sensor_type INTEGER NOT NULL, FOREIGN KEY(frame_id) REFERENCES frames(frame_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX frame_sensor_assignment ON frame_data(data_id, sensor_type);
ALTER TABLE pose_priors ADD COLUMN position_covariance BLOB DEFAULT NULL;
";

/// COLMAP 4.x: `descriptors.type` (feature extractor type, NOT NULL).
const SCHEMA_4_EXTRA: &str = "
ALTER TABLE descriptors ADD COLUMN type INTEGER NOT NULL DEFAULT 0;
PRAGMA user_version = 4010100;
";

fn f64_blob(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A database with the given schema and rows COLMAP's own tools would have written:
/// 3 images of one camera, a rig with two sensors, one frame per image, a prior.
fn seeded_newer_db(path: &Path, extra: &[&str]) {
    let conn = Connection::open(path).expect("open");
    conn.execute_batch(SCHEMA_3_10).expect("3.10 schema");
    for sql in extra {
        conn.execute_batch(sql).expect("newer schema");
    }
    let params = f64_blob(&[600.0, 320.0, 240.0, 0.01]);
    conn.execute(
        "INSERT INTO cameras VALUES (1, 2, 640, 480, ?1, 0)",
        [&params],
    )
    .expect("camera");
    for i in 1..=3 {
        conn.execute(
            "INSERT INTO images(image_id, name, camera_id) VALUES (?1, ?2, 1)",
            rusqlite::params![i, format!("img{i}.jpg")],
        )
        .expect("image");
    }
    conn.execute(
        "INSERT INTO pose_priors(image_id, position, coordinate_system) VALUES (1, ?1, 1)",
        [&f64_blob(&[8.5, 47.3, 410.0])],
    )
    .expect("prior");
    let has_rigs = extra.iter().any(|s| s.contains("rigs"));
    if has_rigs {
        conn.execute_batch(
            "INSERT INTO rigs VALUES (1, 1, 1);
             INSERT INTO frames VALUES (1, 1), (2, 1), (3, 1);
             INSERT INTO frame_data VALUES (1, 1, 1, 1), (2, 2, 1, 1), (3, 3, 1, 1);",
        )
        .expect("rigs and frames");
        conn.execute(
            "INSERT INTO rig_sensors VALUES (1, 2, 1, ?1)",
            [&f64_blob(&[1.0, 0.0, 0.0, 0.0, 0.12, 0.0, 0.0])],
        )
        .expect("rig sensor");
    }
}

const UNTOUCHED: [&str; 8] = [
    "cameras",
    "images",
    "pose_priors",
    "descriptors",
    "rigs",
    "rig_sensors",
    "frames",
    "frame_data",
];

fn snapshot(conn: &Connection) -> Vec<(String, Vec<Vec<Value>>)> {
    let tables: Vec<String> = master(conn)
        .into_iter()
        .filter(|r| r.0 == "table")
        .map(|r| r.1)
        .collect();
    UNTOUCHED
        .iter()
        .filter(|t| tables.iter().any(|n| n == *t))
        .map(|t| (t.to_string(), table_dump(conn, t)))
        .collect()
}

#[test]
fn newer_schemas_are_left_intact() {
    let cases: [(&str, Vec<&str>, SchemaGeneration); 3] = [
        ("3.10", vec![], SchemaGeneration::V3_10),
        ("3.12", vec![SCHEMA_3_12_EXTRA], SchemaGeneration::V3_12),
        (
            "4.x",
            vec![SCHEMA_3_12_EXTRA, SCHEMA_4_EXTRA],
            SchemaGeneration::V4,
        ),
    ];
    for (label, extra, generation) in cases {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("newer.db");
        seeded_newer_db(&path, &extra);
        let raw = Connection::open(&path).expect("raw");
        let master_before = master(&raw);
        let rows_before = snapshot(&raw);
        let version_before = pragma(&raw, "user_version");
        if generation >= SchemaGeneration::V3_12 {
            assert_eq!(
                table_dump(&raw, "frames").len(),
                3,
                "{label}: seeded frames"
            );
        }

        let mut db = Database::open(&path).expect("open");
        assert_eq!(db.generation(), generation, "{label}");
        assert!(
            !db.has_image_priors(),
            "{label}: no prior columns in images"
        );
        let mut w = db.writer(false).expect("writer");
        for id in 1..=3u32 {
            let kp = Keypoints::from_xy(&[[10.5, 20.5], [30.5, 40.5], [50.5, 60.5]]);
            assert_eq!(
                w.write_keypoints(id, &kp).expect("keypoints"),
                WriteOutcome::Inserted
            );
        }
        // Asked as (2, 1): stored as pair (1, 2) with columns swapped.
        w.write_matches(2, 1, &[[0, 1], [2, 0]]).expect("matches");
        let g = TwoViewGeometry::from_inliers(TwoViewConfig::Uncalibrated, vec![[0, 1], [1, 2]]);
        w.write_two_view_geometry(1, 3, &g).expect("geometry");
        // Priors have no column in these schemas: refused, not dropped silently.
        let with_priors = ImageRecord {
            priors: Some(ImagePriors {
                qvec: [1.0, 0.0, 0.0, 0.0],
                tvec: [1.0, 2.0, 3.0],
            }),
            ..image(0, "new.jpg", 1)
        };
        let err = w.add_image(&with_priors).expect_err("priors refused");
        assert!(err.to_string().contains("prior"), "{err}");
        // Descriptors on 4.x need their type.
        if generation == SchemaGeneration::V4 {
            let d = Descriptors::new(128, vec![7; 128], None).expect("desc");
            let err = w.write_descriptors(1, &d).expect_err("type required");
            assert!(err.to_string().contains("type"), "{err}");
        }
        w.commit().expect("commit");
        drop(db);

        let raw = Connection::open(&path).expect("raw");
        assert_eq!(master(&raw), master_before, "{label}: schema changed");
        assert_eq!(snapshot(&raw), rows_before, "{label}: other rows changed");
        assert_eq!(
            pragma(&raw, "user_version"),
            version_before,
            "{label}: user_version"
        );
        let m: (i64, i64, i64, Vec<u8>) = raw
            .query_row("SELECT pair_id, rows, cols, data FROM matches", [], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
            })
            .expect("matches row");
        assert_eq!(m.0, 2_147_483_647 + 2);
        assert_eq!((m.1, m.2), (2, 2));
        let stored: Vec<u32> = le_f32_bits(&m.3);
        assert_eq!(
            stored,
            vec![1, 0, 0, 2],
            "{label}: columns swapped for (2, 1)"
        );
        let (f, q): (Option<Vec<u8>>, Option<Vec<u8>>) = raw
            .query_row("SELECT F, qvec FROM two_view_geometries", [], |r| {
                Ok((r.get(0)?, r.get(1)?))
            })
            .expect("geometry row");
        if generation == SchemaGeneration::V4 {
            assert_eq!((f, q), (None, None), "4.x: unset F and pose are NULL");
        } else {
            assert_eq!(
                f,
                Some(vec![0u8; 72]),
                "{label}: unset F is zeros as in 3.x"
            );
            assert_eq!(q, Some(vec![0u8; 32]));
        }
    }
}

// ------------------------------------------------------------------ test 4

struct LockHolder {
    child: std::process::Child,
}

impl LockHolder {
    /// A child `sqlite3` that holds `BEGIN EXCLUSIVE` on `path` until dropped.
    fn hold(path: &Path) -> Self {
        let mut child = Command::new("sqlite3")
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("spawn sqlite3");
        let stdin = child.stdin.as_mut().expect("stdin");
        stdin
            .write_all(b"BEGIN EXCLUSIVE;\nSELECT 'locked';\n")
            .expect("write");
        stdin.flush().expect("flush");
        let mut line = String::new();
        BufReader::new(child.stdout.as_mut().expect("stdout"))
            .read_line(&mut line)
            .expect("read");
        assert_eq!(line.trim(), "locked");
        Self { child }
    }
}

impl Drop for LockHolder {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn demo_db(path: &Path) {
    let mut db = Database::create(path).expect("create");
    let mut w = db.writer(false).expect("writer");
    let cam = w.add_camera(&pinhole(0)).expect("camera");
    w.add_image(&image(0, "a.jpg", cam)).expect("image a");
    w.add_image(&image(0, "b.jpg", cam)).expect("image b");
    w.commit().expect("commit");
}

#[test]
fn locked_database_gives_a_clear_error() {
    if sqlite3().is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let short = OpenOptions {
        busy_timeout: Duration::from_millis(300),
    };

    // WAL (as COLMAP makes it): opening reads fine, the write transaction times out.
    let path = dir.path().join("wal.db");
    demo_db(&path);
    let before = {
        let raw = Connection::open(&path).expect("raw");
        (
            master(&raw),
            table_dump(&raw, "images"),
            table_dump(&raw, "matches"),
        )
    };
    {
        let _lock = LockHolder::hold(&path);
        let mut db = Database::open_with(&path, &short).expect("open while locked (WAL)");
        let t0 = Instant::now();
        let err = db.writer(false).expect_err("must be locked");
        let waited = t0.elapsed();
        assert!(matches!(err, DatabaseError::Locked { .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains(path.to_str().expect("utf8")), "{msg}");
        assert!(msg.contains("locked"), "{msg}");
        assert!(
            waited >= Duration::from_millis(250),
            "did not wait: {waited:?}"
        );
    }
    let raw = Connection::open(&path).expect("raw");
    assert_eq!(
        (
            master(&raw),
            table_dump(&raw, "images"),
            table_dump(&raw, "matches")
        ),
        before
    );
    drop(raw);

    // Rollback journal: an exclusive lock blocks even opening.
    let path2 = dir.path().join("journal.db");
    demo_db(&path2);
    Connection::open(&path2)
        .expect("raw")
        .query_row("PRAGMA journal_mode=DELETE", [], |r| r.get::<_, String>(0))
        .expect("journal mode");
    let size_before = std::fs::read(&path2).expect("read");
    {
        let _lock = LockHolder::hold(&path2);
        let err = Database::open_with(&path2, &short).expect_err("locked");
        assert!(matches!(err, DatabaseError::Locked { .. }), "{err:?}");
        assert!(
            err.to_string().contains(path2.to_str().expect("utf8")),
            "{err}"
        );
    }
    assert_eq!(
        std::fs::read(&path2).expect("read"),
        size_before,
        "database changed"
    );

    // A second writer waits for the first (default 10 s timeout) instead of failing.
    let path3 = dir.path().join("two_writers.db");
    demo_db(&path3);
    let (tx, rx) = std::sync::mpsc::channel();
    let p = path3.clone();
    let first = std::thread::spawn(move || {
        let mut db = Database::open(&p).expect("open 1");
        let mut w = db.writer(false).expect("writer 1");
        w.write_matches(1, 2, &[[0, 0]]).expect("matches 1");
        tx.send(()).expect("signal");
        std::thread::sleep(Duration::from_millis(500));
        w.commit().expect("commit 1");
    });
    rx.recv().expect("first writer started");
    let mut db = Database::open(&path3).expect("open 2");
    let t0 = Instant::now();
    let mut w = db
        .writer(false)
        .expect("second writer waits, then gets the lock");
    assert!(
        t0.elapsed() >= Duration::from_millis(200),
        "second writer did not wait"
    );
    let outcome = w.write_matches(2, 1, &[[5, 5]]).expect("matches 2");
    assert_eq!(
        outcome,
        WriteOutcome::Skipped,
        "the first writer's pair is kept"
    );
    let report = w.commit().expect("commit 2");
    assert_eq!(report.skipped.len(), 1);
    first.join().expect("first thread");
    assert_eq!(db.matches(1, 2).expect("read"), Some(vec![[0, 0]]));
}

// ------------------------------------------------------------------ test 5

/// pair_id, data, config, F, E, H, qvec, tvec as stored.
type RawGeometryRow = (
    i64,
    Vec<u8>,
    i64,
    Vec<u8>,
    Vec<u8>,
    Vec<u8>,
    Vec<u8>,
    Vec<u8>,
);

fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
}

fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[3 * r + c] = m[(r, c)];
        }
    }
    out
}

#[test]
fn pair_swap_and_inversion_follow_geometry() {
    // Pair ids: COLMAP's formula, evaluated independently in u128.
    for (a, b) in [(1u32, 2u32), (7, 3), (2_147_483_646, 1), (5, 2_147_483_646)] {
        let (lo, hi) = (a.min(b) as u128, a.max(b) as u128);
        let want = 2_147_483_647u128 * lo + hi;
        assert_eq!(image_ids_to_pair_id(a, b) as u128, want);
        assert_eq!(image_ids_to_pair_id(b, a) as u128, want);
        assert_eq!(pair_id_to_image_ids(want as u64), (a.min(b), a.max(b)));
    }

    // Two cameras: image 7 is camera 1 (the geometry's first image), image 3 is camera 2.
    let k1 = Matrix3::new(800.0, 0.0, 320.5, 0.0, 790.0, 240.5, 0.0, 0.0, 1.0);
    let k2 = Matrix3::new(650.0, 0.0, 300.0, 0.0, 655.0, 250.0, 0.0, 0.0, 1.0);
    let rot = Rotation3::from_scaled_axis(Vector3::new(0.05, -0.2, 0.03));
    let r = *rot.matrix();
    let t = Vector3::new(-0.8, 0.1, 0.05);
    // Points on the plane nᵀX = d in camera 1, in front of both cameras.
    let n = Vector3::new(0.1, -0.05, 1.0).normalize();
    let d = 5.0;
    let mut pts1 = Vec::new();
    for i in 0..12 {
        let u = (i % 4) as f64 - 1.5;
        let v = (i / 4) as f64 - 1.0;
        let mut x = Vector3::new(u, v, 0.0);
        x.z = (d - n.x * x.x - n.y * x.y) / n.z;
        pts1.push(x);
    }
    let project = |k: &Matrix3<f64>, x: &Vector3<f64>| {
        let p = k * x;
        Vector3::new(p.x / p.z, p.y / p.z, 1.0)
    };
    let xs1: Vec<_> = pts1.iter().map(|x| project(&k1, x)).collect();
    let xs2: Vec<_> = pts1.iter().map(|x| project(&k2, &(r * x + t))).collect();
    let e = skew(&t) * r;
    let k1_inv = k1.try_inverse().expect("K1");
    let k2_inv = k2.try_inverse().expect("K2");
    let f = k2_inv.transpose() * e * k1_inv;
    let h = k2 * (r + t * n.transpose() / d) * k1_inv;
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
    let geometry = TwoViewGeometry {
        config: TwoViewConfig::Calibrated,
        inlier_matches: (0..12u32).map(|i| [i, 20 + i]).collect(),
        f: Some(row_major(&f)),
        e: Some(row_major(&e)),
        h: Some(row_major(&h)),
        cam2_from_cam1: Some(RelativePose {
            qvec: [q.w, q.i, q.j, q.k],
            tvec: [t.x, t.y, t.z],
        }),
    };
    // Sanity of the construction itself.
    for (x1, x2) in xs1.iter().zip(&xs2) {
        assert!((x2.transpose() * f * x1)[0].abs() < 1e-9);
    }

    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("pairs.db");
    let mut db = Database::create(&path).expect("create");
    let mut w = db.writer(false).expect("writer");
    let cam = w.add_camera(&pinhole(0)).expect("camera");
    for id in [3u32, 7] {
        w.write_image(&image(id, &format!("img{id}.png"), cam))
            .expect("image");
    }
    let matches: Vec<[u32; 2]> = (0..12u32).map(|i| [i, 20 + i]).collect();
    assert_eq!(
        w.write_matches(7, 3, &matches).expect("m"),
        WriteOutcome::Inserted
    );
    assert_eq!(
        w.write_two_view_geometry(7, 3, &geometry).expect("g"),
        WriteOutcome::Inserted
    );
    // A second write without overwrite is a reported skip, the row unchanged.
    let other = TwoViewGeometry::from_inliers(TwoViewConfig::Degenerate, vec![]);
    assert_eq!(
        w.write_two_view_geometry(3, 7, &other).expect("g"),
        WriteOutcome::Skipped
    );
    let report = w.commit().expect("commit");
    assert_eq!(report.skipped.len(), 1, "{report:?}");

    // The stored row, decoded here: pair (3, 7), so image1 = 3 (camera 2).
    let raw = Connection::open(&path).expect("raw");
    let row: RawGeometryRow = raw
        .query_row(
            "SELECT pair_id, data, config, F, E, H, qvec, tvec FROM two_view_geometries",
            [],
            |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                    r.get(6)?,
                    r.get(7)?,
                ))
            },
        )
        .expect("row");
    assert_eq!(row.0 as u64, 2_147_483_647 * 3 + 7);
    assert_eq!(row.2, 2);
    let inl = le_f32_bits(&row.1);
    assert_eq!(
        &inl[..4],
        &[20, 0, 21, 1],
        "match columns swapped: [in 3, in 7]"
    );
    let fs = Matrix3::from_row_slice(&le_f64(&row.3));
    let es = Matrix3::from_row_slice(&le_f64(&row.4));
    let hs = Matrix3::from_row_slice(&le_f64(&row.5));
    for (x7, x3) in xs1.iter().zip(&xs2) {
        // x_7ᵀ F_stored x_3 = 0: the stored F maps image 3 to epipolar lines in image 7.
        assert!((x7.transpose() * fs * x3)[0].abs() < 1e-9);
        let (n7, n3) = (k1_inv * x7, k2_inv * x3);
        assert!((n7.transpose() * es * n3)[0].abs() < 1e-9);
        // x_7 ~ H_stored x_3 for the plane's points.
        let p = hs * x3;
        assert!((p.x / p.z - x7.x).abs() < 1e-6 && (p.y / p.z - x7.y).abs() < 1e-6);
    }
    // Stored pose is cam7_from_cam3 = (R, t)⁻¹ = (Rᵀ, −Rᵀ t).
    let qs = le_f64(&row.6);
    let ts = Vector3::from_column_slice(&le_f64(&row.7));
    let r_s = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        qs[0], qs[1], qs[2], qs[3],
    ))
    .to_rotation_matrix();
    assert!((r_s.matrix() - r.transpose()).norm() < 1e-12);
    assert!((ts - (-(r.transpose() * t))).norm() < 1e-12);
    let mraw: Vec<u8> = raw
        .query_row("SELECT data FROM matches", [], |r| r.get(0))
        .expect("m");
    assert_eq!(&le_f32_bits(&mraw)[..2], &[20, 0]);

    // Read back as written (7, 3): the original values; as stored (3, 7): the inverse.
    let back = db.two_view_geometry(7, 3).expect("read").expect("present");
    assert_eq!(back.inlier_matches, geometry.inlier_matches);
    assert_eq!(back.f, geometry.f, "F transposed twice is bit-exact");
    assert_eq!(back.e, geometry.e);
    let hb = Matrix3::from_row_slice(&back.h.expect("H"));
    assert!((hb - h).norm() / h.norm() < 1e-12);
    let pb = back.cam2_from_cam1.expect("pose");
    for (a, b) in pb.qvec.iter().zip([q.w, q.i, q.j, q.k]) {
        assert!((a - b).abs() < 1e-12);
    }
    assert!((Vector3::from_column_slice(&pb.tvec) - t).norm() < 1e-12);
    assert_eq!(db.matches(7, 3).expect("read"), Some(matches.clone()));
    let stored = db.two_view_geometry(3, 7).expect("read").expect("present");
    assert_eq!(stored.inlier_matches[0], [20, 0]);
}
