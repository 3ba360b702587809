//! XFeat backbone speed against the PyTorch reference, in one run.
//!
//!     cargo bench --bench backbone                  # 1024x768 and 1440x1056, 2 threads
//!     cargo bench --bench backbone -- --threads 2 --reps 5 --sizes 1024x768,1440x1056
//!
//! Prints, per size: Rust ms/image (median and min over `--reps`), the PyTorch
//! reference's ms/image (median and min)
//! with the same thread count (`scripts/xfeat_bench_torch.py` run with
//! `/usr/bin/python3`, the wheel unzipped at `$XFEAT_WHEEL_DIR`, default
//! /tmp/xfeat_wheel) and both ratios (on a shared machine the min is the one
//! least disturbed by other load); the machine's sgemm GFLOP/s measured here
//! with the same `gemm` crate (1024³, threads as above); and each convolution
//! layer's achieved GFLOP/s; and the fine head's rate on 8192 pairs. Weights are found as the binary finds them.
//! Sizes are the network input (multiples of 32): 1024 px → 1024x768,
//! 1440 px → 1440x1056 for 4:3 photos.

use std::process::Command;
use std::time::Instant;

use tiepoint::matcher::network::layers::sgemm_parallel;
use tiepoint::matcher::network::XFeat;
use tiepoint::matcher::preprocess::GrayImage32;
use tiepoint::matcher::weights_path::resolve_weights;
use tiepoint::util::rng::Rng;

/// CPU seconds (user + system, all threads) this process has used so far,
/// from `/proc/self/stat` (Linux; `None` elsewhere). Under contention from
/// other processes this is steadier than wall time.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the
    // 14th and 15th fields overall, in clock ticks (USER_HZ = 100 on Linux).
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn sgemm_gflops(threads: usize) -> f64 {
    let n = 1024;
    let mut rng = Rng::new(1);
    let a: Vec<f32> = (0..n * n).map(|_| rng.uniform() as f32).collect();
    let b: Vec<f32> = (0..n * n).map(|_| rng.uniform() as f32).collect();
    let mut c = vec![0.0f32; n * n];
    sgemm_parallel(n, n, n, &a, &b, &mut c, threads);
    let mut best = f64::MAX;
    for _ in 0..5 {
        let t = Instant::now();
        sgemm_parallel(n, n, n, &a, &b, &mut c, threads);
        best = best.min(t.elapsed().as_secs_f64());
    }
    2.0 * (n * n * n) as f64 / best / 1e9
}

/// The reference's (median, min) ms per image.
fn torch_ms(
    w: usize,
    h: usize,
    threads: usize,
    reps: usize,
    weights: &std::path::Path,
) -> Option<(f64, f64)> {
    let wheel = std::env::var("XFEAT_WHEEL_DIR").unwrap_or_else(|_| "/tmp/xfeat_wheel".into());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/xfeat_bench_torch.py");
    let out = Command::new("/usr/bin/python3")
        .arg(script)
        .args(["--wheel-dir", &wheel])
        .arg("--weights")
        .arg(weights)
        .args(["--width", &w.to_string(), "--height", &h.to_string()])
        .args([
            "--threads",
            &threads.to_string(),
            "--reps",
            &reps.to_string(),
        ])
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let s = String::from_utf8_lossy(&o.stdout);
            println!("  {}", s.trim());
            let field = |key: &str| {
                s.split_whitespace()
                    .find_map(|t| t.strip_prefix(key))
                    .and_then(|v| v.parse::<f64>().ok())
            };
            if let Some(c) = field("cpu=") {
                println!("  torch cpu {c:.1} ms/image (user+system, all threads)");
            }
            Some((field("median=")?, field("min=")?))
        }
        Ok(o) => {
            println!(
                "  torch reference failed: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            None
        }
        Err(e) => {
            println!("  torch reference not run (/usr/bin/python3: {e})");
            None
        }
    }
}

/// `--threads N`, `--reps N`, `--sizes WxH,...` (see the module docs).
fn parse_args() -> (usize, usize, Vec<(usize, usize)>) {
    let mut threads = 2usize;
    let mut reps = 5usize;
    let mut sizes = vec![(1024usize, 768usize), (1440, 1056)];
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--threads" => {
                threads = args[i + 1].parse().expect("--threads N");
                i += 1;
            }
            "--reps" => {
                reps = args[i + 1].parse().expect("--reps N");
                i += 1;
            }
            "--sizes" => {
                sizes = args[i + 1]
                    .split(',')
                    .map(|s| {
                        let (w, h) = s.split_once('x').expect("WxH");
                        (w.parse().expect("width"), h.parse().expect("height"))
                    })
                    .collect();
                i += 1;
            }
            _ => {} // cargo bench passes --bench
        }
        i += 1;
    }
    (threads, reps, sizes)
}

