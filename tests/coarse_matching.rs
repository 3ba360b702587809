//! Coarse matching against an independent naive reference: the full N×M similarity
//! matrix in f64, the dual softmax by definition (eqs. 1–3), mutual nearest neighbours
//! with lowest-index ties. Seeded random descriptors with planted matches, over sizes
//! that are and are not multiples of the tile size, N ≠ M, and exact duplicates.
use tiepoint::matcher::coarse::{
    candidates_per_line, exp_nonpositive, log_normalizers, match_coarse, match_coarse_two_pass,
    CoarseError, CoarseMatch, CoarseOptions, DescriptorSet, MAX_CANDIDATES, TILE_COLS, TILE_ROWS,
};
use tiepoint::util::rng::Rng;

const DIM: usize = 64;

struct Reference {
    log_p: Vec<f64>,
    lse_row: Vec<f64>,
    lse_col: Vec<f64>,
    n: usize,
    m: usize,
}

fn prepared_f64(desc: &[f32], normalize: bool) -> Vec<f64> {
    let mut out: Vec<f64> = desc.iter().map(|&v| f64::from(v)).collect();
    if normalize {
        for row in out.chunks_exact_mut(DIM) {
            let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 0.0 {
                row.iter_mut().for_each(|v| *v /= norm);
            }
        }
    }
    out
}

fn reference(a: &[f32], b: &[f32], opts: &CoarseOptions) -> Reference {
    let (n, m) = (a.len() / DIM, b.len() / DIM);
    let (a, b) = (
        prepared_f64(a, opts.normalize),
        prepared_f64(b, opts.normalize),
    );
    let tau = f64::from(opts.temperature);
    let mut s = vec![0.0f64; n * m];
    for i in 0..n {
        for j in 0..m {
            let mut dot = 0.0;
            for k in 0..DIM {
                dot += a[i * DIM + k] * b[j * DIM + k];
            }
            s[i * m + j] = dot / tau;
        }
    }
    let lse = |vals: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = vals.collect();
        let mx = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        mx + v.iter().map(|x| (x - mx).exp()).sum::<f64>().ln()
    };
    let lse_row: Vec<f64> = (0..n)
        .map(|i| lse(&mut (0..m).map(|j| s[i * m + j])))
        .collect();
    let lse_col: Vec<f64> = (0..m)
        .map(|j| lse(&mut (0..n).map(|i| s[i * m + j])))
        .collect();
    let mut log_p = s;
    for i in 0..n {
        for j in 0..m {
            // log of softmax_row · softmax_col
            log_p[i * m + j] = (log_p[i * m + j] - lse_row[i]) + (log_p[i * m + j] - lse_col[j]);
        }
    }
    Reference {
        log_p,
        lse_row,
        lse_col,
        n,
        m,
    }
}

impl Reference {
    fn lp(&self, i: usize, j: usize) -> f64 {
        self.log_p[i * self.m + j]
    }

    /// (argmax, margin to the runner-up) of row i; lowest index on ties.
    fn row_best(&self, i: usize) -> (usize, f64) {
        best_of((0..self.m).map(|j| self.lp(i, j)))
    }

    fn col_best(&self, j: usize) -> (usize, f64) {
        best_of((0..self.n).map(|i| self.lp(i, j)))
    }

    /// Mutual nearest neighbours with P ≥ θ, with their P and the smaller margin.
    fn matches(&self, threshold: f64) -> Vec<(usize, usize, f64, f64)> {
        let mut out = Vec::new();
        for i in 0..self.n {
            let (j, row_margin) = self.row_best(i);
            let (ci, col_margin) = self.col_best(j);
            let p = self.lp(i, j).exp();
            if ci == i && p >= threshold {
                out.push((i, j, p, row_margin.min(col_margin)));
            }
        }
        out
    }
}

fn best_of(values: impl Iterator<Item = f64>) -> (usize, f64) {
    let mut best = (usize::MAX, f64::NEG_INFINITY);
    let mut second = f64::NEG_INFINITY;
    for (k, v) in values.enumerate() {
        if v > best.1 {
            second = best.1;
            best = (k, v);
        } else if v > second {
            second = v;
        }
    }
    (best.0, best.1 - second)
}

