//! Fine decoding with known shifts: synthetic logits peaked at a known window cell must
//! give the pixel coordinates derived by hand from the stated convention (moved point at
//! the bin middle `x + 0.5` from its cell's first pixel, held point at its cell centre
//! `+3.5`, at network resolution; then `(u + 0.5) · original / network` per axis), in both
//! directions, with non-unit resize ratios that differ per axis.
use tiepoint::matcher::coarse::CoarseMatch;
use tiepoint::matcher::fine::{
    decode_offset, refine_bidirectional, Anchor, FineError, FineOptions, GridGeometry, Image,
    OffsetDecoding, WindowOrigin, FINE_LOGITS,
};

/// Logits with `peak` at window cell (x, y), zero elsewhere.
fn peaked(x: usize, y: usize, peak: f32) -> Vec<f32> {
    let mut l = vec![0.0f32; FINE_LOGITS];
    l[y * 8 + x] = peak;
    l
}

fn close(got: [f64; 2], want: [f64; 2], tol: f64) -> bool {
    (got[0] - want[0]).abs() <= tol && (got[1] - want[1]).abs() <= tol
}

// A: 1000×750 original, network 640×480 (80×60 cells) -> ratios 1.5625, 1.5625.
// B: 3000×1000 original, network 960×352 (120×44 cells) -> ratios 3.125, 2.8409...
const GRID_A: GridGeometry = GridGeometry {
    network_width: 640,
    network_height: 480,
    original_width: 1000,
    original_height: 750,
};
const GRID_B: GridGeometry = GridGeometry {
    network_width: 960,
    network_height: 352,
    original_width: 3000,
    original_height: 1000,
};

#[test]
fn decoded_offsets_follow_the_stated_bins() {
    let sharp = 30.0; // softmax(3·30) at the peak: P_f = 1 to 1e-30
    for decoding in [
        OffsetDecoding::Argmax,
        OffsetDecoding::SoftArgmax,
        OffsetDecoding::LocalSoftArgmax,
    ] {
        for (x, y) in [(0usize, 0usize), (5, 2), (7, 7), (3, 6)] {
            let corner = FineOptions {
                decoding,
                ..FineOptions::default()
            };
            let o = decode_offset(&peaked(x, y, sharp), &corner).unwrap();
            assert!((o.dx - (x as f64 + 0.5)).abs() < 1e-9, "{decoding:?} {o:?}");
            assert!((o.dy - (y as f64 + 0.5)).abs() < 1e-9, "{decoding:?} {o:?}");
            assert!((o.confidence - 1.0).abs() < 1e-6);
            let wheel = FineOptions {
                decoding,
                origin: WindowOrigin::WheelCentred,
                ..FineOptions::default()
            };
            let o = decode_offset(&peaked(x, y, sharp), &wheel).unwrap();
            assert!((o.dx - (x as f64 - 4.0)).abs() < 1e-9);
            assert!((o.dy - (y as f64 - 4.0)).abs() < 1e-9);
        }
    }
}

#[test]
fn soft_argmax_and_confidence_of_a_spread_window() {
    // Two equal logits at (2, 1) and (3, 1), value l, others 0, scale 3:
    // p_peak = e^{3l} / (2 e^{3l} + 62); soft-argmax x = 2.5·2p + 3.5·(rest) ...
    let l = 1.0f32;
    let mut logits = vec![0.0f32; FINE_LOGITS];
    logits[8 + 2] = l;
    logits[8 + 3] = l;
    let e = (3.0f64 * f64::from(l)).exp();
    let z = 2.0 * e + 62.0;
    let p_peak = e / z;
    // Expectation of x over the 8×8 grid: uniform part contributes 3.5 per unit weight.
    let sum_x_all: f64 = (0..64).map(|k| (k % 8) as f64).sum(); // 224
    let sum_y_all: f64 = (0..64).map(|k| (k / 8) as f64).sum(); // 224
    let ex = (e * (2.0 + 3.0) + (sum_x_all - 2.0 - 3.0)) / z;
    let ey = (e * (1.0 + 1.0) + (sum_y_all - 1.0 - 1.0)) / z;
    let o = decode_offset(&logits, &FineOptions::default()).unwrap();
    assert!((f64::from(o.confidence) - p_peak).abs() < 1e-6);
    assert!((o.dx - (ex + 0.5)).abs() < 1e-9, "{o:?} vs {ex}");
    assert!((o.dy - (ey + 0.5)).abs() < 1e-9);
    // Argmax takes the lower index of the tie.
    let am = FineOptions {
        decoding: OffsetDecoding::Argmax,
        ..FineOptions::default()
    };
    let o = decode_offset(&logits, &am).unwrap();
    assert_eq!((o.dx, o.dy), (2.5, 1.5));
    // Local: 3×3 around (2, 1): cells x 1..=3, y 0..=2; two at e, seven at 1.
    let local = FineOptions {
        decoding: OffsetDecoding::LocalSoftArgmax,
        ..FineOptions::default()
    };
    let o = decode_offset(&logits, &local).unwrap();
    let zl = 2.0 * e + 7.0;
    let lx = (e * 5.0 + (3.0 * (1.0 + 2.0 + 3.0) - 5.0)) / zl;
    let ly = (e * 2.0 + ((1.0 + 2.0) * 3.0 - 2.0)) / zl;
    assert!((o.dx - (lx + 0.5)).abs() < 1e-9, "{o:?} vs {lx}");
    assert!((o.dy - (ly + 0.5)).abs() < 1e-9, "{o:?} vs {ly}");
}

