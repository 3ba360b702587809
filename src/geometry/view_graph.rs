//! View-graph verification: the verified pairs that the rest of the view graph does
//! not confirm are found by three-view transfer, so that pairs verified on repeated
//! structure (a facade matched to a similar one, an object matched front to back)
//! never reach the mapper.
//!
//! A wrong pair satisfies an epipolar geometry of its own, so no two-view test finds
//! it; it is found around cycles (loop constraints, Zach, Klopschitz and Pollefeys,
//! CVPR 2010). The cycle test used here is on points, not on relative poses:
//! - **Triangles.** For a triangle of verified pairs `(i, j, k)`, a verified match
//!   `x_i ↔ x_j` of one edge is carried into the third image twice: from `x_j`
//!   through the pair `(j, k)` and from `x_i` through the pair `(i, k)`. A carry
//!   starts at the carrying pair's nearest match (within half the agreement radius,
//!   else the point is not seen by both images and the chain does not close) and
//!   moves its offset by the least-squares affine map of the nearest matches (at
//!   least [`MIN_AFFINE_NEIGHBOURS`] within [`ViewGraphOptions::neighbourhood`] of the
//!   diagonal, where a surface's image mapping is close to affine). The chain agrees
//!   when both carries land within [`ViewGraphOptions::agreement`] of the third
//!   image's diagonal. A wrong pair's carries land at unrelated places and agree by
//!   chance with probability about `π r² / (w h)`, 0.3 % at 2 % of the diagonal. A
//!   triangle is judged when [`ViewGraphOptions::min_chains`] chains close, and is
//!   consistent when at most [`ViewGraphOptions::max_disagreement`] of them disagree.
//! - **Correlated errors.** A consistent triangle does not prove its pairs right:
//!   two nearly identical views (consecutive street-level photos) make the same
//!   wrong match to a third image, so a right pair and two wrong ones agree. An
//!   inconsistent triangle whose other two pairs are right does prove the third
//!   wrong. So the pairs are not judged triangle by triangle but grown from trusted
//!   ones:
//!   1. The maximum spanning forest of the view graph by verified match count is
//!      trusted first (the seed of rotation averaging in 1DSfM and GLOMAP): a pair
//!      verified on the real overlap shares a whole surface, one verified on a repeat
//!      only the part that repeats.
//!   2. Strongest evidence first, a pair whose consistent triangles with two trusted
//!      pairs outnumber its inconsistent ones is trusted; when there is none, the
//!      consistent triangle of one trusted pair whose two other pairs nothing
//!      contradicts yet, the one whose weaker new pair has most matches, trusts both.
//!   3. A trusted pair that more triangles of trusted pairs contradict than confirm
//!      is dropped, until none is.
//!   Every pair not trusted at the end is dropped: no third image confirms what it
//!   matched. A right pair whose overlap no third image shares is the cost of that
//!   rule, which photogrammetric capture (every surface point in three images)
//!   makes rare.
//! - The test needs no intrinsics (only pixels), so a wrong focal length prior (EXIF
//!   missing, COLMAP's 1.2·max(w, h)) does not affect it, and planar pairs (one facade,
//!   whose relative pose is ambiguous) are tested like any other. A pair whose
//!   rotation or scale search was ambiguous is judged like any other: only the
//!   candidate the matcher kept is verified, and the view graph decides it.
//! - Pairs with fewer than [`ViewGraphOptions::min_inliers`] verified matches are left
//!   as they are (COLMAP's mapper ignores them, `--Mapper.min_num_matches 15`) and
//!   are no triangle's edge.
//! - With fewer than three images nothing can be confirmed, and nothing is checked.
//! - Every triangle is tested from each of its three edges (at most
//!   [`ViewGraphOptions::max_chains`] evenly spaced matches of each), so the verdict
//!   does not depend on the order of the images. Triangles are tested in parallel and
//!   the result is independent of the thread count.
//!
//! Measured in docs/decisions/190-view-graph-check.md: on Strecha it drops no pair
//! that the ground truth calls right; on the demo scene it keeps most right pairs but
//! also a third of the wrong ones, and the mapper's model is not yet right there.
use std::collections::{BTreeMap, BTreeSet, HashMap};

use rayon::prelude::*;

