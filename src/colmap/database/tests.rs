//! Unit tests on in-memory and temporary databases: corrupt rows, overwrite rules,
//! rollback, open errors. The tests against the COLMAP binary are in
//! `tests/database_colmap.rs`.
use super::*;

fn camera() -> CameraRecord {
    CameraRecord {
        camera_id: 0,
        model: CameraModel::SimpleRadial,
        width: 100,
        height: 80,
        params: vec![120.0, 50.0, 40.0, 0.0],
        prior_focal_length: false,
    }
}

fn image(name: &str, camera_id: u32) -> ImageRecord {
    ImageRecord {
        image_id: 0,
        name: name.to_string(),
        camera_id,
        priors: None,
    }
}

/// An in-memory database with one camera and images 1 and 2 with 3 keypoints each.
fn seeded() -> Database {
    let mut db = Database::in_memory().expect("in memory");
    let mut w = db.writer(false).expect("writer");
    let cam = w.add_camera(&camera()).expect("camera");
    for name in ["a.png", "b.png"] {
        let (id, outcome) = w.add_image(&image(name, cam)).expect("image");
        assert_eq!(outcome, WriteOutcome::Inserted);
        let kp = Keypoints::from_xy(&[[0.5, 0.5], [10.5, 3.5], [99.5, 79.5]]);
        w.write_keypoints(id, &kp).expect("keypoints");
    }
    w.commit().expect("commit");
    db
}

fn corrupt_key(err: DatabaseError) -> (&'static str, String) {
    match err {
        DatabaseError::Corrupt { table, key, .. } => (table, key),
        other => panic!("expected a Corrupt error, got {other:?}"),
    }
}

#[test]
fn corrupt_rows_are_typed_errors_naming_table_and_row() {
    let db = seeded();
    let c = db.conn();
    // rows × cols far beyond the blob: no allocation, an error.
    c.execute(
        "UPDATE keypoints SET rows = 4000000000000 WHERE image_id = 1",
        [],
    )
    .expect("update");
    let (t, k) = corrupt_key(db.keypoints(1).expect_err("corrupt"));
    assert_eq!((t, k.as_str()), ("keypoints", "image_id 1"));
    c.execute(
        "UPDATE keypoints SET rows = 3, cols = 5 WHERE image_id = 2",
        [],
    )
    .expect("update");
    assert!(db.keypoints(2).is_err());

    c.execute(
        "INSERT INTO matches VALUES (2147483649, 2, 3, zeroblob(24))",
        [],
    )
    .expect("insert");
    let (t, k) = corrupt_key(db.matches(2, 1).expect_err("cols 3"));
    assert_eq!(t, "matches");
    assert!(k.contains("images 1, 2"), "{k}");

    c.execute(
        "INSERT INTO two_view_geometries(pair_id, rows, cols, data, config, F) \
         VALUES (2147483649, 0, 2, NULL, 42, NULL)",
        [],
    )
    .expect("insert");
    let err = db.two_view_geometry(1, 2).expect_err("config 42");
    assert!(err.to_string().contains("unknown config 42"), "{err}");
    c.execute(
        "UPDATE two_view_geometries SET config = 2, F = zeroblob(71) WHERE pair_id = 2147483649",
        [],
    )
    .expect("update");
    let err = db.two_view_geometry(1, 2).expect_err("F of 71 bytes");
    assert!(err.to_string().contains("F:"), "{err}");

    c.execute("UPDATE cameras SET params = zeroblob(8)", [])
        .expect("update");
    let (t, _) = corrupt_key(db.cameras().expect_err("short params"));
    assert_eq!(t, "cameras");
    c.execute("UPDATE cameras SET params = zeroblob(32), model = 99", [])
        .expect("update");
    let err = db.camera(1).expect_err("model 99");
    assert!(
        err.to_string().contains("unknown camera model id 99"),
        "{err}"
    );

    c.execute(
        "INSERT INTO descriptors VALUES (1, 1, 128, 'not a blob')",
        [],
    )
    .expect("insert");
    let (t, _) = corrupt_key(db.descriptors(1).expect_err("text data"));
    assert_eq!(t, "descriptors");
}

#[test]
fn nothing_is_replaced_without_overwrite() {
    let mut db = seeded();
    let kp_new = Keypoints::from_xy(&[[1.5, 1.5]]);
    let mut w = db.writer(false).expect("writer");
    assert_eq!(
        w.write_keypoints(1, &kp_new).expect("kp"),
        WriteOutcome::Skipped
    );
    assert_eq!(
        w.add_image(&image("a.png", 1)).expect("image"),
        (1, WriteOutcome::Skipped)
    );
    assert_eq!(
        w.write_matches(1, 2, &[[0, 1]]).expect("m"),
        WriteOutcome::Inserted
    );
    assert_eq!(
        w.write_matches(2, 1, &[[2, 2]]).expect("m"),
        WriteOutcome::Skipped
    );
    let report = w.commit().expect("commit");
    assert_eq!(report.inserted, 1);
    assert_eq!(report.skipped.len(), 3, "{report:?}");
    assert_eq!(db.keypoints(1).expect("kp").expect("kp").rows(), 3);
    assert_eq!(db.matches(1, 2).expect("m"), Some(vec![[0, 1]]));

    let mut w = db.writer(true).expect("writer");
    assert_eq!(
        w.write_keypoints(1, &kp_new).expect("kp"),
        WriteOutcome::Replaced
    );
    assert_eq!(
        w.write_matches(2, 1, &[[2, 0]]).expect("m"),
        WriteOutcome::Replaced
    );
    w.commit().expect("commit");
    assert_eq!(db.keypoints(1).expect("kp"), Some(kp_new));
    assert_eq!(db.matches(1, 2).expect("m"), Some(vec![[0, 2]]));
    // Replacing an image updates it in place: its keypoints survive.
    let mut w = db.writer(true).expect("writer");
    let (id, outcome) = w.add_image(&image("b.png", 1)).expect("image");
    assert_eq!((id, outcome), (2, WriteOutcome::Replaced));
    w.commit().expect("commit");
    assert!(db.keypoints(2).expect("kp").is_some());
}

