//! Materials of the object scene ([`super::object`]): weathered limestone on the
//! temple, a dark nearly uniform floor.
//!
//! Decisions and assumptions:
//! - As in [`super::render_texture`]: pure functions of the world position, the
//!   texture seed and the `footprint` (size in metres of a pixel's sample on the
//!   surface), detail below about two footprints faded to its mean, randomness
//!   from an integer hash so that pixels may be evaluated in any order.
//! - Noise is 3D value noise of the world position, so a bay's texture is never a
//!   copy of another's and no seam runs round the temple.
//! - Contrast is low on purpose: grain ±6 %, mottling ±8 %, stains ±10 % and a
//!   tint per masonry block of ±5 %, joints 20 % darker. What stands out are the
//!   few marks ([`NUM_MARKS`]): a right reconstruction has something to hold on
//!   to, a matcher little besides the repeated geometry.
use nalgebra::Vector3;

use super::object::{ObjectPart, BAYS, CELLA_APOTHEM, COLUMN_TOP, STEPS};
use super::render_texture::{band, detail_weight, hash01, lerp, mix, scale, smooth, Rgb};
use crate::util::rng::Rng;

/// Number of distinct marks (lichen, rust streaks, chipped stone) on the temple.
pub const NUM_MARKS: usize = 8;

/// One distinct mark: centre on the temple's surface, radius (m), kind.
#[derive(Debug, Clone, PartialEq)]
pub struct Mark {
    pub center: Vector3<f64>,
    pub radius: f64,
    pub kind: MarkKind,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkKind {
    /// A dark green-grey patch with a noisy edge.
    Lichen,
    /// A reddish-brown streak running down from its centre.
    Rust,
    /// A lighter patch of freshly broken stone.
    Chip,
}

/// The seeded texture of one object scene.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectTexture {
    pub seed: u64,
    /// Base albedo of the stone and of the dome.
    pub stone: Rgb,
    pub dome: Rgb,
    pub marks: Vec<Mark>,
}

impl ObjectTexture {
    /// Draws the texture of `seed`; `surface(origin, dir)` is the point where a ray
    /// first meets the temple, used to put the marks on its outer surface (a
    /// horizontal ray towards the axis from a seeded azimuth and height).
    pub fn generate(
        seed: u64,
        surface: impl Fn(&Vector3<f64>, &Vector3<f64>) -> Option<Vector3<f64>>,
    ) -> ObjectTexture {
        let mut rng = Rng::new(seed ^ 0x7E47_0BE0_0000);
        let warm = rng.range(0.0, 1.0);
        let stone = [0.58 + 0.06 * warm, 0.55 + 0.03 * warm, 0.50 - 0.03 * warm];
        let g = rng.range(0.42, 0.5);
        let dome = [g, g * 1.02, g * 1.04];
        let mut marks = Vec::new();
        while marks.len() < NUM_MARKS {
            let azimuth = rng.range(0.0, std::f64::consts::TAU);
            let z = rng.range(0.3, 5.5);
            let kind = match rng.below(3) {
                0 => MarkKind::Lichen,
                1 => MarkKind::Rust,
                _ => MarkKind::Chip,
            };
            let radius = rng.range(0.15, 0.35);
            let origin = Vector3::new(10.0 * azimuth.cos(), 10.0 * azimuth.sin(), z);
            let dir = Vector3::new(-azimuth.cos(), -azimuth.sin(), 0.0);
            if let Some(center) = surface(&origin, &dir) {
                if center.x.hypot(center.y) < 4.0 {
                    marks.push(Mark {
                        center,
                        radius,
                        kind,
                    });
                }
            }
        }
        ObjectTexture {
            seed,
            stone,
            dome,
            marks,
        }
    }
}

/// Trilinear value noise in [0, 1] with a lattice of unit spacing.
fn value_noise3(seed: u64, channel: u64, p: [f64; 3]) -> f64 {
    let i = [p[0].floor(), p[1].floor(), p[2].floor()];
    let f = [
        smooth(p[0] - i[0]),
        smooth(p[1] - i[1]),
        smooth(p[2] - i[2]),
    ];
    let c = [i[0] as i64 as u64, i[1] as i64 as u64, i[2] as i64 as u64];
    let v = |dx: u64, dy: u64, dz: u64| {
        hash01(&[
            seed,
            channel,
            c[0].wrapping_add(dx),
            c[1].wrapping_add(dy),
            c[2].wrapping_add(dz),
        ])
    };
    let plane = |dz: u64| {
        lerp(
            lerp(v(0, 0, dz), v(1, 0, dz), f[0]),
            lerp(v(0, 1, dz), v(1, 1, dz), f[0]),
            f[1],
        )
    };
    lerp(plane(0), plane(1), f[2])
}

/// Fractal 3D value noise in [0, 1] (mean 0.5), `octaves` from `wavelength` down,
/// each half the wavelength and amplitude, faded by footprint. `stretch` scales the
/// height axis of the lattice (streaks: wavelengths `stretch` times longer in z).
fn fbm3(
    seed: u64,
    channel: u64,
    p: &Vector3<f64>,
    wavelength: f64,
    octaves: u32,
    stretch: f64,
    footprint: f64,
) -> f64 {
    let (mut sum, mut norm, mut amp, mut wl) = (0.0, 0.0, 1.0, wavelength);
    for o in 0..octaves {
        let w = detail_weight(wl, footprint);
        let n = if w > 0.0 {
            value_noise3(
                seed,
                channel * 31 + u64::from(o),
                [p.x / wl, p.y / wl, p.z / (wl * stretch)],
            )
        } else {
            0.5
        };
        sum += amp * lerp(0.5, n, w);
        norm += amp;
        amp *= 0.5;
        wl *= 0.5;
    }
    sum / norm
}

