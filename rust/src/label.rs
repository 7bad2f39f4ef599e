//! 8-connected component labelling on runs of foreground pixels (union–find over row runs).
//!
//! Branch masks and skeletons are long thin shapes: a row holds few runs, so labelling runs
//! instead of pixels makes the union–find small and the painting a handful of `fill` calls.

use std::ops::Range;

use crate::image::{for_each_run, BinaryImage};
use crate::parallel;

/// A horizontal run of foreground pixels `start..end` in one row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Run {
    pub row: u32,
    pub start: u32,
    pub end: u32,
}

/// The 8-connected components of an image: each run carries a label `0..count`.
pub(crate) struct Components {
    pub runs: Vec<Run>,
    pub labels: Vec<u32>,
    pub sizes: Vec<u64>,
}

impl Components {
    pub fn count(&self) -> usize {
        self.sizes.len()
    }

    /// The image of the components whose label `keep` accepts.
    ///
    /// Bands of rows are painted side by side: the runs are in raster order, so each band's
    /// runs are one slice of them.
    pub fn paint(&self, like: &BinaryImage, keep: impl Fn(usize) -> bool + Sync) -> BinaryImage {
        let mut out = like.scratch_like();
        let (rows, stride) = (like.rows, like.stride);
        let bands: Vec<_> = out.data[stride..(rows + 1) * stride]
            .chunks_mut(parallel::BAND_ROWS * stride)
            .enumerate()
            .collect();
        parallel::map(bands, |(b, band)| {
            let first = (b * parallel::BAND_ROWS) as u32;
            band.fill(0);
            let from = self.runs.partition_point(|r| r.row < first);
            let to = self
                .runs
                .partition_point(|r| r.row < first + parallel::BAND_ROWS as u32);
            for (run, &label) in self.runs[from..to].iter().zip(&self.labels[from..to]) {
                if keep(label as usize) {
                    let row = (run.row - first) as usize * stride + 1;
                    band[row + run.start as usize..row + run.end as usize].fill(1);
                }
            }
        });
        out
    }
}

/// Labels the 8-connected components of `image`, numbered in raster order of their first pixel.
pub(crate) fn label8(image: &BinaryImage) -> Components {
    label8_rows(image, None)
}

/// [`label8`] of `image AND NOT exclude`, without building that image.
pub(crate) fn label8_excluding(image: &BinaryImage, exclude: &BinaryImage) -> Components {
    label8_rows(image, Some(exclude))
}

fn label8_rows(image: &BinaryImage, exclude: Option<&BinaryImage>) -> Components {
    // Bands of rows find their runs and join those of their own adjacent rows side by side;
    // then the bands' boundary rows are joined, and every run gets its label, in raster order.
    let found = parallel::map(parallel::row_bands(image.rows), |rows| {
        band_runs(image, exclude, rows)
    });
    let mut runs = Vec::with_capacity(found.iter().map(|b| b.runs.len()).sum());
    let mut parent = Vec::with_capacity(runs.capacity());
    let mut previous_last_row = 0..0;
    for band in found {
        let offset = runs.len();
        let global = |r: Range<usize>| r.start + offset..r.end + offset;
        runs.extend(band.runs);
        parent.extend(band.parent.iter().map(|&p| p + offset as u32));
        join_rows(
            &runs,
            &mut parent,
            previous_last_row,
            global(band.first_row),
        );
        previous_last_row = global(band.last_row);
    }
    let mut labels = vec![0u32; runs.len()];
    let mut label_of_root = vec![u32::MAX; runs.len()];
    let mut sizes = Vec::new();
    for i in 0..runs.len() {
        let root = find(&mut parent, i as u32) as usize;
        if label_of_root[root] == u32::MAX {
            label_of_root[root] = sizes.len() as u32;
            sizes.push(0);
        }
        let label = label_of_root[root];
        labels[i] = label;
        sizes[label as usize] += u64::from(runs[i].end - runs[i].start);
    }
    Components {
        runs,
        labels,
        sizes,
    }
}

/// The runs of some rows, joined where adjacent rows touch; indices are local to the band.
struct BandRuns {
    runs: Vec<Run>,
    parent: Vec<u32>,
    /// The runs of the band's first and last rows.
    first_row: Range<usize>,
    last_row: Range<usize>,
}

