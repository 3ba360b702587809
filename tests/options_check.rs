//! Every options struct's `check()` accepts its defaults and names the option a bad
//! value is given to (as COLMAP's `Options::Check`).
use tiepoint::eval::pair_pose::PairEvalOptions;
use tiepoint::geometry::verify::VerifyOptions;
use tiepoint::image::PatchMatchOptions;
use tiepoint::matcher::subpixel::SubpixelOptions;
use tiepoint::refine::track::{PatchRefineOptions, TrackRefineError};

#[test]
fn defaults_pass_their_checks() {
    PatchMatchOptions::default()
        .check()
        .expect("patch defaults");
    PatchRefineOptions::default()
        .check()
        .expect("track defaults");
    SubpixelOptions::default()
        .check()
        .expect("subpixel defaults");
    VerifyOptions::default().check().expect("verify defaults");
    PairEvalOptions::default()
        .check()
        .expect("pair eval defaults");
}

#[test]
fn a_bad_value_is_named() {
    let e = VerifyOptions {
        max_error_px: 0.0,
        ..VerifyOptions::default()
    }
    .check()
    .unwrap_err();
    assert_eq!((e.name, e.value.as_str()), ("max_error_px", "0"));
    let e = PairEvalOptions {
        ransac_confidence: 1.0,
        ..PairEvalOptions::default()
    }
    .check()
    .unwrap_err();
    assert_eq!(e.name, "ransac_confidence");
    let e = SubpixelOptions {
        min_neighbours: 2,
        ..SubpixelOptions::default()
    }
    .check()
    .unwrap_err();
    assert_eq!(e.name, "subpixel min_neighbours");
    let e = PatchMatchOptions {
        min_isotropy: 1.5,
        ..PatchMatchOptions::default()
    }
    .check()
    .unwrap_err();
    assert_eq!(e.name, "min_isotropy");
    let track = PatchRefineOptions {
        patch: PatchMatchOptions {
            half_window: 1,
            ..PatchMatchOptions::default()
        },
        ..PatchRefineOptions::default()
    };
    assert!(matches!(
        track.check(),
        Err(TrackRefineError::InvalidOption {
            name: "half_window",
            ..
        })
    ));
}
