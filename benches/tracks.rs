//! Track strategies on generated matches at the scale of a real scene.
//!
//! `cargo bench --bench tracks` (or `cargo bench --bench tracks -- IMAGES MATCHES` for
//! other sizes; default 11 images, every pair, 55,000 matches per pair: 55 pairs,
//! about 3 million matches and 6 million points, fountain-P11 at 1440 px with dense
//! matching). Prints the wall time of `connect`, `grid:1` and `none` on the same input
//! in this process, with the thread count, and the keypoints and matches each keeps.
//!
//! Input: per image 1440 × 960 px, a pool of 120,000 scene points visible in every
//! image (each image sees the pool through its own small affine map); each pair
//! matches a random 55,000 of them, with independent 0.3 px jitter per pair and image
//! and a uniform P_f in [0.2, 1].
use std::time::Instant;

use tiepoint::tracks::{apply, PairMatches, TrackStrategy};
use tiepoint::util::rng::Rng;

const WIDTH: u32 = 1440;
const HEIGHT: u32 = 960;
const POOL: usize = 120_000;

fn generate(images: usize, per_pair: usize, seed: u64) -> Vec<PairMatches> {
    let mut rng = Rng::new(seed);
    let pool: Vec<[f64; 2]> = (0..POOL)
        .map(|_| [rng.range(40.0, 1400.0), rng.range(40.0, 920.0)])
        .collect();
    // Per image: x' = a x + b y + c, small rotation/scale/shift.
    let maps: Vec<[f64; 6]> = (0..images)
        .map(|_| {
            let angle = rng.range(-0.02, 0.02);
            let scale = rng.range(0.97, 1.0);
            let (s, c) = angle.sin_cos();
            [
                scale * c,
                -scale * s,
                rng.range(-10.0, 10.0),
                scale * s,
                scale * c,
                rng.range(-10.0, 10.0),
            ]
        })
        .collect();
    let project = |m: &[f64; 6], p: &[f64; 2], rng: &mut Rng| -> [f32; 2] {
        let x = m[0] * p[0] + m[1] * p[1] + m[2] + 0.3 * rng.normal();
        let y = m[3] * p[0] + m[4] * p[1] + m[5] + 0.3 * rng.normal();
        [
            x.clamp(0.0, f64::from(WIDTH)) as f32,
            y.clamp(0.0, f64::from(HEIGHT)) as f32,
        ]
    };
    let mut pairs = Vec::new();
    for a in 0..images {
        for b in a + 1..images {
            let mut p = PairMatches {
                image_id1: a as u32 + 1,
                image_id2: b as u32 + 1,
                size1: [WIDTH, HEIGHT],
                size2: [WIDTH, HEIGHT],
                points1: Vec::with_capacity(per_pair),
                points2: Vec::with_capacity(per_pair),
                confidence: Vec::with_capacity(per_pair),
            };
            for _ in 0..per_pair {
                let q = &pool[rng.below(POOL as u64) as usize];
                p.points1.push(project(&maps[a], q, &mut rng));
                p.points2.push(project(&maps[b], q, &mut rng));
                p.confidence.push(rng.range(0.2, 1.0) as f32);
            }
            pairs.push(p);
        }
    }
    pairs
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let images = args.first().copied().unwrap_or(11);
    let per_pair = args.get(1).copied().unwrap_or(55_000);
    let t = Instant::now();
    let pairs = generate(images, per_pair, 7);
    let matches: usize = pairs.iter().map(PairMatches::len).sum();
    println!(
        "input: {images} images, {} pairs, {matches} matches ({} points), generated in {:.2} s; {} rayon threads",
        pairs.len(),
        2 * matches,
        t.elapsed().as_secs_f64(),
        rayon::current_num_threads()
    );
    for strategy in [
        TrackStrategy::default(),
        TrackStrategy::Grid(1),
        TrackStrategy::None,
    ] {
        let mut times = Vec::new();
        let mut last = None;
        for _ in 0..3 {
            let t = Instant::now();
            let out = apply(strategy, &pairs).expect("generated input is valid");
            times.push(t.elapsed().as_secs_f64());
            last = Some(out);
        }
        times.sort_by(f64::total_cmp);
        let out = last.expect("three runs");
        println!(
            "{:<8} min {:.3} s, median {:.3} s; {} keypoints, {} matches kept ({:.1}%)",
            strategy.to_string(),
            times[0],
            times[1],
            out.num_keypoints(),
            out.num_matches(),
            100.0 * out.num_matches() as f64 / matches as f64
        );
    }
}