fn band_runs(image: &BinaryImage, exclude: Option<&BinaryImage>, rows: Range<usize>) -> BandRuns {
    let mut runs = Vec::new();
    let mut parent: Vec<u32> = Vec::new();
    let (mut previous, mut first_row) = (0..0, None);
    let mut masked = vec![0u8; if exclude.is_some() { image.cols } else { 0 }];
    for y in rows {
        let first = runs.len();
        let row = match exclude {
            None => image.row(y),
            Some(exclude) => {
                for ((m, &a), &b) in masked.iter_mut().zip(image.row(y)).zip(exclude.row(y)) {
                    *m = a & !b & 1;
                }
                &masked
            }
        };
        for_each_run(row, |start, end| {
            parent.push(runs.len() as u32);
            runs.push(Run {
                row: y as u32,
                start: start as u32,
                end: end as u32,
            });
        });
        let current = first..runs.len();
        join_rows(&runs, &mut parent, previous, current.clone());
        first_row.get_or_insert(current.clone());
        previous = current;
    }
    BandRuns {
        runs,
        parent,
        first_row: first_row.unwrap_or(0..0),
        last_row: previous,
    }
}

/// Joins the runs `current` of one row with the runs `previous` of the row above: runs in
/// adjacent rows touch (8-connectivity) when their spans, widened by one, overlap.
fn join_rows(runs: &[Run], parent: &mut [u32], previous: Range<usize>, current: Range<usize>) {
    let (mut i, mut j) = (previous.start, current.start);
    while i < previous.end && j < current.end {
        let (a, b) = (runs[i], runs[j]);
        if a.start <= b.end && b.start <= a.end {
            union(parent, i as u32, j as u32);
        }
        if a.end < b.end {
            i += 1;
        } else {
            j += 1;
        }
    }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let grandparent = parent[parent[i as usize] as usize];
        parent[i as usize] = grandparent;
        i = grandparent;
    }
    i
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// `image` without its components of at most `max_removed` pixels, which are cleared in place
/// (there are few of them, if any).
pub(crate) fn remove_small_components(mut image: BinaryImage, max_removed: u32) -> BinaryImage {
    let components = label8(&image);
    for (run, &label) in components.runs.iter().zip(&components.labels) {
        if components.sizes[label as usize] <= u64::from(max_removed) {
            image.row_mut(run.row as usize)[run.start as usize..run.end as usize].fill(0);
        }
    }
    image
}

/// `image` with its holes of at most `max_filled` pixels filled in place: a hole is an
/// 8-connected component of the background with no pixel on the image's edge (pixels outside
/// the image are background, so a component on the edge is open).
pub(crate) fn fill_small_holes(mut image: BinaryImage, max_filled: u32) -> BinaryImage {
    if max_filled == 0 {
        return image;
    }
    let (rows, cols) = (image.rows, image.cols);
    let mut background = image.scratch_like();
    for y in 0..rows {
        for (b, &v) in background.row_mut(y).iter_mut().zip(image.row(y)) {
            *b = u8::from(v == 0);
        }
    }
    let holes = label8(&background);
    let mut open = vec![false; holes.count()];
    for (run, &label) in holes.runs.iter().zip(&holes.labels) {
        let edge = run.row == 0 || run.row as usize == rows - 1;
        if edge || run.start == 0 || run.end as usize == cols {
            open[label as usize] = true;
        }
    }
    for (run, &label) in holes.runs.iter().zip(&holes.labels) {
        let label = label as usize;
        if !open[label] && holes.sizes[label] <= u64::from(max_filled) {
            image.row_mut(run.row as usize)[run.start as usize..run.end as usize].fill(1);
        }
    }
    image
}

/// The components of `components` (of an image like `like`) with more than `max_removed` pixels.
pub(crate) fn keep_large(
    components: Components,
    like: &BinaryImage,
    max_removed: u32,
) -> BinaryImage {
    components.paint(like, |l| components.sizes[l] > u64::from(max_removed))
}

