//! The GPU path against the CPU path, same inputs, same assertions.
//!
//! Needs a Vulkan/Metal/DX12 adapter. Without a GPU, Mesa's software Vulkan serves:
//!     apt-get install -y mesa-vulkan-drivers     # lavapipe
//! (set `XDG_RUNTIME_DIR` to a writable folder if the loader asks for it). A test
//! that finds no adapter FAILS: it never compares the CPU path with itself. Each
//! prints the adapter it used.
//! Run: `cargo test --release --features gpu --test 'gpu_*'`.
//!
//! Tolerances: backbone descriptors and fine logits within 1e-3 × the CPU output's
//! largest magnitude; coarse normalisers within 1e-3 relative; coarse match sets
//! identical except where the CPU's own f64 numbers show a tie (the best and second
//! best `ln P` of the row or column within 1e-3) or a confidence within 1e-3 of θc.
//! Weights (backbone and fine tests; the synthetic coarse test needs none) are found
//! as the binary finds them; missing, the test fails under `CI=true`, else prints a
//! notice and returns. Inputs are 256×192 so that software Vulkan takes seconds.
#![cfg(feature = "gpu")]

mod support;

use std::collections::BTreeSet;
use std::sync::OnceLock;

use tiepoint::gpu::{self, GpuBackbone, GpuContext, GpuFineHead};
use tiepoint::matcher::coarse::{self, CoarseMatch, CoarseOptions};
use tiepoint::matcher::device::Device;
use tiepoint::matcher::fine::{decode_offset, FineOptions};
use tiepoint::matcher::network::{StateDict, XFeat, DESC_DIM};
use tiepoint::matcher::preprocess::GrayImage32;
use tiepoint::util::rng::Rng;

const REL_TOL: f64 = 1e-3;

fn ctx() -> &'static GpuContext {
    static CTX: OnceLock<GpuContext> = OnceLock::new();
    let ctx = CTX.get_or_init(|| {
        if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
            let dir = std::env::temp_dir().join("tiepoint-xdg-runtime");
            std::fs::create_dir_all(&dir).expect("temp dir");
            std::env::set_var("XDG_RUNTIME_DIR", &dir);
        }
        GpuContext::new().unwrap_or_else(|e| {
            panic!("no GPU adapter, so the GPU path cannot be tested (install mesa-vulkan-drivers for software Vulkan): {e}")
        })
    });
    eprintln!("GPU adapter: {}", ctx.adapter());
    ctx
}

struct Networks {
    sd: StateDict,
    cpu: XFeat,
}

fn networks() -> Option<&'static Networks> {
    static NETS: OnceLock<Option<Networks>> = OnceLock::new();
    NETS.get_or_init(|| {
        let path = support::weights()?;
        let sd = StateDict::load(&path).expect("weights load");
        let cpu = XFeat::from_state_dict(&sd).expect("weights parse");
        Some(Networks { sd, cpu })
    })
    .as_ref()
}

/// A deterministic textured scene (sinusoids plus random soft blobs), 0..1.
fn scene(width: usize, height: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let blobs: Vec<(f64, f64, f64, f64)> = (0..160)
        .map(|_| {
            (
                rng.uniform() * width as f64,
                rng.uniform() * height as f64,
                2.0 + 10.0 * rng.uniform(),
                rng.uniform() - 0.5,
            )
        })
        .collect();
    let mut out = vec![0.0f32; width * height];
    for y in 0..height {
        for x in 0..width {
            let (xf, yf) = (x as f64, y as f64);
            let mut v = 0.5
                + 0.15 * (xf * 0.11).sin() * (yf * 0.07).cos()
                + 0.1 * ((xf + 2.0 * yf) * 0.031).sin();
            for &(bx, by, r, a) in &blobs {
                let d2 = (xf - bx).powi(2) + (yf - by).powi(2);
                v += a * (-d2 / (2.0 * r * r)).exp();
            }
            out[y * width + x] = v.clamp(0.0, 1.0) as f32;
        }
    }
    out
}

fn crop(src: &[f32], src_w: usize, x0: usize, y0: usize, w: usize, h: usize) -> GrayImage32 {
    let mut data = Vec::with_capacity(w * h);
    for y in y0..y0 + h {
        data.extend_from_slice(&src[y * src_w + x0..y * src_w + x0 + w]);
    }
    GrayImage32::new(w as u32, h as u32, data).expect("image")
}