/// A with random rows; B with random rows, `planted` of which are noisy copies of rows
/// of A (a random one-to-one map).
fn planted_pair(
    seed: u64,
    n: usize,
    m: usize,
    planted: usize,
    noise: f64,
    scale: f64,
) -> (Vec<f32>, Vec<f32>, Vec<(usize, usize)>) {
    let mut rng = Rng::new(seed);
    let a: Vec<f32> = (0..n * DIM)
        .map(|_| (rng.normal() * scale) as f32)
        .collect();
    let mut b: Vec<f32> = (0..m * DIM)
        .map(|_| (rng.normal() * scale) as f32)
        .collect();
    let mut rows_a: Vec<usize> = (0..n).collect();
    let mut rows_b: Vec<usize> = (0..m).collect();
    shuffle(&mut rng, &mut rows_a);
    shuffle(&mut rng, &mut rows_b);
    let pairs: Vec<(usize, usize)> = rows_a
        .into_iter()
        .zip(rows_b)
        .take(planted.min(n).min(m))
        .collect();
    for &(i, j) in &pairs {
        for k in 0..DIM {
            b[j * DIM + k] = a[i * DIM + k] + (rng.normal() * noise * scale) as f32;
        }
    }
    (a, b, pairs)
}

fn shuffle(rng: &mut Rng, v: &mut [usize]) {
    for k in (1..v.len()).rev() {
        let r = rng.below(k as u64 + 1) as usize;
        v.swap(k, r);
    }
}

fn check_properties(matches: &[CoarseMatch], n: usize, m: usize, threshold: f32) {
    let mut seen_a = vec![false; n];
    let mut seen_b = vec![false; m];
    for w in matches.windows(2) {
        assert!(w[0].idx_a < w[1].idx_a, "not sorted by idx_a");
    }
    for mt in matches {
        let (i, j) = (mt.idx_a as usize, mt.idx_b as usize);
        assert!(!seen_a[i] && !seen_b[j], "not one-to-one at ({i}, {j})");
        seen_a[i] = true;
        seen_b[j] = true;
        assert!(
            mt.confidence > 0.0 && mt.confidence <= 1.0,
            "P = {}",
            mt.confidence
        );
        assert!(mt.confidence >= threshold, "P = {} < θc", mt.confidence);
    }
}

/// Compares with the reference: matches with a clear margin (row/column runner-up and
/// threshold more than `margin` away in log P) must agree exactly; P to `p_tol` relative.
fn compare(
    ours: &[CoarseMatch],
    reference: &Reference,
    threshold: f32,
    margin: f64,
    p_tol: f64,
) -> usize {
    let ref_matches = reference.matches(f64::from(threshold));
    let mut worst_rel = 0.0f64;
    let clear = |p: f64, m: f64| m > margin && (p.ln() - f64::from(threshold).ln()).abs() > margin;
    for &(i, j, p, mg) in &ref_matches {
        if clear(p, mg) {
            assert!(
                ours.iter()
                    .any(|o| o.idx_a as usize == i && o.idx_b as usize == j),
                "reference match ({i}, {j}) P = {p} missing"
            );
        }
    }
    for o in ours {
        let (i, j) = (o.idx_a as usize, o.idx_b as usize);
        let p_ref = reference.lp(i, j).exp();
        let rel = (f64::from(o.confidence) - p_ref).abs() / p_ref;
        worst_rel = worst_rel.max(rel);
        assert!(
            rel <= p_tol,
            "P({i}, {j}) = {} vs {p_ref}: rel {rel:e}",
            o.confidence
        );
        if !ref_matches.iter().any(|r| r.0 == i && r.1 == j) {
            // Only a near-tie or near-threshold pair may differ.
            let (_, rm) = reference.row_best(i);
            let (_, cm) = reference.col_best(j);
            assert!(
                !clear(p_ref, rm.min(cm)),
                "extra match ({i}, {j}) P = {p_ref} with a clear margin"
            );
        }
    }
    eprintln!(
        "{} matches ({} in the reference), worst relative P error {worst_rel:.2e}",
        ours.len(),
        ref_matches.len()
    );
    ref_matches.len()
}

fn sizes() -> Vec<(usize, usize)> {
    vec![
        (1, 1),
        (7, 13),
        (TILE_ROWS, TILE_COLS),
        (TILE_ROWS + 1, TILE_COLS - 1),
        (300, 1100),
        (1337, 611),
        (8_500, 200), // more than 32 row tiles: blocks of several tiles
    ]
}

#[test]
fn normalisers_match_the_f64_reference() {
    for (seed, &(n, m)) in sizes().iter().enumerate() {
        for opts in [CoarseOptions::raw_as_trained(), CoarseOptions::default()] {
            let (a, b, _) = planted_pair(seed as u64 + 1, n, m, n.min(m) / 2, 0.1, 3.0);
            let got = log_normalizers(&a, &b, DIM, &opts).unwrap();
            let want = reference(&a, &b, &opts);
            assert_eq!(got.lse_row.len(), n);
            assert_eq!(got.lse_col.len(), m);
            let mut worst = 0.0f64;
            for (g, w) in got
                .lse_row
                .iter()
                .zip(&want.lse_row)
                .chain(got.lse_col.iter().zip(&want.lse_col))
            {
                worst = worst.max((g - w).abs() / w.abs().max(1.0));
            }
            // f32 products of |S| up to ~50: a few 1e-6 relative.
            eprintln!(
                "n={n} m={m} normalize={}: worst lse error {worst:.2e}",
                opts.normalize
            );
            assert!(worst < 2e-5, "n={n} m={m} {opts:?}: worst {worst:e}");
        }
    }
}