/// The fine head on a batch of descriptor pairs, as after coarse matching.
fn fine_head_rate(net: &XFeat) {
    let n = 8192;
    let mut rng = Rng::new(3);
    let fa: Vec<f32> = (0..n * 64).map(|_| rng.normal() as f32).collect();
    let fb: Vec<f32> = (0..n * 64).map(|_| rng.normal() as f32).collect();
    net.fine_logits(&fa, &fb, n).expect("fine head");
    let mut best = f64::MAX;
    for _ in 0..3 {
        let t = Instant::now();
        std::hint::black_box(net.fine_logits(&fa, &fb, n).expect("fine head"));
        best = best.min(t.elapsed().as_secs_f64());
    }
    let flops = 2.0 * n as f64 * (128.0 * 512.0 + 3.0 * 512.0 * 512.0 + 512.0 * 64.0);
    println!(
        "fine head: {n} pairs in {:.1} ms ({:.2} us/pair, {:.1} GFLOP/s)",
        best * 1e3,
        best * 1e6 / n as f64,
        flops / best / 1e9
    );
}

/// One size: the Rust forward's times and per-layer rates, then the torch reference's.
fn backbone_at(
    net: &XFeat,
    (w, h): (usize, usize),
    threads: usize,
    reps: usize,
    peak: f64,
    weights: &std::path::Path,
) {
    let mut rng = Rng::new(0);
    let gray = GrayImage32::new(
        w as u32,
        h as u32,
        (0..w * h).map(|_| rng.uniform() as f32).collect(),
    )
    .expect("image");
    net.dense_features(&gray).expect("warm-up");
    let mut times = Vec::new();
    let cpu0 = process_cpu_seconds();
    for _ in 0..reps {
        let t = Instant::now();
        let f = net.dense_features(&gray).expect("forward");
        times.push(t.elapsed().as_secs_f64());
        std::hint::black_box(f);
    }
    let rust_cpu = cpu0
        .zip(process_cpu_seconds())
        .map(|(a, b)| (b - a) / reps as f64);
    let rust_min = times.iter().copied().fold(f64::MAX, f64::min);
    let rust_s = median(times);
    let flops = net.conv_flops(w, h);
    println!(
        "{w}x{h}: rust median {:.1} ms/image (min {:.1}), conv {:.2} GFLOP -> {:.1} GFLOP/s at the min ({:.0}% of sgemm)",
        rust_s * 1e3,
        rust_min * 1e3,
        flops / 1e9,
        flops / rust_min / 1e9,
        100.0 * flops / rust_min / 1e9 / peak
    );
    if let Some(c) = rust_cpu {
        println!(
            "  rust cpu {:.1} ms/image (user+system, all threads)",
            c * 1e3
        );
    }
    let (_, prof) = net
        .dense_features_profiled(&gray)
        .expect("profiled forward");
    for t in &prof {
        if t.flops > 0.0 {
            println!(
                "    {:<16} {:7.2} ms {:7.3} GFLOP {:6.1} GFLOP/s",
                t.name,
                t.seconds * 1e3,
                t.flops / 1e9,
                t.flops / t.seconds / 1e9
            );
        } else {
            println!("    {:<16} {:7.2} ms", t.name, t.seconds * 1e3);
        }
    }
    if let Some((tmed, tmin)) = torch_ms(w, h, threads, reps, weights) {
        println!(
            "{w}x{h}: torch median {tmed:.1} ms/image (min {tmin:.1}); rust/torch time ratio: \
             median {:.3}, min {:.3} (speed-up {:.2}x at the min)",
            rust_s * 1e3 / tmed,
            rust_min * 1e3 / tmin,
            tmin / (rust_min * 1e3)
        );
    }
}

fn main() {
    let (threads, reps, sizes) = parse_args();
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .expect("rayon pool");
    let weights = match resolve_weights(None) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("backbone bench: {e}");
            std::process::exit(2);
        }
    };
    let net = XFeat::load(&weights).expect("load weights");
    let peak = sgemm_gflops(threads);
    println!("threads {threads}; sgemm (gemm crate, 1024^3): {peak:.1} GFLOP/s");
    fine_head_rate(&net);
    for size in sizes {
        backbone_at(&net, size, threads, reps, peak, &weights);
    }
}