use crate::util::options::{require, InvalidOption};

/// At least this many neighbouring matches fit a local affine map (six unknowns per
/// coordinate pair; more than the three that determine it, so one wrong match does
/// not decide the carry alone).
pub const MIN_AFFINE_NEIGHBOURS: usize = 4;

/// The local affine map is fitted on at most this many nearest matches.
const MAX_AFFINE_NEIGHBOURS: usize = 8;

/// Options of the view-graph check (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewGraphOptions {
    /// Radius, as a fraction of the third image's diagonal, within which the two
    /// carries of a chain agree (0.02: chance agreement about 0.3 %).
    pub agreement: f64,
    /// Radius, as a fraction of the image diagonal, of the neighbourhood whose
    /// matches fit a local affine map (0.05: the scale at which a surface's image
    /// mapping is close to affine).
    pub neighbourhood: f64,
    /// A triangle is judged only when at least this many chains close (10: one
    /// disagreeing chain then is the 10 % allowed, so a single stray match does not
    /// make a right triangle inconsistent).
    pub min_chains: usize,
    /// A consistent triangle has at most this fraction of its closed chains
    /// disagreeing (0.1: nine in ten carried matches land where the third pair says;
    /// a wrong pair's land there by chance, 0.3 %, and a confusion that two pairs
    /// share only partly leaves more than one in ten astray).
    pub max_disagreement: f64,
    /// Matches of each edge carried per triangle, at most (evenly spaced).
    pub max_chains: usize,
    /// Pairs with fewer verified matches are neither checked nor used (15, COLMAP's
    /// `Mapper.min_num_matches`).
    pub min_inliers: usize,
}

impl Default for ViewGraphOptions {
    fn default() -> Self {
        ViewGraphOptions {
            agreement: 0.02,
            neighbourhood: 0.05,
            min_chains: 10,
            max_disagreement: 0.1,
            max_chains: 100,
            min_inliers: 15,
        }
    }
}

impl ViewGraphOptions {
    /// Checks every field's range.
    pub fn check(&self) -> Result<(), InvalidOption> {
        require(
            self.agreement > 0.0 && self.agreement < 1.0,
            "view_graph.agreement",
            self.agreement,
            "in (0, 1)",
        )?;
        require(
            self.neighbourhood > 0.0 && self.neighbourhood < 1.0,
            "view_graph.neighbourhood",
            self.neighbourhood,
            "in (0, 1)",
        )?;
        require(
            self.min_chains >= 1,
            "view_graph.min_chains",
            self.min_chains,
            "at least 1",
        )?;
        require(
            self.max_disagreement > 0.0 && self.max_disagreement < 1.0,
            "view_graph.max_disagreement",
            self.max_disagreement,
            "in (0, 1)",
        )?;
        require(
            self.max_chains >= 1,
            "view_graph.max_chains",
            self.max_chains,
            "at least 1",
        )
    }
}

/// The verified matches of one pair, as pixel coordinates in each image.
#[derive(Debug, Clone, PartialEq)]
pub struct PairPoints {
    pub image_id1: u32,
    pub image_id2: u32,
    pub points1: Vec<[f64; 2]>,
    pub points2: Vec<[f64; 2]>,
}

/// The verdict on one pair.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairVerdict {
    pub image_id1: u32,
    pub image_id2: u32,
    /// Triangles with this pair as an edge (third images with both pairs verified).
    pub triangles: usize,
    /// Of those, triangles where enough chains closed to judge.
    pub judged: usize,
    /// Of those, consistent ones.
    pub consistent: usize,
    /// The best triangle's agreeing and closed chains and its third image.
    pub best: Option<TriangleResult>,
    /// Triangles whose other two pairs are kept, consistent and inconsistent ones.
    pub confirming: usize,
    pub contradicting: usize,
    /// Whether the pair's verified geometry is kept.
    pub kept: bool,
}

/// Chains of one triangle.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TriangleResult {
    pub third_image_id: u32,
    pub closed: usize,
    pub agreeing: usize,
}

