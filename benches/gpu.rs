//! Pairs per second, GPU and CPU, in one run.
//!
//!     cargo bench --features gpu --bench gpu                      # 1440x1056, 1 pair
//!     cargo bench --features gpu --bench gpu -- --pairs 4         # a chain of 4 pairs
//!     cargo bench --features gpu --bench gpu -- --size 1024x768 --reps 3
//!
//! `--pairs N` matches a chain of N+1 views (pairs (k, k+1)): every view's backbone
//! forward once (descriptors), then per pair coarse matching of every cell against
//! every cell and the fine head in both directions on the coarse matches — what
//! `tiepoint match --rotation none` does. Pairs per second = N / (all of it); the
//! matching-only rate (features cached, as for an image's later pairs) is printed too.
//! Inputs: overlapping views (shifted by (24, 16) px each) of one seeded synthetic
//! texture at the network size (default 1440x1056, a 4:3 photo at the paper's 1440 px).
//! Prints the adapter; on a machine without a GPU that is Mesa's software Vulkan
//! (lavapipe), which runs on the CPU cores and says nothing of GPU speed (what it gave:
//! docs/decisions/146-gpu-software-vulkan-speed.md). Weights are found as the binary
//! finds them.
use std::time::Instant;

use tiepoint::gpu::{self, GpuBackbone, GpuContext, GpuFineHead};
use tiepoint::matcher::coarse::{self, CoarseMatch, CoarseOptions};
use tiepoint::matcher::network::{StateDict, XFeat, CELL, DESC_DIM};
use tiepoint::matcher::preprocess::GrayImage32;
use tiepoint::matcher::weights_path::resolve_weights;
use tiepoint::util::rng::Rng;

/// Value noise (bilinear between random lattice values, three octaves), 0..1.
fn texture(width: usize, height: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let mut out = vec![0.0f32; width * height];
    for (octave, cell) in [(0, 48usize), (1, 12), (2, 4)] {
        let (gw, gh) = (width / cell + 2, height / cell + 2);
        let lattice: Vec<f32> = (0..gw * gh).map(|_| rng.uniform() as f32).collect();
        let amp = 0.5f32.powi(octave);
        for y in 0..height {
            let (fy, ty) = ((y / cell), (y % cell) as f32 / cell as f32);
            for x in 0..width {
                let (fx, tx) = ((x / cell), (x % cell) as f32 / cell as f32);
                let v00 = lattice[fy * gw + fx];
                let v01 = lattice[fy * gw + fx + 1];
                let v10 = lattice[(fy + 1) * gw + fx];
                let v11 = lattice[(fy + 1) * gw + fx + 1];
                let v =
                    (v00 * (1.0 - tx) + v01 * tx) * (1.0 - ty) + (v10 * (1.0 - tx) + v11 * tx) * ty;
                out[y * width + x] += amp * v / 1.75;
            }
        }
    }
    out
}

fn crop(src: &[f32], src_w: usize, x0: usize, y0: usize, w: usize, h: usize) -> GrayImage32 {
    let mut data = Vec::with_capacity(w * h);
    for y in y0..y0 + h {
        data.extend_from_slice(&src[y * src_w + x0..y * src_w + x0 + w]);
    }
    match GrayImage32::new(w as u32, h as u32, data) {
        Ok(img) => img,
        Err(e) => panic!("bench image: {e}"),
    }
}

fn gather(m: &[CoarseMatch], da: &[f32], db: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let mut fa = Vec::with_capacity(m.len() * DESC_DIM);
    let mut fb = Vec::with_capacity(m.len() * DESC_DIM);
    for c in m {
        fa.extend_from_slice(&da[c.idx_a as usize * DESC_DIM..][..DESC_DIM]);
        fb.extend_from_slice(&db[c.idx_b as usize * DESC_DIM..][..DESC_DIM]);
    }
    (fa, fb)
}

/// Seconds spent over the whole chain (best of the reps, per stage).
#[derive(Default, Clone, Copy)]
struct Times {
    backbone: f64,
    coarse: f64,
    fine: f64,
    matches: usize,
}

