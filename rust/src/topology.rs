//! Structural analysis of a skeleton and its mask: junction response (stage 4) and the paper's
//! column-wise overlap count (stage 5).

use crate::image::{count_set, for_each_run, neighbourhood, neighbours, BinaryImage};
use crate::morphology::dilate_line;
use crate::parallel;

/// Skeleton pixels whose response `R = correlate(S, [[1,1,1],[1,10,1],[1,1,1]])` reaches `threshold`.
///
/// For thresholds of 9 or more only skeleton pixels qualify (their own weight is 10, the eight
/// neighbours together give at most 8); 13 means at least three skeleton neighbours.
pub(crate) fn junctions(skeleton: &BinaryImage, threshold: u32) -> BinaryImage {
    let mut out = skeleton.scratch_like();
    let (s, cols, data) = (skeleton.stride, skeleton.cols, &skeleton.data);
    parallel::for_each_row(&mut out.data, s, skeleton.rows, |y, row| {
        row.fill(0);
        let start = (y + 1) * s + 1;
        for_each_run(&data[start..start + cols], |a, b| {
            for (x, out) in row.iter_mut().enumerate().take(b).skip(a) {
                *out = u8::from(is_junction(data, start + x, s, threshold));
            }
        });
    });
    out
}

/// Whether skeleton pixel `p` (padded index) has a response `10 + its skeleton neighbours` of at
/// least `threshold`.
#[inline]
fn is_junction(data: &[u8], p: usize, stride: usize, threshold: u32) -> bool {
    10 + neighbourhood(data, p, stride).count_ones() >= threshold
}

/// [`junctions`] of `skeleton`, given `junction`, those of the same skeleton before the pixels
/// `removed` (padded indices) were deleted from it.
///
/// Deleting pixels only lowers responses, so the new junctions are old ones, and only the old
/// ones next to a deleted pixel can have dropped below the threshold: no image scan is needed.
pub(crate) fn junctions_after_removal(
    junction: &BinaryImage,
    skeleton: &BinaryImage,
    removed: &[u32],
    threshold: u32,
) -> BinaryImage {
    let mut out = junction.clone();
    let s = skeleton.stride;
    for &r in removed {
        out.data[r as usize] = 0;
    }
    for &r in removed {
        for q in neighbours(r as usize, s) {
            if out.data[q] != 0 {
                out.data[q] = u8::from(is_junction(&skeleton.data, q, s, threshold));
            }
        }
    }
    out
}

/// `N(x)`: the number of vertical runs of foreground in each column.
///
/// A run is counted in the row where it starts, so bands of rows count theirs side by side (a
/// band's first row looks at the row above it, in the band before).
pub(crate) fn column_runs(mask: &BinaryImage) -> Vec<i32> {
    let counts = parallel::map(parallel::row_bands(mask.rows), |band| {
        let mut runs = vec![0i32; mask.cols];
        for y in band {
            // Row -1 is the zero border.
            let above = &mask.data[mask.index(y, 0) - mask.stride..][..mask.cols];
            for ((n, &above), &here) in runs.iter_mut().zip(above).zip(mask.row(y)) {
                *n += i32::from(here & !above & 1);
            }
        }
        runs
    });
    let mut total = vec![0i32; mask.cols];
    for band in counts {
        for (t, n) in total.iter_mut().zip(band) {
            *t += n;
        }
    }
    total
}

/// The overlap columns (at least `min_runs` runs) and, as 0/1 per column, the columns within
/// `radius` of one: `(count, widened)`.
pub(crate) fn overlap_columns(runs: &[i32], min_runs: u32, radius: u32) -> (u64, Vec<u8>) {
    let overlap: Vec<u8> = runs
        .iter()
        .map(|&n| u8::from(n as i64 >= i64::from(min_runs)))
        .collect();
    let mut widened = vec![0; runs.len()];
    dilate_line(&overlap, &mut widened, radius as usize, radius as usize);
    (count_set(&overlap), widened)
}

/// Broadcasts a per-column 0/1 mask down every row.
pub(crate) fn fill_columns(like: &BinaryImage, columns: &[u8]) -> BinaryImage {
    if !columns.contains(&1) {
        return like.zeros_like();
    }
    let mut out = like.scratch_like();
    parallel::for_each_row(&mut out.data, like.stride, like.rows, |_, row| {
        row.copy_from_slice(columns)
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, render};

    #[test]
    fn a_fork_is_a_junction_and_a_line_is_not() {
        let skeleton = parse(
            "
            #...#
            .#.#.
            ..#..
            ..#..
            ..#..",
        );
        assert_eq!(
            render(&junctions(&skeleton, 13)),
            ".....\n.....\n..#..\n.....\n....."
        );
        // Threshold 12 also marks the pixels with exactly two neighbours.
        assert_eq!(
            render(&junctions(&skeleton, 12)),
            ".....\n.#.#.\n..#..\n..#..\n....."
        );
    }

    #[test]
    fn junctions_after_removal_are_the_junctions_of_what_is_left() {
        let before = parse(
            "
            #...#..#
            .#.#..#.
            ..###...
            ..#..#..
            .#....#.",
        );
        let after = parse(
            "
            ....#..#
            ...#..#.
            ..###...
            ..#..#..
            .#....#.",
        );
        let removed: Vec<u32> = (0..before.data.len())
            .filter(|&p| before.data[p] != after.data[p])
            .map(|p| p as u32)
            .collect();
        for threshold in [12, 13, 14] {
            let old = junctions(&before, threshold);
            assert_eq!(
                render(&junctions_after_removal(&old, &after, &removed, threshold)),
                render(&junctions(&after, threshold)),
                "threshold {threshold}"
            );
        }
    }

    #[test]
    fn column_runs_count_runs_from_the_top_edge() {
        let mask = parse("#..#\n#.#.\n..#.\n#..#");
        assert_eq!(column_runs(&mask), vec![2, 0, 1, 2]);
    }

    #[test]
    fn column_runs_across_bands_match_a_walk_down_each_column() {
        // Threads meet in a pool: a deadlock fails the test instead of hanging it.
        crate::parallel::finishes_within(60, || {
            let mut next = crate::image::test_rng(5);
            for threads in [1, 2, 3] {
                let (rows, cols) = (150 + next(100) as usize, 1 + next(40) as usize);
                let mut mask = BinaryImage::zeros(rows, cols).unwrap();
                for y in 0..rows {
                    for x in 0..cols {
                        // Long vertical runs, so that many cross the bands' edges.
                        let above = y > 0 && mask.row(y - 1)[x] == 1;
                        mask.row_mut(y)[x] =
                            u8::from(if above { next(10) < 9 } else { next(10) < 2 });
                    }
                }
                let walked: Vec<i32> = (0..cols)
                    .map(|x| {
                        (0..rows)
                            .filter(|&y| mask.row(y)[x] == 1 && (y == 0 || mask.row(y - 1)[x] == 0))
                            .count() as i32
                    })
                    .collect();
                assert_eq!(
                    parallel::run(threads, || column_runs(&mask)),
                    walked,
                    "{threads} threads"
                );
            }
        });
    }

    #[test]
    fn overlap_columns_widen_by_the_radius() {
        assert_eq!(
            overlap_columns(&[0, 0, 2, 0, 0, 0, 1, 3], 2, 1),
            (2, vec![0, 1, 1, 1, 0, 0, 1, 1])
        );
        assert_eq!(overlap_columns(&[0, 1, 0], 2, 5), (0, vec![0, 0, 0]));
    }
}