/// What the check found.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ViewGraphReport {
    /// Whether the check ran (it does not with fewer than three images).
    pub ran: bool,
    pub triangles: usize,
    pub judged_triangles: usize,
    pub consistent_triangles: usize,
    /// One per checked pair (pairs with at least `min_inliers` verified matches), in
    /// the input's order.
    pub pairs: Vec<PairVerdict>,
    /// Wall time of the check (seconds).
    pub seconds: f64,
    /// Every triangle `i < j < k` and its chains.
    #[serde(skip)]
    pub triangle_chains: Vec<([u32; 3], TriangleChains)>,
}

impl ViewGraphReport {
    /// The pairs the check drops.
    pub fn dropped(&self) -> impl Iterator<Item = &PairVerdict> {
        self.pairs.iter().filter(|p| !p.kept)
    }
}

/// A pair's matches indexed for local affine maps in both directions.
struct IndexedPair {
    /// Grids over the points of image 1 and of image 2.
    grids: [Grid; 2],
    points: [Vec<[f64; 2]>; 2],
    /// Per side: how far (pixels) a carried point may be from the nearest match.
    reach: [f64; 2],
}

/// A uniform grid over points, for neighbourhood queries.
struct Grid {
    cell: f64,
    cells: HashMap<(i64, i64), Vec<u32>>,
}

impl Grid {
    fn new(points: &[[f64; 2]], cell: f64) -> Self {
        let mut cells: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (k, p) in points.iter().enumerate() {
            cells.entry(Self::key(p, cell)).or_default().push(k as u32);
        }
        Grid { cell, cells }
    }

    fn key(p: &[f64; 2], cell: f64) -> (i64, i64) {
        ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64)
    }

    /// The indices of at most `n` points nearest `q` within the cell size, nearest
    /// first (ties by index).
    fn nearest(&self, points: &[[f64; 2]], q: &[f64; 2], n: usize) -> Vec<u32> {
        let (cx, cy) = Self::key(q, self.cell);
        let r2 = self.cell * self.cell;
        let mut found: Vec<(f64, u32)> = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                let Some(list) = self.cells.get(&(cx + dx, cy + dy)) else {
                    continue;
                };
                for &k in list {
                    let p = points[k as usize];
                    let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                    if d2 <= r2 {
                        found.push((d2, k));
                    }
                }
            }
        }
        found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        found.truncate(n);
        found.into_iter().map(|(_, k)| k).collect()
    }
}

impl IndexedPair {
    fn new(p: PairPoints, cells: [f64; 2], reach: [f64; 2]) -> Self {
        IndexedPair {
            grids: [
                Grid::new(&p.points1, cells[0]),
                Grid::new(&p.points2, cells[1]),
            ],
            points: [p.points1, p.points2],
            reach,
        }
    }

    /// Carries `q` of side `from` (0: image 1, 1: image 2) into the other image by
    /// the local affine map of the nearest matches; `None` where too few are near.
    fn carry(&self, from: usize, q: &[f64; 2]) -> Option<[f64; 2]> {
        let src = &self.points[from];
        let dst = &self.points[1 - from];
        let near = self.grids[from].nearest(src, q, MAX_AFFINE_NEIGHBOURS);
        if near.len() < MIN_AFFINE_NEIGHBOURS {
            return None;
        }
        // The nearest match carries the point, the local affine map only its offset
        // from that match: a point at a match lands on its partner exactly, however
        // the neighbourhood mixes surfaces.
        let n0 = near[0] as usize;
        // A point farther from every match of the pair is not seen by both of its
        // images (occluded, outside the overlap): no carry.
        if (q[0] - src[n0][0]).hypot(q[1] - src[n0][1]) > self.reach[from] {
            return None;
        }
        let jacobian =
            affine_jacobian(near.iter().map(|&k| (src[k as usize], dst[k as usize])), q)?;
        let (du, dv) = (q[0] - src[n0][0], q[1] - src[n0][1]);
        Some([
            dst[n0][0] + jacobian[0][0] * du + jacobian[0][1] * dv,
            dst[n0][1] + jacobian[1][0] * du + jacobian[1][1] * dv,
        ])
    }
}