/// The components of `components` (of an image like `like`) that contain at least one
/// foreground pixel of `seeds`.
pub(crate) fn components_touching(
    components: Components,
    like: &BinaryImage,
    seeds: &BinaryImage,
) -> BinaryImage {
    let mut touched = vec![false; components.count()];
    for (run, &label) in components.runs.iter().zip(&components.labels) {
        let seeded = &seeds.row(run.row as usize)[run.start as usize..run.end as usize];
        if seeded.contains(&1) {
            touched[label as usize] = true;
        }
    }
    components.paint(like, |l| touched[l])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, render};

    #[test]
    fn small_closed_holes_are_filled() {
        // A 1-pixel hole, a 4-pixel hole, a hole joined to another diagonally (one background
        // component of 2), and a notch open to the edge.
        let img = parse(
            "
            ##########
            #.####..##
            ######..##
            ##.#######
            ###.######
            #########.",
        );
        assert_eq!(
            render(&fill_small_holes(img.clone(), 2)),
            "##########\n######..##\n######..##\n##########\n##########\n#########."
        );
        assert_eq!(
            render(&fill_small_holes(img.clone(), 4)),
            "##########\n".repeat(5) + "#########."
        );
        assert_eq!(fill_small_holes(img.clone(), 0), img);
        assert_eq!(
            render(&fill_small_holes(img.clone(), 1))
                .matches('.')
                .count(),
            7
        );
    }

    #[test]
    fn diagonal_neighbours_are_connected() {
        let img = parse(
            "
            #...#
            .#.#.
            ..#..
            .....
            ##..#",
        );
        let c = label8(&img);
        assert_eq!(c.count(), 3);
        assert_eq!(c.sizes, vec![5, 2, 1]);
    }

    #[test]
    fn u_shape_merges_late() {
        let img = parse("#...#\n#...#\n#####");
        let c = label8(&img);
        assert_eq!(c.count(), 1);
        assert_eq!(c.sizes, vec![9]);
    }

    #[test]
    fn small_components_go_at_or_below_the_threshold() {
        let img = parse("##...\n##..#\n.....\n###..");
        assert_eq!(
            render(&remove_small_components(img.clone(), 3)),
            "##...\n##...\n.....\n....."
        );
        assert_eq!(
            render(&remove_small_components(img.clone(), 0)),
            render(&img)
        );
    }

    #[test]
    fn excluding_labels_the_difference() {
        let img = parse("###.#\n#...#\n#####");
        let cut = parse("..#..\n.....\n..#..");
        let direct = label8(&img.and_not(&cut));
        let fused = label8_excluding(&img, &cut);
        assert_eq!(direct.count(), 2);
        assert_eq!(fused.runs, direct.runs);
        assert_eq!(fused.labels, direct.labels);
        assert_eq!(fused.sizes, direct.sizes);
    }

    #[test]
    fn excluding_equals_labelling_the_difference_on_random_images() {
        let mut next = crate::image::test_rng(99);
        for case in 0..30 {
            let (rows, cols) = (1 + next(150) as usize, 1 + next(90) as usize);
            let (density, cut) = (next(10), next(10));
            let mut img = BinaryImage::zeros(rows, cols).unwrap();
            let mut ex = BinaryImage::zeros(rows, cols).unwrap();
            for y in 0..rows {
                for x in 0..cols {
                    img.row_mut(y)[x] = u8::from(next(10) < density);
                    ex.row_mut(y)[x] = u8::from(next(10) < cut);
                }
            }
            let direct = label8(&img.and_not(&ex));
            let fused = label8_excluding(&img, &ex);
            assert_eq!(fused.runs, direct.runs, "case {case}");
            assert_eq!(fused.labels, direct.labels, "case {case}");
            assert_eq!(fused.sizes, direct.sizes, "case {case}");
        }
    }

    #[test]
    fn painting_in_bands_matches_painting_run_by_run() {
        // Threads meet in a pool: a deadlock fails the test instead of hanging it.
        crate::parallel::finishes_within(60, || {
            let mut next = crate::image::test_rng(12);
            for threads in [1, 2, 3] {
                let (rows, cols) = (100 + next(200) as usize, 1 + next(60) as usize);
                let img = crate::image::random_image(&mut next, rows, cols, 4);
                let c = label8(&img);
                let keep = |l: usize| l % 3 != 1;
                let mut expected = img.zeros_like();
                for (run, &label) in c.runs.iter().zip(&c.labels) {
                    if keep(label as usize) {
                        expected.row_mut(run.row as usize)[run.start as usize..run.end as usize]
                            .fill(1);
                    }
                }
                let painted = crate::parallel::run(threads, || c.paint(&img, keep));
                assert_eq!(painted.data, expected.data, "{threads} threads");
                let all = crate::parallel::run(threads, || c.paint(&img, |_| true));
                assert_eq!(all.data, img.data, "{threads} threads");
            }
        });
    }

    #[test]
    fn seeded_components_survive() {
        let img = parse("##..#\n....#\n##...");
        let seeds = parse(".....\n....#\n.#...");
        assert_eq!(
            render(&components_touching(label8(&img), &img, &seeds)),
            "....#\n....#\n##..."
        );
    }
}