/// Masonry of a part at `p`: (block key, distance to the nearest joint in metres),
/// `None` for a part without joints.
fn masonry(part: ObjectPart, p: &Vector3<f64>) -> Option<([u64; 3], f64)> {
    let azimuth = p.y.atan2(p.x).rem_euclid(std::f64::consts::TAU);
    let (course, block_len, u, z0) = match part {
        // Step sides: one course per step (both 0.25 m high); the tops are plain.
        ObjectPart::Step(i) if p.z < STEPS[i].1 - 1e-7 => {
            (STEPS[0].1, 0.9, azimuth * STEPS[i].0, 0.0)
        }
        ObjectPart::Cella(k) if k < BAYS => {
            let a = (k as f64 + 0.5) * std::f64::consts::TAU / BAYS as f64;
            let u = -p.x * a.sin() + p.y * a.cos() + CELLA_APOTHEM;
            (0.42, 0.8, u, STEPS[1].1)
        }
        // Column drums: four per column.
        ObjectPart::Column(_) => (
            0.25 * (COLUMN_TOP - STEPS[1].1),
            f64::INFINITY,
            0.0,
            STEPS[1].1,
        ),
        _ => return None,
    };
    let row = ((p.z - z0) / course).floor();
    let dz = (p.z - z0 - row * course).min(z0 + (row + 1.0) * course - p.z);
    let shift = if (row as i64) % 2 == 0 {
        0.0
    } else {
        0.5 * block_len
    };
    let (col, du) = if block_len.is_finite() {
        let c = ((u + shift) / block_len).floor();
        let d = (u + shift - c * block_len).min((c + 1.0) * block_len - u - shift);
        (c, d)
    } else {
        (0.0, f64::INFINITY)
    };
    let part_key = match part {
        ObjectPart::Step(i) => i as u64,
        ObjectPart::Cella(k) => 10 + k as u64,
        ObjectPart::Column(k) => 100 + k as u64,
        _ => 999,
    };
    Some(([part_key, row as i64 as u64, col as i64 as u64], dz.min(du)))
}

/// Unshaded linear colour of the temple or floor at world point `p`.
pub fn albedo(texture: &ObjectTexture, part: ObjectPart, p: &Vector3<f64>, footprint: f64) -> Rgb {
    let s = texture.seed;
    if part == ObjectPart::Floor {
        let n = fbm3(s, 1, p, 1.5, 4, 1.0, footprint);
        return scale([0.02, 0.02, 0.021], 0.97 + 0.06 * n);
    }
    let base = if part == ObjectPart::Dome {
        texture.dome
    } else {
        texture.stone
    };
    let grain = fbm3(s, 2, p, 0.06, 3, 1.0, footprint);
    let mottle = fbm3(s, 3, p, 0.7, 3, 1.0, footprint);
    let stain = fbm3(s, 4, p, 0.5, 3, 5.0, footprint);
    let mut c = scale(
        base,
        0.94 + 0.12 * grain + 0.16 * (mottle - 0.5)
            - 0.2 * (stain - 0.5).abs()
            - 0.1 * (-(p.z - STEPS[1].1).max(0.0) / 0.8).exp(),
    );
    if let Some((key, joint)) = masonry(part, p) {
        let tint = hash01(&[s, 5, key[0], key[1], key[2]]);
        let w = detail_weight(0.3, footprint);
        c = scale(c, 1.0 + 0.1 * (tint - 0.5) * w);
        let line = band(joint, -0.01, 0.01, footprint);
        c = mix(c, scale(c, 0.8), line);
    }
    for (m, mark) in texture.marks.iter().enumerate() {
        c = apply_mark(s, m as u64, mark, p, footprint, c);
    }
    c
}

/// `c` with mark `m` painted over it where `p` lies within its reach.
fn apply_mark(s: u64, m: u64, mark: &Mark, p: &Vector3<f64>, footprint: f64, c: Rgb) -> Rgb {
    let mut d = p - mark.center;
    if mark.kind == MarkKind::Rust {
        // A streak: four times as long below the centre as it is wide.
        d.z = if d.z < 0.0 { 0.25 * d.z } else { 2.0 * d.z };
    }
    let reach = mark.radius * 1.5;
    if d.norm() > reach {
        return c;
    }
    let edge = fbm3(s, 40 + m, p, 0.08, 3, 1.0, footprint);
    let r = d.norm() / mark.radius + 0.5 * (edge - 0.5);
    let cover = (1.0 - (r - 0.8) / 0.3).clamp(0.0, 1.0);
    let paint = match mark.kind {
        MarkKind::Lichen => mix(scale(c, 0.55), [0.2, 0.25, 0.18], 0.4),
        MarkKind::Rust => mix(scale(c, 0.8), [0.45, 0.25, 0.12], 0.5),
        MarkKind::Chip => scale(c, 1.3),
    };
    mix(c, paint, cover)
}