/// The linear part (`[[∂x'/∂x, ∂x'/∂y], [∂y'/∂x, ∂y'/∂y]]`) of the least-squares
/// affine map of `pairs` (source → destination), with coordinates centred on `q`
/// for conditioning; `None` when the source points
/// are (nearly) collinear.
fn affine_jacobian(
    pairs: impl Iterator<Item = ([f64; 2], [f64; 2])>,
    q: &[f64; 2],
) -> Option<[[f64; 2]; 2]> {
    // Normal equations of [u v 1] · A = [x' y'], u = x − q.
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut b = nalgebra::Matrix3x2::<f64>::zeros();
    let mut spread = 0.0f64;
    for (s, d) in pairs {
        let row = nalgebra::Vector3::new(s[0] - q[0], s[1] - q[1], 1.0);
        m += row * row.transpose();
        b += row * nalgebra::RowVector2::new(d[0], d[1]);
        spread = spread.max(row.x.abs().max(row.y.abs()));
    }
    // Collinear or coincident neighbours leave the map undetermined: the smallest
    // eigenvalue of the centred scatter must not vanish against its largest.
    let scatter = m.fixed_view::<2, 2>(0, 0).into_owned()
        - nalgebra::Vector2::new(m[(0, 2)], m[(1, 2)])
            * nalgebra::RowVector2::new(m[(2, 0)], m[(2, 1)])
            / m[(2, 2)];
    let eig = scatter.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    if !(hi > 0.0) || lo < 1e-3 * hi || spread == 0.0 {
        return None;
    }
    let a = m.lu().solve(&b)?;
    // Row r of A multiplies coordinate r of the source; column c gives output c.
    Some([[a[(0, 0)], a[(1, 0)]], [a[(0, 1)], a[(1, 1)]]])
}

/// Evenly spaced indices, at most `n` of `len`.
fn spaced(len: usize, n: usize) -> impl Iterator<Item = usize> {
    let step = len.div_ceil(n.max(1)).max(1);
    (0..len).step_by(step)
}

/// Checks the view graph of `pairs` (see the module docs). `sizes` holds every
/// image's `[width, height]`.
pub fn check_view_graph(
    pairs: &[PairPoints],
    sizes: &BTreeMap<u32, [u32; 2]>,
    options: &ViewGraphOptions,
) -> Result<ViewGraphReport, InvalidOption> {
    options.check()?;
    let started = std::time::Instant::now();
    let diagonal = |id: u32| -> f64 {
        let s = sizes.get(&id).copied().unwrap_or([1, 1]);
        f64::from(s[0]).hypot(f64::from(s[1]))
    };
    let used: Vec<usize> = (0..pairs.len())
        .filter(|&k| pairs[k].points1.len() >= options.min_inliers)
        .collect();
    let images: BTreeSet<u32> = used
        .iter()
        .flat_map(|&k| [pairs[k].image_id1, pairs[k].image_id2])
        .collect();
    if images.len() < 3 {
        return Ok(ViewGraphReport {
            ran: false,
            triangles: 0,
            judged_triangles: 0,
            consistent_triangles: 0,
            pairs: Vec::new(),
            seconds: 0.0,
            triangle_chains: Vec::new(),
        });
    }
    let indexed: BTreeMap<(u32, u32), IndexedPair> = used
        .par_iter()
        .map(|&k| {
            let p = oriented(&pairs[k]);
            let (d1, d2) = (diagonal(p.image_id1), diagonal(p.image_id2));
            let cells = [options.neighbourhood * d1, options.neighbourhood * d2];
            // Half the agreement radius: the carry's own extrapolation stays within
            // the tolerance of the test.
            let reach = [0.5 * options.agreement * d1, 0.5 * options.agreement * d2];
            (
                (p.image_id1, p.image_id2),
                IndexedPair::new(p, cells, reach),
            )
        })
        .collect();
    let triangles = triangles_of(indexed.keys().copied());
    let results: Vec<TriangleChains> = triangles
        .par_iter()
        .map(|&t| test_triangle(&indexed, t, options, &diagonal))
        .collect();
    let mut report = verdicts(pairs, &used, (&triangles, &results), options);
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// `p` with `image_id1 < image_id2`.
fn oriented(p: &PairPoints) -> PairPoints {
    if p.image_id1 < p.image_id2 {
        p.clone()
    } else {
        PairPoints {
            image_id1: p.image_id2,
            image_id2: p.image_id1,
            points1: p.points2.clone(),
            points2: p.points1.clone(),
        }
    }
}

/// Every triangle `(i, j, k)`, `i < j < k`, whose three pairs are all in `edges`.
fn triangles_of(edges: impl Iterator<Item = (u32, u32)>) -> Vec<[u32; 3]> {
    let mut neighbours: BTreeMap<u32, BTreeSet<u32>> = BTreeMap::new();
    for (a, b) in edges {
        neighbours.entry(a).or_default().insert(b);
        neighbours.entry(b).or_default().insert(a);
    }
    let mut out = Vec::new();
    for (&i, ni) in &neighbours {
        for &j in ni.range(i + 1..) {
            for &k in neighbours[&j].range(j + 1..) {
                if ni.contains(&k) {
                    out.push([i, j, k]);
                }
            }
        }
    }
    out
}

/// Closed and agreeing chains of one triangle, summed over its three source edges.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TriangleChains {
    pub closed: usize,
    pub agreeing: usize,
}