#[test]
fn matches_agree_with_the_f64_reference_over_sizes() {
    for (seed, &(n, m)) in sizes().iter().enumerate() {
        for opts in [CoarseOptions::raw_as_trained(), CoarseOptions::default()] {
            let planted = n.min(m) * 2 / 3;
            let (a, b, pairs) = planted_pair(100 + seed as u64, n, m, planted, 0.15, 3.0);
            let ours = match_coarse(&a, &b, DIM, &opts).unwrap();
            check_properties(&ours, n, m, opts.threshold);
            let want = reference(&a, &b, &opts);
            // P's relative error is ≈ 2δS + δlse: f32 similarities of |S| up to ~120
            // here (measured up to 1e-4); the exponential adds ≤ 5e-7.
            let n_ref = compare(&ours, &want, opts.threshold, 1e-3, 4e-4);
            // The planted pairs are found.
            let found = pairs
                .iter()
                .filter(|&&(i, j)| {
                    ours.iter()
                        .any(|o| o.idx_a as usize == i && o.idx_b as usize == j)
                })
                .count();
            assert!(
                found * 10 >= pairs.len() * 9,
                "n={n} m={m} {opts:?}: {found} of {} planted (reference has {n_ref})",
                pairs.len()
            );
        }
    }
}

#[test]
fn weak_signal_keeps_only_confident_pairs_like_the_reference() {
    // Heavy noise: many pairs fall below θc or lose mutuality; the threshold matters.
    let (n, m) = (700, 900);
    let opts = CoarseOptions {
        temperature: 0.05,
        threshold: 0.2,
        normalize: true,
    };
    let (a, b, _) = planted_pair(7, n, m, 600, 1.0, 1.0);
    let ours = match_coarse(&a, &b, DIM, &opts).unwrap();
    check_properties(&ours, n, m, opts.threshold);
    let want = reference(&a, &b, &opts);
    let n_ref = compare(&ours, &want, opts.threshold, 1e-3, 1e-4);
    assert!(n_ref > 20 && n_ref < 600, "reference keeps {n_ref}");
    let rejected = want
        .matches(0.0)
        .iter()
        .filter(|r| r.2 < f64::from(opts.threshold))
        .count();
    assert!(
        rejected > 0,
        "no mutual pair below θc: the case tests nothing"
    );
}

#[test]
fn exact_duplicates_break_ties_by_lowest_index() {
    let (n, m) = (400, 1200);
    let (mut a, mut b, _) = planted_pair(11, n, m, 0, 0.0, 1.0);
    let opts = CoarseOptions::default();
    let copy_row = |dst: &mut Vec<f32>, to: usize, src: &[f32], from: usize| {
        let row: Vec<f32> = src[from * DIM..(from + 1) * DIM].to_vec();
        dst[to * DIM..(to + 1) * DIM].copy_from_slice(&row);
    };
    // B rows 3 and 700 (another column tile) both equal A row 5.
    let a5 = a.clone();
    copy_row(&mut b, 3, &a5, 5);
    copy_row(&mut b, 700, &a5, 5);
    // A rows 2 and 300 (another row tile) both equal B row 40.
    let b40 = b.clone();
    copy_row(&mut a, 2, &b40, 40);
    copy_row(&mut a, 300, &b40, 40);
    let ours = match_coarse(&a, &b, DIM, &opts).unwrap();
    check_properties(&ours, n, m, opts.threshold);
    let has = |i: u32, j: u32| ours.iter().any(|o| o.idx_a == i && o.idx_b == j);
    assert!(has(5, 3), "(5, 3) missing: {ours:?}");
    assert!(!ours.iter().any(|o| o.idx_b == 700), "(_, 700) kept");
    assert!(has(2, 40), "(2, 40) missing");
    assert!(!ours.iter().any(|o| o.idx_a == 300), "(300, _) kept");
    // Each tie halves one softmax: P ≈ 0.5, as the reference says.
    let want = reference(&a, &b, &opts);
    for (i, j) in [(5usize, 3usize), (2, 40)] {
        let o = ours.iter().find(|o| o.idx_a as usize == i).unwrap();
        let p_ref = want.lp(i, j).exp();
        assert!((f64::from(o.confidence) - p_ref).abs() < 1e-4 * p_ref);
        assert!(p_ref > 0.4 && p_ref <= 0.5 + 1e-9, "P = {p_ref}");
    }
}

