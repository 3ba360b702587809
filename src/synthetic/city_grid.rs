//! The large city (`tiepoint synth --scene city_large`, [`super::render::RenderOptions::large`]):
//! `blocks x blocks` box buildings, one per block of a grid of streets, captured by
//! the rules of the demo's scene (decisions 180 and 182).
//!
//! Decisions and assumptions:
//! - Layout: block centres [`GRID_PITCH`] (26 m) apart, the largest spacing of the
//!   default scene's street cross (its buildings stand 11–13 m from the centre on
//!   each axis); streets 9 m wide (the default's) on every grid line between and
//!   around the blocks, so the city is closed by a square ring road. A building has
//!   the default's size, height, yaw and facade style drawn for it; it is shifted in
//!   its block by as much as keeps its footprint 1 m clear of the streets.
//! - Street-level views: walks along the facade rows. A row is the facades of one
//!   line of blocks facing one street (4 per street between blocks, 2 per outer
//!   street: `4 x blocks` rows); its walk stands at the far kerb of that street
//!   (3.5–4.3 m from its centre line, at least 1 m from any footprint) and looks
//!   across at the row, as the default's walk on the ring road looks at the
//!   buildings: heading ±10°, pitch 7–13°, roll ±2°, eye height 1.7 m. The views are
//!   evenly spaced over the rows in turn (120 views on 12 rows of 78 m: 7.8 m apart,
//!   the default's 8 m), jittered along by ±0.2 of a step. The capture check of the
//!   default scene applies unchanged.
//! - Aerial views: a ring as the default's around every inner street crossing (each
//!   between four buildings, as the default's centre is), the views split evenly
//!   over the rings; altitude, tilt, roll and lens are the default's, so every view
//!   covers the ground area a default one does. Headings are spread evenly round
//!   each ring, offset from ring to ring, jittered by ±0.25 of a step.
//! - Ground materials: every grid line within the city is a street; each street has
//!   an along-street origin of its own (1000 m apart), so its markings and parked
//!   cars are its own and do not repeat from street to street.
use nalgebra::Vector3;

use super::render::{street_camera, RenderCamera, RenderOptions};
use super::render_texture::GroundKind;
use crate::util::rng::Rng;

/// Distance between the centres of neighbouring blocks (m).
pub const GRID_PITCH: f64 = 26.0;

/// Street centre line `k` (0..=blocks) of a grid of `blocks` blocks (m from the
/// city centre, the same on both axes).
pub fn street_line(blocks: usize, k: usize) -> f64 {
    (k as f64 - 0.5 * blocks as f64) * GRID_PITCH
}

/// Centre of block `i` (0..blocks) along one axis (m).
pub fn block_center(blocks: usize, i: usize) -> f64 {
    (i as f64 + 0.5 - 0.5 * blocks as f64) * GRID_PITCH
}

/// The centre of building `index` (blocks row by row, `x` fastest) shifted within
/// its block by `shift` (a unit draw per axis) as far as keeps a footprint of
/// `reach` (its largest half extent, rotated) 1 m clear of streets of half width
/// `street_half_width`.
pub fn building_center(
    blocks: usize,
    index: usize,
    reach: f64,
    street_half_width: f64,
    shift: [f64; 2],
) -> [f64; 2] {
    let room = (0.5 * GRID_PITCH - street_half_width - 1.0 - reach).max(0.0);
    [
        block_center(blocks, index % blocks) + room * shift[0],
        block_center(blocks, index / blocks) + room * shift[1],
    ]
}

/// One facade row and the street its walk is on: the street runs along `x` when
/// `along_x` (the street at `y = line`), else along `y`; `side` (+1 or -1) is the
/// side of the street the row stands on.
struct Row {
    along_x: bool,
    line: f64,
    side: f64,
}