/// The pair `(a, b)` of `indexed` and the side of image `a` in it.
fn edge(indexed: &BTreeMap<(u32, u32), IndexedPair>, a: u32, b: u32) -> (&IndexedPair, usize) {
    if a < b {
        (&indexed[&(a, b)], 0)
    } else {
        (&indexed[&(b, a)], 1)
    }
}

fn test_triangle(
    indexed: &BTreeMap<(u32, u32), IndexedPair>,
    [i, j, k]: [u32; 3],
    options: &ViewGraphOptions,
    diagonal: &dyn Fn(u32) -> f64,
) -> TriangleChains {
    let mut total = TriangleChains {
        closed: 0,
        agreeing: 0,
    };
    // Each edge (a, b) is carried into the third image c.
    for (a, b, c) in [(i, j, k), (j, k, i), (i, k, j)] {
        let (ab, side_a) = edge(indexed, a, b);
        let (bc, side_b) = edge(indexed, b, c);
        let (ac, side_a2) = edge(indexed, a, c);
        let radius = options.agreement * diagonal(c);
        let n = ab.points[0].len();
        for m in spaced(n, options.max_chains) {
            let (xa, xb) = (&ab.points[side_a][m], &ab.points[1 - side_a][m]);
            let (Some(via_b), Some(direct)) = (bc.carry(side_b, xb), ac.carry(side_a2, xa)) else {
                continue;
            };
            total.closed += 1;
            if (via_b[0] - direct[0]).hypot(via_b[1] - direct[1]) <= radius {
                total.agreeing += 1;
            }
        }
    }
    total
}

/// The state of a triangle's chains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TriangleState {
    /// Too few chains closed to judge.
    Unjudged,
    Consistent,
    Inconsistent,
}

fn state_of(r: &TriangleChains, options: &ViewGraphOptions) -> TriangleState {
    if r.closed < options.min_chains {
        TriangleState::Unjudged
    } else if (r.closed - r.agreeing) as f64 <= options.max_disagreement * r.closed as f64 {
        TriangleState::Consistent
    } else {
        TriangleState::Inconsistent
    }
}

/// Growth of the trusted pairs (see [`grow_trusted`]).
struct Growth<'a> {
    inliers: &'a [usize],
    /// Each triangle's edges (indices into `inliers`), their images, and state.
    triangles: &'a [([usize; 3], [u32; 3], TriangleState)],
    of_edge: Vec<Vec<usize>>,
    trusted: Vec<bool>,
    /// Per edge: consistent and inconsistent triangles whose other two edges are
    /// trusted.
    votes: Vec<(usize, usize)>,
}