#[test]
fn dropped_writer_rolls_back_its_open_batch_only() {
    let mut db = seeded();
    {
        let mut w = db.writer(false).expect("writer");
        w.write_matches(1, 2, &[[0, 0]]).expect("m");
        w.commit_batch().expect("batch");
        let g = TwoViewGeometry::from_inliers(TwoViewConfig::Calibrated, vec![[0, 0]]);
        w.write_two_view_geometry(1, 2, &g).expect("g");
        // dropped without commit
    }
    assert!(db.matches(1, 2).expect("m").is_some());
    assert!(db.two_view_geometry(1, 2).expect("g").is_none());
}

#[test]
fn invalid_writes_are_refused() {
    let mut db = seeded();
    let mut w = db.writer(false).expect("writer");
    let err = w.write_matches(1, 1, &[[0, 0]]).expect_err("same image");
    assert!(matches!(err, DatabaseError::InvalidInput { .. }), "{err}");
    let err = w.write_matches(1, 9, &[[0, 0]]).expect_err("no image 9");
    assert!(err.to_string().contains("image_id 9"), "{err}");
    let mut bad = camera();
    bad.params.pop();
    assert!(w.add_camera(&bad).is_err());
    assert!(
        w.add_image(&image("c.png", 5)).is_err(),
        "camera 5 does not exist"
    );
    let mut far = image("d.png", 1);
    far.image_id = 2_147_483_647;
    assert!(w.write_image(&far).is_err());
    w.commit().expect("commit");
}

#[test]
fn priors_and_empty_geometries_as_colmap_3_8_stores_them() {
    let mut db = seeded();
    let mut w = db.writer(false).expect("writer");
    let mut im = image("gps.jpg", 1);
    im.priors = Some(ImagePriors {
        qvec: [f64::NAN; 4],
        tvec: [47.37, 8.54, 410.0],
    });
    let (id, _) = w.add_image(&im).expect("image");
    let empty = TwoViewGeometry::from_inliers(TwoViewConfig::Degenerate, vec![]);
    w.write_two_view_geometry(2, 1, &empty).expect("g");
    w.commit().expect("commit");

    let nulls: i64 = db
        .conn()
        .query_row(
            "SELECT (prior_qw IS NULL) + (prior_qz IS NULL) + (prior_tx IS NULL) FROM images \
             WHERE image_id = ?1",
            [i64::from(id)],
            |r| r.get(0),
        )
        .expect("row");
    assert_eq!(nulls, 2, "NaN stored as NULL, values as REAL");
    let back = db.image(id).expect("image").expect("present");
    assert_eq!(back.priors.map(|p| p.tvec), Some([47.37, 8.54, 410.0]));
    assert!(back
        .priors
        .is_some_and(|p| p.qvec.iter().all(|q| q.is_nan())));

    let row: (i64, i64, bool, bool, bool) = db
        .conn()
        .query_row(
            "SELECT rows, cols, data IS NULL, F IS NULL, qvec IS NULL FROM two_view_geometries",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)),
        )
        .expect("row");
    assert_eq!(row, (0, 2, true, true, true));
    let g = db.two_view_geometry(1, 2).expect("g").expect("present");
    assert_eq!(g, empty);
}

#[test]
fn open_errors_name_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("missing.db");
    assert!(matches!(
        Database::open(&missing),
        Err(DatabaseError::NotFound { .. })
    ));

    let garbage = dir.path().join("garbage.db");
    std::fs::write(&garbage, vec![0x5a; 4096]).expect("write");
    let err = Database::open(&garbage).expect_err("garbage");
    assert!(err.to_string().contains("garbage.db"), "{err}");

    let other = dir.path().join("other.db");
    Connection::open(&other)
        .expect("open")
        .execute_batch("CREATE TABLE t(x)")
        .expect("table");
    let err = Database::open(&other).expect_err("not colmap");
    assert!(
        matches!(err, DatabaseError::NotAColmapDatabase { .. }),
        "{err}"
    );
    assert!(
        Database::open_or_create(&other).is_err(),
        "never adds tables beside others"
    );

    let empty = dir.path().join("empty.db");
    std::fs::write(&empty, b"").expect("write");
    let db = Database::open_or_create(&empty).expect("empty file gets the schema");
    assert_eq!(db.generation(), SchemaGeneration::V3_8);
    assert_eq!(db.user_version(), COLMAP_3_8_USER_VERSION);
}

#[test]
fn read_only_databases_are_never_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("ro.db");
    {
        let mut db = Database::create(&path).expect("create");
        let mut w = db.writer(false).expect("writer");
        let cam = w.add_camera(&camera()).expect("camera");
        w.add_image(&image("a.png", cam)).expect("image");
        w.add_image(&image("b.png", cam)).expect("image");
        w.commit().expect("commit");
    }
    let before = std::fs::read(&path).expect("read");
    let mut db = Database::open_read_only(&path).expect("open");
    assert_eq!(db.images().expect("images").len(), 2);
    let result = db
        .writer(false)
        .and_then(|mut w| w.write_matches(1, 2, &[[0, 0]]).map(|_| w))
        .and_then(|w| w.commit());
    let err = result.expect_err("read-only");
    assert!(err.to_string().contains("ro.db"), "{err}");
    drop(db);
    assert_eq!(std::fs::read(&path).expect("read"), before);
}