#[test]
fn output_does_not_depend_on_the_thread_count() {
    let (a, b, _) = planted_pair(21, 3_000, 2_500, 1_500, 0.3, 2.0);
    let opts = CoarseOptions::default();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| match_coarse(&a, &b, DIM, &opts).unwrap())
    };
    let one = run(1);
    assert!(one.len() > 1_000);
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
}

#[test]
fn empty_sets_give_no_matches() {
    let (a, _, _) = planted_pair(3, 10, 0, 0, 0.0, 1.0);
    assert!(match_coarse(&a, &[], DIM, &CoarseOptions::default())
        .unwrap()
        .is_empty());
    assert!(match_coarse(&[], &a, DIM, &CoarseOptions::default())
        .unwrap()
        .is_empty());
}

#[test]
fn bad_inputs_are_named() {
    let opts = CoarseOptions::default();
    let good = vec![0.5f32; 3 * DIM];
    assert_eq!(
        match_coarse(&good[..DIM + 1], &good, DIM, &opts),
        Err(CoarseError::RaggedDescriptors {
            set: DescriptorSet::A,
            len: DIM + 1,
            dim: DIM
        })
    );
    let mut bad = good.clone();
    bad[2 * DIM + 5] = f32::NAN;
    assert_eq!(
        match_coarse(&good, &bad, DIM, &opts),
        Err(CoarseError::NonFinite {
            set: DescriptorSet::B,
            row: 2
        })
    );
    assert_eq!(
        match_coarse(&good, &good, 0, &opts),
        Err(CoarseError::ZeroDimension)
    );
    let zero_tau = CoarseOptions {
        temperature: 0.0,
        ..opts.clone()
    };
    assert_eq!(
        match_coarse(&good, &good, DIM, &zero_tau),
        Err(CoarseError::BadTemperature(0.0))
    );
    let bad_theta = CoarseOptions {
        threshold: 1.5,
        ..opts.clone()
    };
    assert_eq!(
        match_coarse(&good, &good, DIM, &bad_theta),
        Err(CoarseError::BadThreshold(1.5))
    );
    let huge = vec![1.0e18f32; DIM];
    assert!(matches!(
        match_coarse(&huge, &huge, DIM, &CoarseOptions::raw_as_trained()),
        Err(CoarseError::SimilarityOverflow { .. })
    ));
}

#[test]
fn kernel_exponential_is_accurate() {
    let mut worst = 0.0f64;
    for k in 0..200_000 {
        let x = -87.0f32 * (k as f32 / 200_000.0);
        let want = f64::from(x).exp();
        worst = worst.max((f64::from(exp_nonpositive(x)) - want).abs() / want);
    }
    eprintln!("kernel exponential: worst relative error {worst:.2e}");
    assert!(worst < 5e-7, "worst relative error {worst:e}");
}

#[test]
fn one_pass_with_candidates_equals_the_two_pass_matcher() {
    // The second pass is the matcher's other path (θc below 1/MAX_CANDIDATES); the one
    // pass keeps ⌊1/θc⌋ + 1 candidates per line. Thresholds from the paper's 0.2 to
    // one that keeps MAX_CANDIDATES, sizes across tiles and blocks, weak and strong
    // signal, exact duplicates.
    // 0.2 as f32 lies just above 0.2: four entries at most reach it, five are kept.
    assert_eq!(candidates_per_line(0.2), Some(5));
    assert_eq!(candidates_per_line(0.25), Some(5));
    assert_eq!(
        candidates_per_line(1.0 / MAX_CANDIDATES as f32 + 1e-3),
        Some(MAX_CANDIDATES)
    );
    assert_eq!(candidates_per_line(0.05), None);
    assert_eq!(candidates_per_line(0.0), None);
    let mut compared = 0;
    for (seed, (n, m), planted, noise) in [
        (31u64, (1337usize, 611usize), 500usize, 0.3),
        (32, (TILE_ROWS + 1, 3 * TILE_COLS + 5), 250, 1.5),
        (33, (8_500, 200), 200, 0.6),
        (34, (2_000, 2_000), 1_000, 2.5),
    ] {
        let (mut a, b, _) = planted_pair(seed, n, m, planted, noise, 1.0);
        // A repeated row: ties between rows of different blocks.
        let row: Vec<f32> = a[..DIM].to_vec();
        a[(n - 1) * DIM..].copy_from_slice(&row);
        for threshold in [0.2f32, 0.5, 0.1, 0.07] {
            let opts = CoarseOptions {
                threshold,
                ..CoarseOptions::default()
            };
            assert!(candidates_per_line(threshold).is_some());
            let one = match_coarse(&a, &b, DIM, &opts).unwrap();
            let two = match_coarse_two_pass(&a, &b, DIM, &opts).unwrap();
            assert_eq!(one, two, "seed {seed}, θc {threshold}");
            compared += one.len();
        }
    }
    assert!(compared > 2_000, "{compared} matches compared");
}
