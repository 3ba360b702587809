//! XFeat backbone speed against the PyTorch reference, in one run.
//!
//!     cargo bench --bench backbone                  # 1024x768 and 1440x1056, 2 threads
//!     cargo bench --bench backbone -- --threads 2 --reps 5 --sizes 1024x768,1440x1056
//!
//! Prints, per size: Rust ms/image (median), the PyTorch reference's ms/image
//! with the same thread count (`scripts/xfeat_bench_torch.py` run with
//! `/usr/bin/python3`, the wheel unzipped at `$XFEAT_WHEEL_DIR`, default
//! /tmp/xfeat_wheel) and their ratio; the machine's sgemm GFLOP/s measured here
//! with the same `gemm` crate (1024³, threads as above); and each convolution
//! layer's achieved GFLOP/s. Weights are found as the binary finds them.
//! Sizes are the network input (multiples of 32): 1024 px → 1024x768,
//! 1440 px → 1440x1056 for 4:3 photos.

use std::process::Command;
use std::time::Instant;

use tiepoint::matcher::network::layers::sgemm_parallel;
use tiepoint::matcher::network::XFeat;
use tiepoint::matcher::preprocess::GrayImage32;
use tiepoint::matcher::weights_path::resolve_weights;
use tiepoint::util::rng::Rng;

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

fn torch_ms(
    w: usize,
    h: usize,
    threads: usize,
    reps: usize,
    weights: &std::path::Path,
) -> Option<f64> {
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
            s.split_whitespace()
                .find_map(|t| t.strip_prefix("median="))
                .and_then(|v| v.parse().ok())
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

fn main() {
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
    for (w, h) in sizes {
        let mut rng = Rng::new(0);
        let gray = GrayImage32::new(
            w as u32,
            h as u32,
            (0..w * h).map(|_| rng.uniform() as f32).collect(),
        )
        .expect("image");
        net.dense_features(&gray).expect("warm-up");
        let mut times = Vec::new();
        for _ in 0..reps {
            let t = Instant::now();
            let f = net.dense_features(&gray).expect("forward");
            times.push(t.elapsed().as_secs_f64());
            std::hint::black_box(f);
        }
        let rust_s = median(times);
        let flops = net.conv_flops(w, h);
        println!(
            "{w}x{h}: rust {:.1} ms/image, conv {:.2} GFLOP -> {:.1} GFLOP/s ({:.0}% of sgemm)",
            rust_s * 1e3,
            flops / 1e9,
            flops / rust_s / 1e9,
            100.0 * flops / rust_s / 1e9 / peak
        );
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
        if let Some(tms) = torch_ms(w, h, threads, reps, &weights) {
            println!(
                "{w}x{h}: torch {tms:.1} ms/image, rust/torch time ratio {:.2} (speed-up {:.2}x)",
                rust_s * 1e3 / tms,
                tms / (rust_s * 1e3)
            );
        }
    }
}