fn report(label: &str, runs: &[Times], pairs: usize) {
    let best = |f: fn(&Times) -> f64| runs.iter().map(f).fold(f64::MAX, f64::min);
    let (bb, co, fi) = (best(|t| t.backbone), best(|t| t.coarse), best(|t| t.fine));
    let n = pairs as f64;
    println!(
        "{label}: backbone {:.3} s ({} images), coarse {:.3} s, fine {:.3} s ({} matches over {pairs} pairs) -> {:.4} pairs/s, {:.4} pairs/s with cached features",
        bb,
        pairs + 1,
        co,
        fi,
        runs[0].matches,
        n / (bb + co + fi),
        n / (co + fi)
    );
}

/// `--size WxH`, `--reps N`, `--pairs N` (see the module docs).
fn parse_args() -> ((usize, usize), usize, usize) {
    let args: Vec<String> = std::env::args().collect();
    let mut size = (1440usize, 1056usize);
    let mut reps = 1usize;
    let mut pairs = 1usize;
    let mut i = 1;
    while i < args.len() {
        match args[i].as_str() {
            "--size" if i + 1 < args.len() => {
                let (w, h) = args[i + 1].split_once('x').expect("--size WxH");
                size = (w.parse().expect("width"), h.parse().expect("height"));
                i += 1;
            }
            "--pairs" if i + 1 < args.len() => {
                pairs = args[i + 1].parse().expect("--pairs N");
                assert!(pairs >= 1, "--pairs must be at least 1");
                i += 1;
            }
            "--reps" if i + 1 < args.len() => {
                reps = args[i + 1].parse().expect("--reps N");
                i += 1;
            }
            _ => {}
        }
        i += 1;
    }
    (size, reps, pairs)
}

/// Backbone, coarse and fine head on the GPU, `reps` times over the chain of views.
fn gpu_runs(
    ctx: &GpuContext,
    gpu_net: &GpuBackbone,
    head: &GpuFineHead,
    views: &[GrayImage32],
    opts: &CoarseOptions,
    reps: usize,
) -> Vec<Times> {
    let mut gpu_runs = Vec::new();
    for _ in 0..reps {
        let mut times = Times::default();
        let t = Instant::now();
        let descs: Vec<Vec<f32>> = views
            .iter()
            .map(|v| {
                gpu_net
                    .descriptors(&ctx, v)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .desc
            })
            .collect();
        times.backbone = t.elapsed().as_secs_f64();
        for pair in descs.windows(2) {
            let (da, db) = (&pair[0], &pair[1]);
            let t = Instant::now();
            let m =
                gpu::match_coarse(&ctx, da, db, DESC_DIM, opts).unwrap_or_else(|e| panic!("{e}"));
            times.coarse += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let (fa, fb) = gather(&m, da, db);
            let _ab = head
                .logits(&ctx, &fa, &fb, m.len())
                .unwrap_or_else(|e| panic!("{e}"));
            let _ba = head
                .logits(&ctx, &fb, &fa, m.len())
                .unwrap_or_else(|e| panic!("{e}"));
            times.fine += t.elapsed().as_secs_f64();
            times.matches += m.len();
        }
        gpu_runs.push(times);
    }
    gpu_runs
}

/// The same work on the CPU path.
fn cpu_runs(
    cpu_net: &XFeat,
    views: &[GrayImage32],
    opts: &CoarseOptions,
    reps: usize,
) -> Vec<Times> {
    let mut cpu_runs = Vec::new();
    for _ in 0..reps {
        let mut times = Times::default();
        let t = Instant::now();
        let descs: Vec<Vec<f32>> = views
            .iter()
            .map(|v| {
                cpu_net
                    .dense_features(v)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .desc
            })
            .collect();
        times.backbone = t.elapsed().as_secs_f64();
        for pair in descs.windows(2) {
            let (da, db) = (&pair[0], &pair[1]);
            let t = Instant::now();
            let m = coarse::match_coarse(da, db, DESC_DIM, opts).unwrap_or_else(|e| panic!("{e}"));
            times.coarse += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let (fa, fb) = gather(&m, da, db);
            let _ab = cpu_net
                .fine_logits(&fa, &fb, m.len())
                .unwrap_or_else(|e| panic!("{e}"));
            let _ba = cpu_net
                .fine_logits(&fb, &fa, m.len())
                .unwrap_or_else(|e| panic!("{e}"));
            times.fine += t.elapsed().as_secs_f64();
            times.matches += m.len();
        }
        cpu_runs.push(times);
    }
    cpu_runs
}

