//! Procedural materials of the rendered scene: facades (plaster or brick walls with
//! windows, frames, shop signs and dirt), roofs (gravel with rooftop units) and the
//! ground (asphalt streets with markings and parked cars, paved sidewalks, grass).
//!
//! Decisions and assumptions:
//! - Every material is a pure function of surface coordinates in metres, the scene's
//!   texture seed and a `footprint` (the size in metres of one pixel's sample on the
//!   surface). Detail smaller than about two footprints is faded to its mean, the way
//!   a mip-mapped texture would, so that distant or aerial views are not aliased
//!   noise. Supersampling in the renderer removes what is left.
//! - Randomness comes from an integer hash of (seed, cell indices, channel), never
//!   from a sequential generator, so pixels may be evaluated in any order (rayon).
//! - Regular structure (window grids, bricks, tiles) is broken the way real streets
//!   break it: per-window tint and curtains, bricked-up windows, per-building floor
//!   height and bay spacing, stains at the scale of metres. Nothing here is tuned
//!   for a particular matcher.
//! - Colours are linear RGB in [0, 1]; the renderer applies shading and encodes sRGB-ish
//!   8-bit values with a plain gamma.

/// Linear RGB colour.
pub type Rgb = [f64; 3];

/// 64-bit integer hash of a few words (SplitMix64 finaliser, chained).
pub fn hash(words: &[u64]) -> u64 {
    let mut h: u64 = 0x243F_6A88_85A3_08D3;
    for &w in words {
        h ^= w.wrapping_add(0x9E37_79B9_7F4A_7C15);
        h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 31;
    }
    h
}