#[test]
fn known_shift_in_both_directions_with_non_unit_ratios() {
    // Coarse match: A cell (row 10, col 17), B cell (row 31, col 100).
    let cell_a = 10 * GRID_A.cells_wide() + 17;
    let cell_b = 31 * GRID_B.cells_wide() + 100;
    let coarse = [CoarseMatch {
        idx_a: cell_a,
        idx_b: cell_b,
        confidence: 0.8,
    }];
    // MLP(fA, fB): B's corner lands at A window cell (5, 2).
    // MLP(fB, fA): A's corner lands at B window cell (1, 6).
    let logits_ab = peaked(5, 2, 30.0);
    let logits_ba = peaked(1, 6, 30.0);
    let opts = FineOptions {
        decoding: OffsetDecoding::Argmax,
        ..FineOptions::default()
    };
    let out =
        refine_bidirectional(&coarse, &logits_ab, &logits_ba, &GRID_A, &GRID_B, &opts).unwrap();
    assert_eq!(out.len(), 2);
    let (rax, ray) = (1000.0 / 640.0, 750.0 / 480.0);
    let (rbx, rby) = (3000.0 / 960.0, 1000.0 / 352.0);
    // First pixels in network pixels: A (136, 80), B (800, 248); held points at +3.5.
    let b_anchored = out.iter().find(|m| m.anchor == Anchor::B).unwrap();
    let want_a = [(136.0 + 5.5 + 0.5) * rax, (80.0 + 2.5 + 0.5) * ray];
    let want_b = [(803.5 + 0.5) * rbx, (251.5 + 0.5) * rby];
    assert!(close(b_anchored.point_a, want_a, 1e-9), "{b_anchored:?}");
    assert!(close(b_anchored.point_b, want_b, 1e-9), "{b_anchored:?}");
    let a_anchored = out.iter().find(|m| m.anchor == Anchor::A).unwrap();
    let want_a = [(139.5 + 0.5) * rax, (83.5 + 0.5) * ray];
    let want_b = [(800.0 + 1.5 + 0.5) * rbx, (248.0 + 6.5 + 0.5) * rby];
    assert!(close(a_anchored.point_a, want_a, 1e-9), "{a_anchored:?}");
    assert!(close(a_anchored.point_b, want_b, 1e-9), "{a_anchored:?}");
    assert_eq!((a_anchored.cell_a, a_anchored.cell_b), (cell_a, cell_b));
    assert_eq!(a_anchored.coarse_confidence, 0.8);
    // The wheel's convention: held at the corner, bin x at x − 4.
    let wheel = FineOptions {
        origin: WindowOrigin::WheelCentred,
        ..opts
    };
    let out =
        refine_bidirectional(&coarse, &logits_ab, &logits_ba, &GRID_A, &GRID_B, &wheel).unwrap();
    let b_anchored = out.iter().find(|m| m.anchor == Anchor::B).unwrap();
    let want_a = [(136.0 + 1.0 + 0.5) * rax, (80.0 - 2.0 + 0.5) * ray];
    let want_b = [(800.0 + 0.5) * rbx, (248.0 + 0.5) * rby];
    assert!(close(b_anchored.point_a, want_a, 1e-9), "{b_anchored:?}");
    assert!(close(b_anchored.point_b, want_b, 1e-9), "{b_anchored:?}");
}