/// Agreement of the GPU with the CPU at this size (the tests check it at 256x192).
fn agreement(
    ctx: &GpuContext,
    gpu_net: &GpuBackbone,
    cpu_net: &XFeat,
    (ia, ib): (&GrayImage32, &GrayImage32),
    opts: &CoarseOptions,
) {
    let ga = gpu_net
        .descriptors(&ctx, ia)
        .unwrap_or_else(|e| panic!("{e}"));
    let ca = cpu_net.dense_features(ia).unwrap_or_else(|e| panic!("{e}"));
    let cb = cpu_net.dense_features(ib).unwrap_or_else(|e| panic!("{e}"));
    let scale = ca.desc.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let worst = ga
        .desc
        .iter()
        .zip(&ca.desc)
        .fold(0.0f32, |m, (g, c)| m.max((g - c).abs()));
    println!(
        "agreement: descriptors max |gpu - cpu| / max |cpu| = {:.3e}",
        worst / scale
    );
    let mc =
        coarse::match_coarse(&ca.desc, &cb.desc, DESC_DIM, opts).unwrap_or_else(|e| panic!("{e}"));
    let mg = gpu::match_coarse(&ctx, &ca.desc, &cb.desc, DESC_DIM, opts)
        .unwrap_or_else(|e| panic!("{e}"));
    let same = mg
        .iter()
        .filter(|g| mc.iter().any(|c| c.idx_a == g.idx_a && c.idx_b == g.idx_b))
        .count();
    println!(
        "agreement: coarse on the CPU's descriptors: {} CPU, {} GPU, {same} in both",
        mc.len(),
        mg.len()
    );
}

fn main() {
    let (size, reps, pairs) = parse_args();
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let dir = std::env::temp_dir().join("tiepoint-xdg-runtime");
        let _ = std::fs::create_dir_all(&dir);
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
    let path = resolve_weights(None).unwrap_or_else(|e| panic!("{e}"));
    let sd = StateDict::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let cpu_net = XFeat::from_state_dict(&sd).unwrap_or_else(|e| panic!("{e}"));
    let ctx = GpuContext::new().unwrap_or_else(|e| panic!("{e}"));
    println!("adapter: {}", ctx.adapter());
    println!("CPU: {} rayon threads", rayon::current_num_threads());
    let gpu_net = GpuBackbone::from_state_dict(&ctx, &sd).unwrap_or_else(|e| panic!("{e}"));
    let head = GpuFineHead::from_state_dict(&ctx, &sd).unwrap_or_else(|e| panic!("{e}"));
    let (w, h) = size;
    let (bw, bh) = (w + 64 + 24 * pairs, h + 64 + 16 * pairs);
    let big = texture(bw, bh, 9);
    let views: Vec<GrayImage32> = (0..=pairs)
        .map(|k| crop(&big, bw, 16 + 24 * k, 16 + 16 * k, w, h))
        .collect();
    let (ia, ib) = (&views[0], &views[1]);
    println!(
        "network input {w}x{h}, {} cells per image, {pairs} pair(s), {reps} rep(s), best of reps",
        (w / CELL) * (h / CELL)
    );
    let opts = CoarseOptions::default();

    // Warm-up: compiles the GPU pipelines' driver code.
    let _ = gpu_net.descriptors(&ctx, &crop(&big, bw, 0, 0, 64, 64));

    let gpu_runs = gpu_runs(&ctx, &gpu_net, &head, &views, &opts, reps);
    report(&format!("GPU ({})", ctx.adapter().name), &gpu_runs, pairs);

    let cpu_runs = cpu_runs(&cpu_net, &views, &opts, reps);
    report(
        "CPU (dense_features includes the heatmap and keypoint heads)",
        &cpu_runs,
        pairs,
    );

    agreement(&ctx, &gpu_net, &cpu_net, (ia, ib), &opts);
}
