//! Grid quantization gq(N) and the per-pair baseline on coordinates worked out by
//! hand (COLMAP pixels: a point in cell (cx, cy) of an N-px grid moves to
//! ((cx + 0.5)·N, (cy + 0.5)·N), clamped to the image).
use tiepoint::tracks::quantize::{grid_cell, grid_cell_centre};
use tiepoint::tracks::{apply, grid, per_pair, PairMatches, TrackStrategy};

fn pair(id1: u32, id2: u32, m: &[([f32; 2], [f32; 2], f32)]) -> PairMatches {
    PairMatches {
        image_id1: id1,
        image_id2: id2,
        size1: [10, 10],
        size2: [10, 10],
        points1: m.iter().map(|x| x.0).collect(),
        points2: m.iter().map(|x| x.1).collect(),
        confidence: m.iter().map(|x| x.2).collect(),
    }
}

#[test]
fn grid_cells_and_centres_by_hand() {
    let size = [10, 10];
    // gq(1): the centre of the pixel the point is in.
    assert_eq!(grid_cell([3.7, 4.2], 1, size), [3, 4]);
    assert_eq!(grid_cell_centre([3, 4], 1, size), [3.5, 4.5]);
    assert_eq!(
        grid_cell_centre(grid_cell([0.0, 0.999], 1, size), 1, size),
        [0.5, 0.5]
    );
    // The right/bottom border belongs to the last cell.
    assert_eq!(grid_cell([10.0, 10.0], 1, size), [9, 9]);
    // gq(4) on a 10 px image: cells [0,4), [4,8), [8,10]; the last centre 10 is clamped
    // from (2 + 0.5)·4 = 10 (exactly the border here).
    assert_eq!(grid_cell([5.3, 2.0], 4, size), [1, 0]);
    assert_eq!(grid_cell_centre([1, 0], 4, size), [6.0, 2.0]);
    assert_eq!(
        grid_cell_centre(grid_cell([9.9, 8.0], 4, size), 4, size),
        [10.0, 10.0]
    );
    // gq(3) on 10 px: cells [0,3) [3,6) [6,9) [9,10]; the last centre (3.5·3 = 10.5) is
    // clamped to 10.
    assert_eq!(
        grid_cell_centre(grid_cell([9.5, 1.0], 3, size), 3, size),
        [10.0, 1.5]
    );
}

/// gq(4): image 2's points (5.3, 2.0) from pair (1,2) and (7.9, 0.1) from pair (2,3)
/// fall in one cell and become one keypoint (6, 2): a track 1-2-3. In pair (1,2) two
/// matches land on the same two cells: the more confident one is kept.
#[test]
fn grid_merges_across_pairs_and_stays_one_to_one() {
    let pairs = vec![
        pair(
            1,
            2,
            &[
                ([1.0, 1.0], [5.3, 2.0], 0.9),
                ([1.5, 1.5], [5.0, 3.0], 0.95),
            ],
        ),
        pair(2, 3, &[([7.9, 0.1], [9.0, 9.0], 0.5)]),
    ];
    let out = grid(&pairs, 4).unwrap();
    assert_eq!(out.keypoints[&1], vec![[2.0, 2.0]]);
    assert_eq!(out.keypoints[&2], vec![[6.0, 2.0]]);
    assert_eq!(out.keypoints[&3], vec![[10.0, 10.0]]);
    assert_eq!(out.pairs[0].matches, vec![[0, 0]]);
    assert_eq!(out.pairs[0].confidence, vec![0.95]);
    assert_eq!(out.pairs[1].matches, vec![[0, 0]]);
    assert_eq!(apply(TrackStrategy::Grid(4), &pairs).unwrap(), out);
    assert!(grid(&pairs, 0).is_err());
}

/// `none`: keypoints per pair, never shared between pairs even when equal; within a
/// pair bit-identical points are one keypoint, and one-to-one holds.
#[test]
fn per_pair_keeps_pairs_apart() {
    let pairs = vec![
        pair(
            1,
            2,
            &[
                ([1.0, 1.0], [5.0, 5.0], 0.9),
                ([1.0, 1.0], [6.0, 6.0], 0.8), // same point of image 1: dropped
                ([2.0, 2.0], [7.0, 7.0], 0.3),
            ],
        ),
        pair(2, 3, &[([5.0, 5.0], [3.0, 3.0], 0.7)]),
    ];
    let out = per_pair(&pairs).unwrap();
    assert_eq!(out.keypoints[&1], vec![[1.0, 1.0], [2.0, 2.0]]);
    // Pair (1,2)'s three points of image 2, then pair (2,3)'s (5, 5) again.
    assert_eq!(
        out.keypoints[&2],
        vec![[5.0, 5.0], [6.0, 6.0], [7.0, 7.0], [5.0, 5.0]]
    );
    assert_eq!(out.pairs[0].matches, vec![[0, 0], [1, 2]]);
    assert_eq!(out.pairs[1].matches, vec![[3, 0]]);
}
