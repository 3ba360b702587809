//! The raw-matches-only mode of the tracks writer (`--verify colmap`): keypoints and
//! matches are written, the pairs' two-view geometries removed in the same
//! transaction, and nothing is replaced without `overwrite`.
use std::path::Path;

use tiepoint::colmap::database::{CameraRecord, Database, ImageRecord};
use tiepoint::colmap::CameraModel;
use tiepoint::tracks::writer::write_raw_matches;
use tiepoint::tracks::{apply, write_tracked, PairMatches, TrackStrategy, VerifyOptions};

const SIZE: [u32; 2] = [640, 480];

/// Three images of one camera.
fn database(path: &Path) -> Database {
    let mut db = Database::create(path).unwrap();
    let mut w = db.writer(false).unwrap();
    w.write_camera(&CameraRecord {
        camera_id: 1,
        model: CameraModel::SimplePinhole,
        width: u64::from(SIZE[0]),
        height: u64::from(SIZE[1]),
        params: vec![500.0, 320.0, 240.0],
        prior_focal_length: false,
    })
    .unwrap();
    for (image_id, name) in [(1, "a.png"), (2, "b.png"), (3, "c.png")] {
        w.write_image(&ImageRecord {
            image_id,
            name: name.into(),
            camera_id: 1,
            priors: None,
        })
        .unwrap();
    }
    w.commit().unwrap();
    db
}

/// `n` matches of a sideways camera motion: points on a fronto-parallel plane at
/// varying depth seen by two cameras one unit apart, so the pair has an F.
fn pair(image_id1: u32, image_id2: u32, n: usize) -> PairMatches {
    let mut p = PairMatches {
        image_id1,
        image_id2,
        size1: SIZE,
        size2: SIZE,
        points1: Vec::new(),
        points2: Vec::new(),
        confidence: Vec::new(),
    };
    for i in 0..n {
        // u in [140, 589]: after a disparity of at most 125 px still inside the image.
        let (u, v) = ((i * 37 % 450) as f32 + 140.0, (i * 53 % 380) as f32 + 50.0);
        let depth = 4.0 + (i % 7) as f32;
        let disparity = 500.0 / depth;
        p.points1.push([u, v]);
        p.points2.push([u - disparity, v]);
        p.confidence.push(0.9);
    }
    p
}

fn geometry_count(db: &Database) -> usize {
    db.all_two_view_geometries().unwrap().len()
}

#[test]
fn raw_mode_writes_matches_and_no_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let mut db = database(&dir.path().join("db.db"));
    let tracked = apply(TrackStrategy::None, &[pair(1, 2, 60)]).unwrap();
    let summary = write_raw_matches(&mut db, &tracked, false).unwrap();
    assert!(summary.verifications.is_empty());
    assert_eq!(summary.keypoints, 120);
    assert_eq!(db.matches(1, 2).unwrap().map(|m| m.len()), Some(60));
    assert_eq!(geometry_count(&db), 0);
    assert_eq!(db.keypoints(1).unwrap().map(|k| k.rows()), Some(60));
}

#[test]
fn raw_mode_removes_old_geometries_only_with_overwrite() {
    let dir = tempfile::tempdir().unwrap();
    let mut db = database(&dir.path().join("db.db"));
    let pairs = [pair(1, 2, 60), pair(2, 3, 40)];
    let tracked = apply(TrackStrategy::None, &pairs).unwrap();
    write_tracked(&mut db, &tracked, &VerifyOptions::default(), false).unwrap();
    assert_eq!(geometry_count(&db), 2);
    let verified = db.two_view_geometry(1, 2).unwrap().unwrap();
    assert!(!verified.inlier_matches.is_empty());

    // Without overwrite: the existing rows fail the write and nothing changes.
    let err = write_raw_matches(&mut db, &tracked, false).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("two-view geometry of images 1 and 2 exists"),
        "{text}"
    );
    assert_eq!(geometry_count(&db), 2);
    assert_eq!(db.two_view_geometry(1, 2).unwrap().unwrap(), verified);

    // With overwrite: only the pairs written lose their geometry; raw matches stay.
    let only_first = apply(TrackStrategy::None, &pairs[..1]).unwrap();
    write_raw_matches(&mut db, &only_first, true).unwrap();
    assert!(db.two_view_geometry(1, 2).unwrap().is_none());
    assert_eq!(db.matches(1, 2).unwrap().map(|m| m.len()), Some(60));
    // Pair (2, 3) touches image 2, whose keypoints were rewritten: the writer clears
    // it (empty matches, a geometry without inliers) as in verified mode.
    let cleared = db.two_view_geometry(2, 3).unwrap().unwrap();
    assert!(cleared.inlier_matches.is_empty());
}