impl Growth<'_> {
    fn add(&mut self, k: usize) {
        if self.trusted[k] {
            return;
        }
        self.trusted[k] = true;
        for &t in &self.of_edge[k] {
            let (e, _, state) = self.triangles[t];
            let others: Vec<usize> = e.iter().copied().filter(|&x| x != k).collect();
            for (a, b) in [(others[0], others[1]), (others[1], others[0])] {
                if self.trusted[a] && !self.trusted[b] {
                    match state {
                        TriangleState::Consistent => self.votes[b].0 += 1,
                        TriangleState::Inconsistent => self.votes[b].1 += 1,
                        TriangleState::Unjudged => {}
                    }
                }
            }
        }
    }

    /// The untrusted pair between trusted images with the most net support from
    /// triangles of two trusted pairs (more consistent than inconsistent ones).
    fn confirmed_pair(&self) -> Option<usize> {
        (0..self.inliers.len())
            .filter(|&k| !self.trusted[k] && self.votes[k].0 > self.votes[k].1)
            .max_by_key(|&k| {
                let (support, conflict) = self.votes[k];
                (support - conflict, self.inliers[k], std::cmp::Reverse(k))
            })
    }

    /// The consistent triangle of one trusted pair whose other two pairs no triangle
    /// of two trusted pairs contradicts yet, the one whose weaker new pair is
    /// strongest: the two pairs confirm each other through the trusted one.
    fn joining_triangle(&self) -> Option<usize> {
        (0..self.triangles.len())
            .filter(|&t| {
                let (e, _, state) = self.triangles[t];
                state == TriangleState::Consistent
                    && e.iter().filter(|&&k| self.trusted[k]).count() == 1
                    && e.iter().all(|&k| self.trusted[k] || self.votes[k].1 == 0)
            })
            .max_by_key(|&t| {
                let e = self.triangles[t].0;
                let new = e
                    .iter()
                    .filter(|&&k| !self.trusted[k])
                    .map(|&k| self.inliers[k]);
                (new.min(), std::cmp::Reverse(t))
            })
    }
}

/// The trusted pairs: first the maximum spanning forest of the view graph by
/// verified match count, then, strongest evidence first, every pair that triangles of
/// two trusted pairs confirm more often than they contradict; finally a trusted pair
/// that more such triangles contradict than confirm is dropped. `keys` are the
/// pairs' images, `inliers` their verified match counts, `triangles` their triangles
/// (edge indices, image ids, state).
fn grow_trusted(
    keys: &[(u32, u32)],
    inliers: &[usize],
    triangles: &[([usize; 3], [u32; 3], TriangleState)],
) -> (Vec<bool>, Vec<(usize, usize)>) {
    let mut of_edge: Vec<Vec<usize>> = vec![Vec::new(); inliers.len()];
    for (t, (e, _, _)) in triangles.iter().enumerate() {
        for &k in e {
            of_edge[k].push(t);
        }
    }
    let mut g = Growth {
        inliers,
        triangles,
        of_edge,
        trusted: vec![false; inliers.len()],
        votes: vec![(0, 0); inliers.len()],
    };
    for k in maximum_spanning_forest(keys, inliers) {
        g.add(k);
    }
    loop {
        if let Some(k) = g.confirmed_pair() {
            g.add(k);
        } else if let Some(t) = g.joining_triangle() {
            for k in triangles[t].0 {
                g.add(k);
            }
        } else {
            break;
        }
    }
    let mut trusted = g.trusted;
    loop {
        let votes = final_votes(&trusted, triangles);
        let contradicted: Vec<usize> = (0..trusted.len())
            .filter(|&k| trusted[k] && votes[k].1 > votes[k].0)
            .collect();
        if contradicted.is_empty() {
            return (trusted, votes);
        }
        for k in contradicted {
            trusted[k] = false;
        }
    }
}

/// Kruskal's maximum spanning forest of the pairs by verified match count (ties by
/// index): every image joins through its strongest chain of pairs.
fn maximum_spanning_forest(keys: &[(u32, u32)], inliers: &[usize]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..keys.len()).collect();
    order.sort_by_key(|&k| (std::cmp::Reverse(inliers[k]), k));
    let mut parent: BTreeMap<u32, u32> = BTreeMap::new();
    fn root(parent: &mut BTreeMap<u32, u32>, x: u32) -> u32 {
        let mut r = x;
        while let Some(&p) = parent.get(&r) {
            if p == r {
                break;
            }
            r = p;
        }
        parent.insert(x, r);
        r
    }
    let mut forest = Vec::new();
    for k in order {
        let (a, b) = keys[k];
        let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
        if ra != rb {
            parent.insert(ra, rb);
            parent.insert(rb, rb);
            forest.push(k);
        }
    }
    forest
}