/// Uniform in [0, 1) from a hash of `words`.
pub fn hash01(words: &[u64]) -> f64 {
    (hash(words) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

pub(crate) fn smooth(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

pub(crate) fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

pub(crate) fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    [
        lerp(a[0], b[0], t),
        lerp(a[1], b[1], t),
        lerp(a[2], b[2], t),
    ]
}

pub(crate) fn scale(c: Rgb, s: f64) -> Rgb {
    [c[0] * s, c[1] * s, c[2] * s]
}

/// Value noise in [0, 1] with a lattice of unit spacing.
fn value_noise(seed: u64, channel: u64, x: f64, y: f64) -> f64 {
    let (ix, iy) = (x.floor(), y.floor());
    let (fx, fy) = (smooth(x - ix), smooth(y - iy));
    let (cx, cy) = (ix as i64 as u64, iy as i64 as u64);
    let v = |dx: u64, dy: u64| hash01(&[seed, channel, cx.wrapping_add(dx), cy.wrapping_add(dy)]);
    lerp(lerp(v(0, 0), v(1, 0), fx), lerp(v(0, 1), v(1, 1), fx), fy)
}

/// Weight of detail of wavelength `wavelength` seen with sample size `footprint`:
/// 1 when the detail spans more than four samples, 0 below two, smooth in between.
pub(crate) fn detail_weight(wavelength: f64, footprint: f64) -> f64 {
    let r = wavelength / footprint.max(1e-9);
    ((r - 2.0) / 2.0).clamp(0.0, 1.0)
}

/// Fractal value noise in [0, 1] (mean 0.5): `octaves` octaves from `wavelength`
/// down, each half the wavelength and amplitude of the previous, faded by footprint.
fn fbm(
    seed: u64,
    channel: u64,
    x: f64,
    y: f64,
    wavelength: f64,
    octaves: u32,
    footprint: f64,
) -> f64 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut amp = 1.0;
    let mut wl = wavelength;
    for o in 0..octaves {
        let w = detail_weight(wl, footprint);
        let n = if w > 0.0 {
            value_noise(seed, channel * 31 + u64::from(o), x / wl, y / wl)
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

/// Box-filtered indicator of `lo <= v < hi` over a sample of size `footprint`.
pub(crate) fn band(v: f64, lo: f64, hi: f64, footprint: f64) -> f64 {
    let h = 0.5 * footprint.max(1e-9);
    let overlap = (v + h).min(hi) - (v - h).max(lo);
    (overlap / (2.0 * h)).clamp(0.0, 1.0)
}

/// Per-building facade style, drawn once from the scene generator.
#[derive(Debug, Clone, PartialEq)]
pub struct FacadeStyle {
    /// Brick walls (else plaster).
    pub brick: bool,
    /// Wall base colour.
    pub wall: Rgb,
    /// Window frame colour.
    pub frame: Rgb,
    /// Storey height (m).
    pub floor_height: f64,
    /// Horizontal distance between window axes (m).
    pub bay_width: f64,
    /// Window width and height (m).
    pub window_size: [f64; 2],
    /// Height of the sill above the storey's floor (m).
    pub sill: f64,
    /// Probability that a window is bricked up or absent.
    pub blank_probability: f64,
    /// Roof base colour.
    pub roof: Rgb,
    /// Seed of the building's own hashes.
    pub seed: u64,
}

/// The colour of facade `face` of a building at facade coordinates `u` (metres along
/// the wall from its left corner seen from outside) and `z` (height, metres), with
/// `width` the wall's length and `height` the building's.
pub fn facade_color(
    style: &FacadeStyle,
    face: u64,
    u: f64,
    z: f64,
    width: f64,
    height: f64,
    footprint: f64,
) -> Rgb {
    let s = style.seed;
    let wall = wall_color(style, face, u, z, footprint);

    // Parapet band at the top.
    if z > height - 0.45 {
        return scale(mix(wall, [0.55, 0.55, 0.55], 0.6), 0.85);
    }
    // Storeys and bays; walls shorter than a bay get none.
    let floor = (z / style.floor_height).floor();
    let dz = z - floor * style.floor_height;
    // A cornice (lighter band with a shadowed lower edge) at every storey's floor.
    if floor >= 1.0 && dz < 0.22 {
        let cornice = scale(mix(wall, [0.8, 0.78, 0.74], 0.5), 1.05);
        let lip = band(dz, 0.0, 0.05, footprint);
        return mix(cornice, scale(wall, 0.5), lip);
    }
    let bays = ((width - 1.0) / style.bay_width).floor();
    if bays < 1.0 {
        return wall;
    }
    let margin = 0.5 * (width - bays * style.bay_width);
    let bay = ((u - margin) / style.bay_width).floor();
    if bay < 0.0 || bay >= bays {
        return wall;
    }
    let du = u - margin - (bay + 0.5) * style.bay_width;
    let key = [s, face, floor as i64 as u64, bay as i64 as u64];
    let cell = BayCell { key, du, dz };
    if floor == 0.0 {
        return shop_front_color(style, face, u, z, &cell, wall, footprint);
    }
    window_color(style, face, u, z, &cell, wall, footprint)
}

/// The bare wall at `(u, z)`: brick courses or plaster, then stains at the scale of
/// metres.
fn wall_color(style: &FacadeStyle, face: u64, u: f64, z: f64, footprint: f64) -> Rgb {
    let s = style.seed;
    // Wall: brick courses or plaster.
    let mut wall = style.wall;
    if style.brick {
        let course = 0.075;
        let brick_len = 0.24;
        let row = (z / course).floor();
        let shift = if (row as i64) % 2 == 0 {
            0.0
        } else {
            0.5 * brick_len
        };
        let col = ((u + shift) / brick_len).floor();
        let jitter = hash01(&[s, face, 7, row as i64 as u64, col as i64 as u64]);
        let w = detail_weight(course, footprint);
        let brick = scale(wall, 0.8 + 0.4 * jitter);
        let mortar_v = band((z / course).fract() * course, 0.0, 0.012, footprint);
        let mortar_h = band(
            ((u + shift) / brick_len).fract() * brick_len,
            0.0,
            0.012,
            footprint,
        );
        let mortar = mortar_v.max(mortar_h);
        let detailed = mix(brick, [0.75, 0.73, 0.68], mortar);
        let mean = mix(wall, [0.75, 0.73, 0.68], 0.12);
        wall = mix(mean, detailed, w);
    } else {
        let n = fbm(s, 11 + face, u, z, 0.6, 6, footprint);
        let grain = fbm(s, 12 + face, u, z, 0.12, 3, footprint);
        wall = scale(wall, 0.72 + 0.4 * n + 0.25 * (grain - 0.5));
    }
    // Stains at the scale of metres, darker towards the ground.
    let stain = fbm(s, 21 + face, u, z, 4.0, 3, footprint);
    scale(wall, 0.78 + 0.4 * stain - 0.08 * (-z / 2.0).exp())
}

/// Where a facade point lies in its storey and bay: the hash key of the bay
/// (seed, face, storey, bay) and the offsets from the bay's axis (`du`) and from the
/// storey's floor (`dz`), metres.
struct BayCell {
    key: [u64; 4],
    du: f64,
    dz: f64,
}

/// A ground-floor bay: shop window or door, sign, posters.
fn shop_front_color(
    style: &FacadeStyle,
    face: u64,
    u: f64,
    z: f64,
    cell: &BayCell,
    wall: Rgb,
    footprint: f64,
) -> Rgb {
    let s = style.seed;
    let (key, du, dz) = (cell.key, cell.du, cell.dz);
    let r = |c: u64| hash01(&[key[0], key[1], key[2], key[3], c]);
    // Ground floor: shop windows, doors and signs.
    let kind = r(1);
    let half_w = 0.5 * style.bay_width * (0.55 + 0.3 * r(2));
    let top = style.floor_height * (0.7 + 0.12 * r(3));
    let inside_u = band(du, -half_w, half_w, footprint);
    let inside_z = band(dz, 0.05, top, footprint);
    let glass = scale([0.12, 0.15, 0.18], 0.6 + 0.8 * r(4));
    let door = scale([0.35, 0.22, 0.12], 0.6 + 0.6 * r(5));
    let fill = if kind < 0.3 { door } else { glass };
    let sign_z = band(dz, top + 0.1, top + 0.1 + 0.45, footprint);
    let sign_u = band(du, -half_w, half_w, footprint);
    let sign_color = [0.2 + 0.7 * r(6), 0.2 + 0.7 * r(7), 0.2 + 0.7 * r(8)];
    // Letters: a band of blocks on the sign.
    let letter = band((du * 4.0 + 10.0 * r(9)).fract(), 0.0, 0.6, footprint * 4.0)
        * band(dz - top - 0.1, 0.12, 0.33, footprint);
    let sign = mix(
        sign_color,
        scale(sign_color, 0.25),
        letter * detail_weight(0.25, footprint),
    );
    let mut c = mix(wall, fill, inside_u * inside_z);
    if r(10) < 0.7 {
        c = mix(c, sign, sign_z * sign_u);
    }
    // Posters and graffiti on the wall between shop fronts.
    if r(19) < 0.4 {
        let x = if r(20) < 0.5 {
            -0.5 * style.bay_width + 0.05
        } else {
            half_w + 0.05
        };
        let pw = (0.5 * style.bay_width - half_w - 0.1).max(0.2);
        let poster = fbm(s, 91 + face, u * 2.0, z * 2.0, 0.4, 4, footprint * 2.0);
        let pc = mix(
            [0.9 * r(21), 0.9 * r(22), 0.9 * r(23)],
            [0.95, 0.92, 0.85],
            poster,
        );
        let b = band(du, x, x + pw, footprint)
            * band(dz, 0.6 + 0.6 * r(24), 1.6 + 0.6 * r(24), footprint);
        c = mix(c, pc, b);
    }
    c
}

/// An upper-storey bay: a window with frame, glass, curtain, sill, shutters and what
/// hangs below it, or bare wall.
fn window_color(
    style: &FacadeStyle,
    face: u64,
    u: f64,
    z: f64,
    cell: &BayCell,
    wall: Rgb,
    footprint: f64,
) -> Rgb {
    let s = style.seed;
    let (key, du, dz) = (cell.key, cell.du, cell.dz);
    let r = |c: u64| hash01(&[key[0], key[1], key[2], key[3], c]);
    if r(1) < style.blank_probability {
        return wall;
    }
    let [ww, wh] = style.window_size;
    let frame_w = 0.08;
    let outer_u = band(du, -0.5 * ww - frame_w, 0.5 * ww + frame_w, footprint);
    let outer_z = band(
        dz,
        style.sill - frame_w,
        style.sill + wh + frame_w,
        footprint,
    );
    let inner_u = band(du, -0.5 * ww, 0.5 * ww, footprint);
    let inner_z = band(dz, style.sill, style.sill + wh, footprint);
    // Glass: dark, tinted per window, with a lighter curtain over part of it and a
    // reflection gradient.
    let tint = 0.5 + r(2);
    let mut glass = [0.10 * tint, 0.13 * tint, 0.17 * tint];
    glass = mix(
        glass,
        [0.35, 0.40, 0.48],
        0.5 * ((dz - style.sill) / wh).clamp(0.0, 1.0) * r(3),
    );
    if r(4) < 0.45 {
        let curtain_top = style.sill + wh * (0.2 + 0.7 * r(5));
        let curtain = [0.5 + 0.4 * r(6), 0.45 + 0.4 * r(7), 0.4 + 0.3 * r(8)];
        glass = mix(
            glass,
            curtain,
            band(dz, style.sill, curtain_top, footprint) * 0.8,
        );
    }
    // A central mullion in wide windows.
    if ww > 1.2 {
        glass = mix(glass, style.frame, band(du, -0.03, 0.03, footprint));
    }
    let mut c = mix(wall, style.frame, outer_u * outer_z);
    c = mix(c, glass, inner_u * inner_z);
    // Sill: a light ledge under every window.
    let sill_band = band(du, -0.5 * ww - 0.12, 0.5 * ww + 0.12, footprint)
        * band(
            dz,
            style.sill - frame_w - 0.1,
            style.sill - frame_w,
            footprint,
        );
    c = mix(c, [0.78, 0.77, 0.74], sill_band);
    // Shutters on some windows, in a colour of their own.
    if r(11) < 0.3 {
        let shutter = [0.15 + 0.6 * r(12), 0.25 + 0.5 * r(13), 0.15 + 0.4 * r(14)];
        let sw = 0.45 * ww;
        let side = band(du, -0.5 * ww - frame_w - sw, -0.5 * ww - frame_w, footprint)
            + band(du, 0.5 * ww + frame_w, 0.5 * ww + frame_w + sw, footprint);
        let slats = 0.8 + 0.2 * band((dz * 12.0).fract(), 0.0, 0.5, footprint * 12.0);
        c = mix(c, scale(shutter, slats), side.min(1.0) * outer_z);
    }
    // A flower box or an air-conditioning unit under some of the others.
    let below = r(15);
    if below < 0.2 {
        let flowers = fbm(s, 81 + face, u * 3.0, z * 3.0, 0.3, 3, footprint * 3.0);
        let color = mix(
            [0.15, 0.35, 0.1],
            [0.8 + 0.2 * r(16), 0.2 + 0.5 * r(17), 0.3 * r(18)],
            flowers,
        );
        let b = band(du, -0.45 * ww, 0.45 * ww, footprint)
            * band(
                dz,
                style.sill - frame_w - 0.1 - 0.3,
                style.sill - frame_w - 0.1,
                footprint,
            );
        c = mix(c, color, b);
    } else if below < 0.35 {
        let x = -0.3 * ww + 0.6 * ww * r(16);
        let b = band(du, x - 0.4, x + 0.4, footprint)
            * band(
                dz,
                style.sill - frame_w - 0.1 - 0.55,
                style.sill - frame_w - 0.15,
                footprint,
            );
        let grille = 0.75 + 0.25 * band((du * 10.0).fract(), 0.0, 0.5, footprint * 10.0);
        c = mix(c, scale([0.78, 0.79, 0.8], grille), b);
    }
    c
}

/// The colour of a flat roof at roof coordinates `(x, y)` (metres in the building's
/// frame, origin at its centre) inside half sizes `half`.
pub fn roof_color(style: &FacadeStyle, x: f64, y: f64, half: [f64; 2], footprint: f64) -> Rgb {
    let s = style.seed;
    let g = fbm(s, 41, x, y, 1.5, 7, footprint);
    let mut c = scale(style.roof, 0.7 + 0.6 * g);
    // Rooftop units on a 4 m lattice, some cells empty.
    let (cx, cy) = ((x / 4.0).floor(), (y / 4.0).floor());
    let key = [s, 43, cx as i64 as u64, cy as i64 as u64];
    let r = |c: u64| hash01(&[key[0], key[1], key[2], key[3], c]);
    if r(0) < 0.35 {
        let (lx, ly) = (x - cx * 4.0, y - cy * 4.0);
        let (x0, y0) = (0.4 + 1.2 * r(1), 0.4 + 1.2 * r(2));
        let (w, h) = (0.8 + 1.4 * r(3), 0.8 + 1.4 * r(4));
        let inside = band(lx, x0, x0 + w, footprint) * band(ly, y0, y0 + h, footprint);
        let unit = [0.45 + 0.4 * r(5), 0.45 + 0.4 * r(5), 0.45 + 0.45 * r(6)];
        c = mix(c, unit, inside);
    }
    // A lighter rim along the edge.
    let edge = (half[0] - x.abs()).min(half[1] - y.abs());
    mix(c, [0.6, 0.6, 0.58], band(edge, -1.0, 0.35, footprint))
}

/// What lies on the ground at a point; the renderer decides it from the layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroundKind {
    Street,
    Sidewalk,
    Grass,
}

/// Ground colour at world `(x, y)` of the given kind. `lane` is the signed distance
/// (metres) to the centre line of the nearest street and `along` the coordinate
/// along that street, used for markings and parked cars.
pub fn ground_color(
    seed: u64,
    kind: GroundKind,
    x: f64,
    y: f64,
    lane: f64,
    along: f64,
    footprint: f64,
) -> Rgb {
    match kind {
        GroundKind::Street => {
            let n = fbm(seed, 51, x, y, 0.8, 7, footprint);
            let patch = fbm(seed, 52, x, y, 6.0, 2, footprint);
            let mut c = scale([0.16, 0.16, 0.17], 0.75 + 0.5 * n + 0.3 * (patch - 0.5));
            // Dashed centre line (3 m dashes, 6 m period, jittered per dash).
            let dash = (along / 6.0).floor();
            let dash_len = 2.6 + 0.8 * hash01(&[seed, 53, dash as i64 as u64]);
            let on = band(along - dash * 6.0, 0.0, dash_len, footprint)
                * band(lane, -0.08, 0.08, footprint);
            let wear = 0.6 + 0.4 * fbm(seed, 54, x, y, 0.3, 3, footprint);
            c = mix(c, [0.85, 0.85, 0.8], on * wear);
            // Parked cars along the kerb: a slot every 6.5 m, some empty.
            let side = if lane < 0.0 { 0u64 } else { 1 };
            let slot = (along / 6.5).floor();
            let key = [seed, 55, side, slot as i64 as u64];
            let r = |c: u64| hash01(&[key[0], key[1], key[2], key[3], c]);
            if r(0) < 0.45 {
                let off = 0.6 + 1.2 * r(1);
                let in_along = band(along - slot * 6.5, off, off + 4.3, footprint);
                let d = lane.abs();
                let in_lane = band(d, 1.9, 3.6, footprint);
                let body = [0.1 + 0.8 * r(2), 0.1 + 0.8 * r(3), 0.1 + 0.8 * r(4)];
                let glass = band(along - slot * 6.5, off + 1.3, off + 2.9, footprint);
                let car = mix(
                    body,
                    [0.08, 0.09, 0.1],
                    glass * band(d, 2.1, 3.4, footprint),
                );
                c = mix(c, car, in_along * in_lane);
            }
            c
        }
        GroundKind::Sidewalk => {
            let tile = 0.5;
            let (tx, ty) = ((x / tile).floor(), (y / tile).floor());
            let t = hash01(&[seed, 61, tx as i64 as u64, ty as i64 as u64]);
            let w = detail_weight(tile, footprint);
            let joint = band((x / tile).fract() * tile, 0.0, 0.02, footprint).max(band(
                (y / tile).fract() * tile,
                0.0,
                0.02,
                footprint,
            ));
            let base = [0.52, 0.5, 0.47];
            let n = fbm(seed, 62, x, y, 2.0, 5, footprint);
            let detailed = mix(scale(base, 0.85 + 0.3 * t), [0.3, 0.3, 0.3], joint);
            scale(mix(base, detailed, w), 0.8 + 0.4 * n)
        }
        GroundKind::Grass => {
            let n = fbm(seed, 71, x, y, 0.5, 7, footprint);
            let patches = fbm(seed, 72, x, y, 8.0, 3, footprint);
            let green = [0.14, 0.26, 0.08];
            let dry = [0.33, 0.30, 0.16];
            let mut c = mix(green, dry, ((patches - 0.35) * 2.5).clamp(0.0, 1.0));
            c = scale(c, 0.7 + 0.6 * n);
            // Shrubs: dark blobs where a low-frequency field is high.
            let shrub = fbm(seed, 73, x, y, 3.0, 3, footprint);
            mix(
                c,
                [0.05, 0.12, 0.04],
                ((shrub - 0.68) * 8.0).clamp(0.0, 1.0),
            )
        }
    }
}

/// Sky colour for a unit direction with `up` its vertical component.
pub fn sky_color(up: f64) -> Rgb {
    let t = up.clamp(0.0, 1.0).sqrt();
    mix([0.78, 0.82, 0.86], [0.35, 0.5, 0.75], t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fbm_stays_in_unit_range_and_fades_to_its_mean() {
        for i in 0..500 {
            let x = i as f64 * 0.37;
            let v = fbm(3, 1, x, 1.3 * x, 1.0, 6, 0.01);
            assert!((0.0..=1.0).contains(&v), "{v}");
            // A footprint far above every wavelength leaves only the mean.
            assert!((fbm(3, 1, x, 1.3 * x, 1.0, 6, 100.0) - 0.5).abs() < 1e-12);
        }
    }

    #[test]
    fn band_is_the_box_filtered_indicator() {
        assert_eq!(band(0.5, 0.0, 1.0, 0.1), 1.0);
        assert_eq!(band(2.0, 0.0, 1.0, 0.1), 0.0);
        // Sample centred on the edge: half inside.
        assert!((band(1.0, 0.0, 1.0, 0.2) - 0.5).abs() < 1e-12);
    }
}
