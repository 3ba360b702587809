//! Coarse matching against the machine's sgemm, measured in one process.
//!
//! `cargo bench --bench coarse` (or `cargo bench --bench coarse -- 5400 21600` for
//! chosen sizes; N = M, d = 64). For each size, smallest first:
//! - the coarse matcher's wall time per pair and effective GFLOP/s, counting its two
//!   similarity passes as 2 × 2·N·M·d flops (the exponentials and maxima are not counted);
//! - peak RSS (VmHWM of /proc/self/status) after it, against the N×M f32 matrix it never
//!   holds;
//! then, last (it allocates an N×2048 f32 output slab), the `gemm` crate's sgemm on the
//! same product, all rayon threads, the same 2·N·M·d flops, and the ratio
//! coarse GFLOP/s / sgemm GFLOP/s.
//! Descriptors: seeded normal rows with planted noisy copies (one per two cells), so the
//! matcher finds and keeps matches as on real pairs.
use std::time::Instant;
use tiepoint::matcher::coarse::{match_coarse, CoarseOptions};
use tiepoint::util::rng::Rng;

const DIM: usize = 64;

fn descriptors(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::new(seed);
    let a: Vec<f32> = (0..n * DIM).map(|_| (rng.normal() * 2.0) as f32).collect();
    let mut b: Vec<f32> = (0..n * DIM).map(|_| (rng.normal() * 2.0) as f32).collect();
    for i in (0..n).step_by(2) {
        let j = (i * 7919) % n;
        for k in 0..DIM {
            b[j * DIM + k] = a[i * DIM + k] + (rng.normal() * 0.6) as f32;
        }
    }
    (a, b)
}

fn vm_hwm_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn sgemm_seconds(a: &[f32], b: &[f32], n: usize, m: usize) -> f64 {
    const SLAB: usize = 2048;
    let mut dst = vec![0.0f32; n * SLAB];
    let threads = rayon::current_num_threads();
    let start = Instant::now();
    let mut c0 = 0;
    while c0 < m {
        let tc = SLAB.min(m - c0);
        // SAFETY: dst is n×tc (row stride tc ≤ SLAB), a is n×DIM, b's rows c0..c0+tc
        // are read as a DIM×tc matrix; all within the slices.
        unsafe {
            gemm::gemm(
                n,
                tc,
                DIM,
                dst.as_mut_ptr(),
                1,
                tc as isize,
                false,
                a.as_ptr(),
                1,
                DIM as isize,
                b[c0 * DIM..].as_ptr(),
                DIM as isize,
                1,
                0.0f32,
                1.0f32,
                false,
                false,
                false,
                gemm::Parallelism::Rayon(threads),
            );
        }
        c0 += tc;
    }
    let secs = start.elapsed().as_secs_f64();
    std::hint::black_box(&dst);
    secs
}

fn main() {
    let mut sizes: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    if sizes.is_empty() {
        sizes = vec![5_400, 21_600];
    }
    sizes.sort_unstable();
    let opts = CoarseOptions::default();
    println!(
        "coarse bench: d = {DIM}, threads = {}, options {opts:?}",
        rayon::current_num_threads()
    );
    let base_kib = vm_hwm_kib().unwrap_or(0);
    let mut rows = Vec::new();
    for &n in &sizes {
        let (a, b) = descriptors(n, n as u64);
        let _ = match_coarse(&a[..DIM * 300], &b[..DIM * 300], DIM, &opts);
        let start = Instant::now();
        let matches = match match_coarse(&a, &b, DIM, &opts) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("coarse matching failed at N = {n}: {e}");
                std::process::exit(2);
            }
        };
        let secs = start.elapsed().as_secs_f64();
        let hwm = vm_hwm_kib().unwrap_or(0);
        let flops = 2.0 * 2.0 * (n * n * DIM) as f64;
        let full_mib = (n * n * 4) as f64 / (1 << 20) as f64;
        println!(
            "N = M = {n:>6}: coarse {secs:8.3} s/pair, {:7.1} GFLOP/s effective, {} matches, \
             peak RSS {:.1} MiB (start {:.1} MiB; the N×M f32 matrix would be {full_mib:.0} MiB)",
            flops / secs * 1e-9,
            matches.len(),
            hwm as f64 / 1024.0,
            base_kib as f64 / 1024.0,
        );
        rows.push((n, a, b, flops / secs * 1e-9));
    }
    for (n, a, b, coarse_gflops) in &rows {
        let secs = sgemm_seconds(a, b, *n, *n);
        let gflops = 2.0 * (n * n * DIM) as f64 / secs * 1e-9;
        println!(
            "N = M = {n:>6}: sgemm {secs:8.3} s, {gflops:7.1} GFLOP/s; coarse / sgemm = {:.2}",
            coarse_gflops / gflops
        );
    }
}