/// Per pair: consistent and inconsistent triangles whose other two pairs are trusted.
fn final_votes(
    trusted: &[bool],
    triangles: &[([usize; 3], [u32; 3], TriangleState)],
) -> Vec<(usize, usize)> {
    let mut votes = vec![(0, 0); trusted.len()];
    for &(e, _, state) in triangles {
        for n in 0..3 {
            let (k, a, b) = (e[n], e[(n + 1) % 3], e[(n + 2) % 3]);
            if trusted[a] && trusted[b] {
                match state {
                    TriangleState::Consistent => votes[k].0 += 1,
                    TriangleState::Inconsistent => votes[k].1 += 1,
                    TriangleState::Unjudged => {}
                }
            }
        }
    }
    votes
}

/// Per-pair verdicts from the triangles' chains.
fn verdicts(
    pairs: &[PairPoints],
    used: &[usize],
    (triangles, results): (&[[u32; 3]], &[TriangleChains]),
    options: &ViewGraphOptions,
) -> ViewGraphReport {
    let mut per_edge: BTreeMap<(u32, u32), Vec<(u32, TriangleChains)>> = BTreeMap::new();
    let (mut judged, mut consistent) = (0, 0);
    let is_judged = |r: &TriangleChains| r.closed >= options.min_chains;
    let is_consistent = |r: &TriangleChains| {
        is_judged(r) && (r.closed - r.agreeing) as f64 <= options.max_disagreement * r.closed as f64
    };
    for (&[i, j, k], r) in triangles.iter().zip(results) {
        judged += usize::from(is_judged(r));
        consistent += usize::from(is_consistent(r));
        for (a, b, c) in [(i, j, k), (j, k, i), (i, k, j)] {
            per_edge.entry((a, b)).or_default().push((c, *r));
        }
    }
    let keys: Vec<(u32, u32)> = used
        .iter()
        .map(|&k| {
            let p = &pairs[k];
            (p.image_id1.min(p.image_id2), p.image_id1.max(p.image_id2))
        })
        .collect();
    let index: BTreeMap<(u32, u32), usize> =
        keys.iter().enumerate().map(|(n, &k)| (k, n)).collect();
    let inliers: Vec<usize> = used.iter().map(|&k| pairs[k].points1.len()).collect();
    let states: Vec<([usize; 3], [u32; 3], TriangleState)> = triangles
        .iter()
        .zip(results)
        .map(|(&[i, j, k], r)| {
            (
                [index[&(i, j)], index[&(j, k)], index[&(i, k)]],
                [i, j, k],
                state_of(r, options),
            )
        })
        .collect();
    let (trusted, votes) = grow_trusted(&keys, &inliers, &states);
    let verdict_of = |p: &PairPoints| -> PairVerdict {
        let key = (p.image_id1.min(p.image_id2), p.image_id1.max(p.image_id2));
        let list = per_edge.get(&key).map(Vec::as_slice).unwrap_or(&[]);
        let best = list
            .iter()
            .max_by(|x, y| {
                let fx = x.1.agreeing as f64 / x.1.closed.max(1) as f64;
                let fy = y.1.agreeing as f64 / y.1.closed.max(1) as f64;
                (is_judged(&x.1), fx, x.1.closed)
                    .partial_cmp(&(is_judged(&y.1), fy, y.1.closed))
                    .unwrap_or(std::cmp::Ordering::Equal)
                    .then(y.0.cmp(&x.0))
            })
            .map(|&(c, r)| TriangleResult {
                third_image_id: c,
                closed: r.closed,
                agreeing: r.agreeing,
            });
        let n_consistent = list.iter().filter(|(_, r)| is_consistent(r)).count();
        PairVerdict {
            image_id1: p.image_id1,
            image_id2: p.image_id2,
            triangles: list.len(),
            judged: list.iter().filter(|(_, r)| is_judged(r)).count(),
            consistent: n_consistent,
            best,
            confirming: votes[index[&key]].0,
            contradicting: votes[index[&key]].1,
            kept: trusted[index[&key]],
        }
    };
    ViewGraphReport {
        ran: true,
        triangles: triangles.len(),
        judged_triangles: judged,
        consistent_triangles: consistent,
        pairs: used.iter().map(|&k| verdict_of(&pairs[k])).collect(),
        seconds: 0.0,
        triangle_chains: triangles
            .iter()
            .copied()
            .zip(results.iter().copied())
            .collect(),
    }
}