/// Two overlapping 256×192 views of one scene (B shifted by (16, 8) px).
fn image_pair() -> (GrayImage32, GrayImage32) {
    let big = scene(300, 220, 42);
    (
        crop(&big, 300, 8, 8, 256, 192),
        crop(&big, 300, 24, 16, 256, 192),
    )
}

fn assert_close(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(f64::from(v.abs())));
    assert!(scale > 0.0, "{what}: the CPU output is all zeros");
    let (mut worst, mut at) = (0.0f64, 0usize);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(g.is_finite(), "{what}[{i}] is not finite on the GPU");
        let d = f64::from((g - w).abs());
        if d > worst {
            worst = d;
            at = i;
        }
    }
    eprintln!(
        "{what}: max |gpu - cpu| {worst:.3e} at {at} (gpu {}, cpu {}), max |cpu| {scale:.4}, ratio {:.3e}",
        got[at],
        want[at],
        worst / scale
    );
    assert!(
        worst <= REL_TOL * scale,
        "{what}: max |gpu - cpu| {worst} exceeds {REL_TOL} x {scale}"
    );
}

/// Is `(i, j)`'s membership sensitive to rounding: a near-tie of `ln P` in row `i` or
/// column `j`, or `P` within 1e-3 of the threshold (computed here in f64).
fn borderline(a: &[f32], b: &[f32], opts: &CoarseOptions, i: usize, j: usize) -> bool {
    let prep = |d: &[f32], scale: f64| -> Vec<f64> {
        d.chunks_exact(DESC_DIM)
            .flat_map(|r| {
                let n = r.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
                let f = if opts.normalize && n > 0.0 {
                    scale / n
                } else {
                    scale
                };
                r.iter().map(move |v| f64::from(*v) * f).collect::<Vec<_>>()
            })
            .collect()
    };
    let pa = prep(a, 1.0 / f64::from(opts.temperature));
    let pb = prep(b, 1.0);
    let (n, m) = (pa.len() / DESC_DIM, pb.len() / DESC_DIM);
    let s = |i: usize, j: usize| -> f64 {
        (0..DESC_DIM)
            .map(|d| pa[i * DESC_DIM + d] * pb[j * DESC_DIM + d])
            .sum()
    };
    let lse = |v: Vec<f64>| -> f64 {
        let mx = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        mx + v.iter().map(|x| (x - mx).exp()).sum::<f64>().ln()
    };
    let lse_row: Vec<f64> = (0..n)
        .map(|r| lse((0..m).map(|c| s(r, c)).collect()))
        .collect();
    let lse_col: Vec<f64> = (0..m)
        .map(|c| lse((0..n).map(|r| s(r, c)).collect()))
        .collect();
    let lp = |r: usize, c: usize| 2.0 * s(r, c) - lse_row[r] - lse_col[c];
    let top2 = |mut v: Vec<f64>| {
        v.sort_by(|x, y| y.total_cmp(x));
        v[0] - v.get(1).copied().unwrap_or(f64::NEG_INFINITY)
    };
    let p = lp(i, j).exp();
    top2((0..m).map(|c| lp(i, c)).collect()) < 1e-3
        || top2((0..n).map(|r| lp(r, j)).collect()) < 1e-3
        || (p - f64::from(opts.threshold)).abs() < 1e-3
}

fn compare_matches(what: &str, a: &[f32], b: &[f32], opts: &CoarseOptions, min_matches: usize) {
    let cpu = coarse::match_coarse(a, b, DESC_DIM, opts).expect("cpu coarse");
    let gpu_m = gpu::match_coarse(ctx(), a, b, DESC_DIM, opts).expect("gpu coarse");
    eprintln!(
        "{what}: {} CPU matches, {} GPU matches",
        cpu.len(),
        gpu_m.len()
    );
    assert!(
        cpu.len() >= min_matches,
        "{what}: only {} CPU matches",
        cpu.len()
    );
    let key = |m: &CoarseMatch| (m.idx_a, m.idx_b);
    let cs: BTreeSet<_> = cpu.iter().map(key).collect();
    let gs: BTreeSet<_> = gpu_m.iter().map(key).collect();
    let differ: Vec<_> = cs.symmetric_difference(&gs).copied().collect();
    assert!(
        differ.len() * 100 <= cpu.len().max(1),
        "{what}: {} of {} differ",
        differ.len(),
        cpu.len()
    );
    for &(i, j) in &differ {
        assert!(
            borderline(a, b, opts, i as usize, j as usize),
            "{what}: match ({i}, {j}) is in one set only and is no tie"
        );
    }
    let gpu_by: std::collections::BTreeMap<_, _> =
        gpu_m.iter().map(|m| (key(m), m.confidence)).collect();
    for m in &cpu {
        if let Some(g) = gpu_by.get(&key(m)) {
            let d = f64::from((g - m.confidence).abs());
            assert!(
                d <= REL_TOL * f64::from(m.confidence),
                "{what}: P of ({}, {}) cpu {} gpu {g}",
                m.idx_a,
                m.idx_b,
                m.confidence
            );
        }
    }
}

