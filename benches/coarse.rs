//! Coarse matching against the machine's sgemm, measured in one process.
//!
//! `cargo bench --bench coarse` (or `cargo bench --bench coarse -- 5400 21600` for
//! chosen sizes; N = M, d = 64). For each size, smallest first:
//! - the coarse matcher's wall time per pair and GFLOP/s, counting its one similarity
//!   pass as 2·N·M·d flops (the exponentials, maxima and candidates are not counted),
//!   and the same with the second pass it no longer needs (`match_coarse_two_pass`),
//!   with the ratio of their CPU times;
//! - peak RSS (VmHWM of /proc/self/status) after it, against the N×M f32 matrix it never
//!   holds;
//! then, last (the second allocates an N×2048 f32 output slab), the `gemm` crate's sgemm
//! on the same product with the same 2·N·M·d flops, all rayon threads, two ways: streamed
//! over the matcher's tiles (output in cache: the rate the matcher could reach) and as
//! one call per N×2048 slab (output to memory), each with the ratio
//! coarse GFLOP/s / sgemm GFLOP/s.
//! Descriptors: seeded normal rows with planted noisy copies (one per two cells), so the
//! matcher finds and keeps matches as on real pairs.
use std::time::Instant;
use tiepoint::matcher::coarse::{
    match_coarse, match_coarse_two_pass, CoarseOptions, TILE_COLS, TILE_ROWS,
};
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

/// This process's user + system CPU seconds (/proc/self/stat, clock ticks of 1/100 s).
/// On a shared machine the CPU time is steadier than the wall time.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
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

/// The same product streamed over the matcher's tiles (output kept in cache), rayon
/// over row tiles, nothing but gemm: the rate the matcher's two passes could reach.
fn streamed_sgemm_seconds(a: &[f32], b: &[f32], n: usize, m: usize) -> f64 {
    use rayon::prelude::*;
    let start = Instant::now();
    let checksum: f32 = (0..n.div_ceil(TILE_ROWS))
        .into_par_iter()
        .map(|t| {
            let r0 = t * TILE_ROWS;
            let tr = TILE_ROWS.min(n - r0);
            let mut tile = vec![0.0f32; TILE_ROWS * TILE_COLS];
            let mut acc = 0.0f32;
            let mut c0 = 0;
            while c0 < m {
                let tc = TILE_COLS.min(m - c0);
                // SAFETY: tile is tr×tc (row stride tc), a's rows r0..r0+tr are tr×DIM,
                // b's rows c0..c0+tc are read as DIM×tc; all within the slices.
                unsafe {
                    gemm::gemm(
                        tr,
                        tc,
                        DIM,
                        tile.as_mut_ptr(),
                        1,
                        tc as isize,
                        false,
                        a[r0 * DIM..].as_ptr(),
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
                        gemm::Parallelism::None,
                    );
                }
                acc += tile[0];
                c0 += tc;
            }
            acc
        })
        .sum();
    let secs = start.elapsed().as_secs_f64();
    std::hint::black_box(checksum);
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
        let cpu0 = cpu_seconds();
        let start = Instant::now();
        let matches = match match_coarse(&a, &b, DIM, &opts) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("coarse matching failed at N = {n}: {e}");
                std::process::exit(2);
            }
        };
        let secs = start.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - cpu0;
        let hwm = vm_hwm_kib().unwrap_or(0);
        let flops = 2.0 * (n * n * DIM) as f64;
        let full_mib = (n * n * 4) as f64 / (1 << 20) as f64;
        println!(
            "N = M = {n:>6}: coarse {secs:8.3} s/pair ({cpu:.2} CPU s), {:7.1} GFLOP/s effective, \
             {} matches, peak RSS {:.1} MiB (start {:.1} MiB; the N×M f32 matrix would be {full_mib:.0} MiB)",
            flops / secs * 1e-9,
            matches.len(),
            hwm as f64 / 1024.0,
            base_kib as f64 / 1024.0,
        );
        let cpu0 = cpu_seconds();
        let start = Instant::now();
        let two = match_coarse_two_pass(&a, &b, DIM, &opts).expect("two-pass coarse matching");
        let secs2 = start.elapsed().as_secs_f64();
        let cpu2 = cpu_seconds() - cpu0;
        println!(
            "N = M = {n:>6}: with the second pass {secs2:8.3} s/pair ({cpu2:.2} CPU s); \
             two passes / one pass = {:.2} by CPU time; same matches: {}",
            cpu2 / cpu.max(1e-9),
            two == matches
        );
        rows.push((n, a, b, flops / secs * 1e-9, cpu));
    }
    for (n, a, b, coarse_gflops, coarse_cpu) in &rows {
        let flops = 2.0 * (n * n * DIM) as f64;
        let cpu0 = cpu_seconds();
        let secs = streamed_sgemm_seconds(a, b, *n, *n);
        let cpu = cpu_seconds() - cpu0;
        let streamed = flops / secs * 1e-9;
        println!(
            "N = M = {n:>6}: sgemm over the matcher's {TILE_ROWS}×{TILE_COLS} tiles {secs:8.3} s \
             ({cpu:.2} CPU s), {streamed:7.1} GFLOP/s; coarse / sgemm = {:.2} by wall time, \
             {:.2} by CPU time",
            coarse_gflops / streamed,
            cpu / coarse_cpu
        );
        let secs = sgemm_seconds(a, b, *n, *n);
        let slab = flops / secs * 1e-9;
        println!(
            "N = M = {n:>6}: sgemm into N×2048 slabs (one call each) {secs:8.3} s, \
             {slab:7.1} GFLOP/s; coarse / sgemm = {:.2}",
            coarse_gflops / slab
        );
    }
}