#[test]
fn unit_ratio_is_colmaps_half_pixel_shift() {
    let g = GridGeometry {
        network_width: 64,
        network_height: 32,
        original_width: 64,
        original_height: 32,
    };
    assert_eq!(g.to_original_pixels(0.0, 0.0), [0.5, 0.5]);
    assert_eq!(g.to_original_pixels(8.0, 16.0), [8.5, 16.5]);
    // Clipped to the image (a wheel-centred window can reach 4 px outside).
    assert_eq!(g.to_original_pixels(-4.0, 40.0), [0.0, 32.0]);
}

#[test]
fn threshold_drops_flat_windows_per_direction() {
    let coarse = [
        CoarseMatch {
            idx_a: 0,
            idx_b: 1,
            confidence: 0.5,
        },
        CoarseMatch {
            idx_a: 2,
            idx_b: 3,
            confidence: 0.6,
        },
    ];
    // Match 0: A->B flat (P_f = 1/64), B->A sharp. Match 1: both sharp.
    let mut ab = vec![0.0f32; FINE_LOGITS];
    ab.extend(peaked(4, 4, 30.0));
    let mut ba = peaked(0, 7, 30.0);
    ba.extend(peaked(7, 0, 30.0));
    let out =
        refine_bidirectional(&coarse, &ab, &ba, &GRID_A, &GRID_B, &FineOptions::default()).unwrap();
    assert_eq!(out.len(), 3);
    assert_eq!((out[0].cell_a, out[0].anchor), (0, Anchor::A));
    assert_eq!((out[1].cell_a, out[1].anchor), (2, Anchor::B));
    assert_eq!((out[2].cell_a, out[2].anchor), (2, Anchor::A));
    // The paper's θf = 0.1 with a moderately peaked window: P_f between 0.1 and 0.25.
    let mid = peaked(3, 3, 0.9); // e^{2.7} / (e^{2.7} + 63) ≈ 0.19
    let p = decode_offset(&mid, &FineOptions::default())
        .unwrap()
        .confidence;
    assert!(p > 0.1 && p < 0.25, "P_f = {p}");
    let c1 = &coarse[..1];
    let kept_paper = refine_bidirectional(
        c1,
        &mid,
        &mid,
        &GRID_A,
        &GRID_B,
        &FineOptions {
            threshold: 0.1,
            ..FineOptions::default()
        },
    )
    .unwrap();
    assert_eq!(kept_paper.len(), 2);
    let kept_wheel =
        refine_bidirectional(c1, &mid, &mid, &GRID_A, &GRID_B, &FineOptions::default()).unwrap();
    assert!(kept_wheel.is_empty());
}

#[test]
fn bad_inputs_are_named() {
    let opts = FineOptions::default();
    assert_eq!(
        decode_offset(&[0.0; 63], &opts),
        Err(FineError::WrongLogitCount {
            expected: 64,
            got: 63
        })
    );
    let coarse = [CoarseMatch {
        idx_a: 80 * 60,
        idx_b: 0,
        confidence: 0.5,
    }];
    let l = peaked(0, 0, 1.0);
    assert_eq!(
        refine_bidirectional(&coarse, &l, &l, &GRID_A, &GRID_B, &opts),
        Err(FineError::CellOutOfGrid {
            image: Image::A,
            cell: 4800,
            cells: 4800
        })
    );
    let mut nan = l.clone();
    nan[9] = f32::NAN;
    let ok = [CoarseMatch {
        idx_a: 1,
        idx_b: 2,
        confidence: 0.5,
    }];
    assert_eq!(
        refine_bidirectional(&ok, &l, &nan, &GRID_A, &GRID_B, &opts),
        Err(FineError::NonFiniteLogit { index: 0 })
    );
    let odd = GridGeometry {
        network_width: 100,
        ..GRID_A
    };
    assert!(matches!(
        refine_bidirectional(&ok, &l, &l, &odd, &GRID_B, &opts),
        Err(FineError::BadGeometry {
            image: Image::A,
            ..
        })
    ));
}
