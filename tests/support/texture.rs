//! A smooth procedural texture for matcher tests with an analytic correspondence:
//! value noise (smoothstep-interpolated hashed lattice values), octaves weighted
//! 1, 1/2, 1/3, … Images built from it know exactly where each point went.

/// A hash of a lattice corner and an octave, uniform in [0, 1).
pub fn hash(ix: i64, iy: i64, octave: u64) -> f64 {
    let mut h = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ octave.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// The texture at `(x, y)`, one octave per lattice cell size in `cells` (pixels),
/// as a grey level.
pub fn value_noise(x: f64, y: f64, cells: &[f64]) -> u8 {
    let mut v = 0.0;
    let mut weight = 0.0;
    for (octave, &cell) in cells.iter().enumerate() {
        let octave = octave as u64;
        let (gx, gy) = (x / cell, y / cell);
        let (ix, iy) = (gx.floor() as i64, gy.floor() as i64);
        let (fx, fy) = (gx - gx.floor(), gy - gy.floor());
        let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
        let top = hash(ix, iy, octave) * (1.0 - sx) + hash(ix + 1, iy, octave) * sx;
        let bottom = hash(ix, iy + 1, octave) * (1.0 - sx) + hash(ix + 1, iy + 1, octave) * sx;
        let w = 1.0 / (octave as f64 + 1.0);
        v += w * (top * (1.0 - sy) + bottom * sy);
        weight += w;
    }
    (v / weight * 255.0).round().clamp(0.0, 255.0) as u8
}