/// Random descriptors where B holds noisy, shuffled copies of part of A.
fn synthetic_descriptors(seed: u64, n: usize, m: usize) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::new(seed);
    let a: Vec<f32> = (0..n * DESC_DIM).map(|_| rng.normal() as f32).collect();
    let mut b = Vec::with_capacity(m * DESC_DIM);
    for r in 0..m {
        if r % 3 != 2 {
            let src = (r * 7 + 3) % n;
            for d in 0..DESC_DIM {
                b.push(a[src * DESC_DIM + d] + 0.3 * rng.normal() as f32);
            }
        } else {
            for _ in 0..DESC_DIM {
                b.push(rng.normal() as f32);
            }
        }
    }
    (a, b)
}

#[test]
fn gpu_backbone_descriptors_match_cpu() {
    let ctx = ctx();
    let Some(nets) = networks() else { return };
    let gpu_net = GpuBackbone::from_state_dict(ctx, &nets.sd).expect("upload");
    let (img, _) = image_pair();
    let cpu = nets.cpu.dense_features(&img).expect("cpu forward");
    let gpu_d = gpu_net.descriptors(ctx, &img).expect("gpu forward");
    assert_eq!((gpu_d.h8, gpu_d.w8), (cpu.h8, cpu.w8));
    assert_eq!((gpu_d.h8, gpu_d.w8), (24, 32));
    assert_close("descriptors", &gpu_d.desc, &cpu.desc);
}

#[test]
fn gpu_backbone_rejects_bad_size() {
    let ctx = ctx();
    let Some(nets) = networks() else { return };
    let gpu_net = GpuBackbone::from_state_dict(ctx, &nets.sd).expect("upload");
    let img = GrayImage32::new(100, 64, vec![0.5; 6400]).expect("image");
    assert!(matches!(
        gpu_net.descriptors(ctx, &img),
        Err(gpu::GpuError::InputSize { .. })
    ));
}

#[test]
fn gpu_coarse_synthetic_matches_cpu() {
    let (a, b) = synthetic_descriptors(5, 300, 260);
    let opts = CoarseOptions::default();
    let cpu_n = coarse::log_normalizers(&a, &b, DESC_DIM, &opts).expect("cpu");
    let gpu_n = gpu::coarse::log_normalizers(ctx(), &a, &b, DESC_DIM, &opts).expect("gpu");
    for (what, g, c) in [
        ("lse_row", &gpu_n.lse_row, &cpu_n.lse_row),
        ("lse_col", &gpu_n.lse_col, &cpu_n.lse_col),
    ] {
        assert_eq!(g.len(), c.len());
        for (k, (x, y)) in g.iter().zip(c.iter()).enumerate() {
            assert!(
                (x - y).abs() <= REL_TOL * y.abs().max(1.0),
                "{what}[{k}]: gpu {x} cpu {y}"
            );
        }
    }
    // 173 of B's rows are noisy copies of A's rows.
    compare_matches("synthetic, normalised τ=0.02", &a, &b, &opts, 100);
    compare_matches(
        "synthetic, raw τ=5",
        &a,
        &b,
        &CoarseOptions::raw_as_trained(),
        50,
    );
}

#[test]
fn gpu_coarse_real_descriptors_match_cpu() {
    let Some(nets) = networks() else { return };
    let (ia, ib) = image_pair();
    let da = nets.cpu.dense_features(&ia).expect("cpu a");
    let db = nets.cpu.dense_features(&ib).expect("cpu b");
    compare_matches(
        "XFeat descriptors, normalised τ=0.02",
        &da.desc,
        &db.desc,
        &CoarseOptions::default(),
        100,
    );
}