/// The facade rows in walk order: streets along `x` from low to high, then along
/// `y`; on each street the row on its low side, then the one on its high side.
fn rows(blocks: usize) -> Vec<Row> {
    let mut out = Vec::with_capacity(4 * blocks);
    for along_x in [true, false] {
        for k in 0..=blocks {
            let line = street_line(blocks, k);
            if k > 0 {
                out.push(Row {
                    along_x,
                    line,
                    side: -1.0,
                });
            }
            if k < blocks {
                out.push(Row {
                    along_x,
                    line,
                    side: 1.0,
                });
            }
        }
    }
    out
}

/// Street-level view `j` of the walks along the facade rows (module docs).
pub fn ground_view(
    options: &RenderOptions,
    blocks: usize,
    street_half_width: f64,
    j: usize,
    rng: &mut Rng,
) -> RenderCamera {
    let rows = rows(blocks);
    let row_length = blocks as f64 * GRID_PITCH;
    let step = rows.len() as f64 * row_length / options.num_ground as f64;
    let position = step * (j as f64 + 0.5) + rng.range(-0.2, 0.2) * step;
    let r = ((position / row_length).floor() as usize).min(rows.len() - 1);
    let row = &rows[r];
    let along = position - r as f64 * row_length + street_line(blocks, 0);
    // At the far kerb: 1 m or more from any footprint (decision 182).
    let across = row.line - row.side * (street_half_width + rng.range(-1.0, -0.2));
    let (x, y) = if row.along_x {
        (along, across)
    } else {
        (across, along)
    };
    let center = Vector3::new(x, y, options.ground_camera_height);
    let facing = if row.along_x {
        row.side * std::f64::consts::FRAC_PI_2
    } else if row.side > 0.0 {
        0.0
    } else {
        std::f64::consts::PI
    };
    street_camera(options, format!("ground/g{j:03}.png"), center, facing, rng)
}

/// The inner street crossings the aerial rings are centred on, row by row.
fn ring_centers(blocks: usize) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    for ky in 1..blocks {
        for kx in 1..blocks {
            out.push([street_line(blocks, kx), street_line(blocks, ky)]);
        }
    }
    out
}

/// The ring centre and heading (azimuth of the camera seen from its target) of
/// aerial view `i` (module docs): ring `r` holds the views
/// `r * n / rings .. (r + 1) * n / rings`.
pub fn aerial_ring(
    options: &RenderOptions,
    blocks: usize,
    i: usize,
    rng: &mut Rng,
) -> ([f64; 2], f64) {
    let centers = ring_centers(blocks);
    let rings = centers.len();
    let n = options.num_aerial;
    let r = (0..rings)
        .find(|&r| i < (r + 1) * n / rings)
        .unwrap_or(rings - 1);
    let (start, end) = (r * n / rings, (r + 1) * n / rings);
    let count = (end - start).max(1);
    let step = std::f64::consts::TAU / count as f64;
    let azimuth =
        step * ((i - start) as f64 + r as f64 / rings as f64) + rng.range(-0.25, 0.25) * step;
    (centers[r], azimuth)
}

/// Ground kind, lane offset and along-street coordinate at `(x, y)` (module docs).
pub fn ground_kind(
    blocks: usize,
    street_half_width: f64,
    near_building: bool,
    x: f64,
    y: f64,
) -> (GroundKind, f64, f64) {
    let end = street_line(blocks, blocks) + street_half_width;
    // (lane offset, along-street coordinate) of the nearest street.
    let mut best = (f64::INFINITY, 0.0);
    for k in 0..=blocks {
        let line = street_line(blocks, k);
        let origin = 1000.0 * (k + 1) as f64;
        // Street along y at x = line (lane offset x), then along x at y = line.
        for (lane, along, other) in [
            (x - line, y + origin, y),
            (y - line, -x + origin + 500.0, x),
        ] {
            if other.abs() <= end && lane.abs() < best.0.abs() {
                best = (lane, along);
            }
        }
    }
    let hw = street_half_width;
    if best.0.abs() < hw {
        (GroundKind::Street, best.0, best.1)
    } else if near_building || best.0.abs() < hw + 2.0 {
        (GroundKind::Sidewalk, best.0, best.1)
    } else {
        (GroundKind::Grass, best.0, best.1)
    }
}