#[test]
fn gpu_fine_logits_and_offsets_match_cpu() {
    let ctx = ctx();
    let Some(nets) = networks() else { return };
    let head = GpuFineHead::from_state_dict(ctx, &nets.sd).expect("upload");
    let (ia, ib) = image_pair();
    let da = nets.cpu.dense_features(&ia).expect("cpu a");
    let db = nets.cpu.dense_features(&ib).expect("cpu b");
    let matches = coarse::match_coarse(&da.desc, &db.desc, DESC_DIM, &CoarseOptions::default())
        .expect("coarse");
    assert!(
        matches.len() >= 100,
        "only {} coarse matches",
        matches.len()
    );
    let n = matches.len();
    let mut fa = Vec::with_capacity(n * DESC_DIM);
    let mut fb = Vec::with_capacity(n * DESC_DIM);
    for m in &matches {
        fa.extend_from_slice(&da.desc[m.idx_a as usize * DESC_DIM..][..DESC_DIM]);
        fb.extend_from_slice(&db.desc[m.idx_b as usize * DESC_DIM..][..DESC_DIM]);
    }
    let cpu = nets.cpu.fine_logits(&fa, &fb, n).expect("cpu fine");
    let gpu_l = head.logits(ctx, &fa, &fb, n).expect("gpu fine");
    assert_close("fine logits", &gpu_l, &cpu);
    let opts = FineOptions::default();
    let mut worst = 0.0f64;
    for (g, c) in gpu_l.chunks_exact(64).zip(cpu.chunks_exact(64)) {
        let og = decode_offset(g, &opts).expect("decode");
        let oc = decode_offset(c, &opts).expect("decode");
        worst = worst.max((og.dx - oc.dx).abs()).max((og.dy - oc.dy).abs());
        assert!((og.confidence - oc.confidence).abs() <= 1e-3 * oc.confidence);
    }
    eprintln!("fine offsets: max |gpu - cpu| {worst:.3e} px over {n} matches");
    assert!(worst <= 1e-3, "fine offsets differ by {worst} px");
    assert!(matches!(
        head.logits(ctx, &fa[..64], &fb, n),
        Err(gpu::GpuError::FineInput { .. })
    ));
}

#[test]
fn device_choice_parses_gpu_takes_the_adapter_and_auto_only_a_hardware_one() {
    assert_eq!("CPU".parse::<Device>(), Ok(Device::Cpu));
    assert_eq!("auto".parse::<Device>(), Ok(Device::Auto));
    assert!("tpu".parse::<Device>().is_err());
    let software = ctx().adapter().is_software();
    // `gpu` takes any adapter, software ones too.
    let (backend, note) = gpu::select(Device::Gpu).expect("select gpu");
    assert!(matches!(backend, gpu::Backend::Gpu(_)) && note.is_none());
    // `auto` takes a hardware adapter; beside a software one only, it runs the CPU
    // path and names the adapter it passed over.
    let (backend, note) = gpu::select(Device::Auto).expect("select auto");
    if software {
        assert!(
            matches!(backend, gpu::Backend::Cpu),
            "{}",
            backend.describe()
        );
        let note = note.expect("auto says why it runs on the CPU");
        assert!(
            note.contains("software") && note.contains(&ctx().adapter().name),
            "{note}"
        );
    } else {
        assert!(
            matches!(backend, gpu::Backend::Gpu(_)),
            "auto fell back to the CPU beside a hardware GPU: {note:?}"
        );
    }
    eprintln!("auto resolved to {}", backend.describe());
    assert!(matches!(
        gpu::select(Device::Cpu).expect("cpu"),
        (gpu::Backend::Cpu, None)
    ));
}

/// More columns than one chunk of the GPU kernel and than ~1,000 (where one
/// invocation walking every column lost columns on lavapipe).
#[test]
fn gpu_coarse_many_columns_matches_cpu() {
    let (a, b) = synthetic_descriptors(9, 1500, 1300);
    let opts = CoarseOptions::default();
    let cpu_n = coarse::log_normalizers(&a, &b, DESC_DIM, &opts).expect("cpu");
    let gpu_n = gpu::coarse::log_normalizers(ctx(), &a, &b, DESC_DIM, &opts).expect("gpu");
    for (x, y) in gpu_n
        .lse_row
        .iter()
        .chain(&gpu_n.lse_col)
        .zip(cpu_n.lse_row.iter().chain(&cpu_n.lse_col))
    {
        assert!(
            (x - y).abs() <= REL_TOL * y.abs().max(1.0),
            "lse: gpu {x} cpu {y}"
        );
    }
    compare_matches(
        "synthetic 1500 x 1300, normalised τ=0.02",
        &a,
        &b,
        &opts,
        500,
    );
}
