//! Binary morphology with OpenCV's border conventions: the 3x3-cross opening of stage 1 and the
//! k x k box dilation (anchor `k / 2`) of stage 6, both in time independent of the kernel size.

use crate::image::{any_set, BinaryImage};
use crate::parallel;

/// Opening by the 3x3 cross, equal to `cv2.morphologyEx(m, cv2.MORPH_OPEN, cross)`.
///
/// OpenCV's default border makes pixels outside the image foreground for the erosion (so the
/// image edge erodes nothing) and background for the dilation. Bands of rows run side by side,
/// each keeping the three eroded rows its current output row needs, so the eroded image is
/// never written out (a band erodes its two neighbouring rows too).
pub(crate) fn open_cross(image: &BinaryImage) -> BinaryImage {
    let (rows, stride) = (image.rows, image.stride);
    let mut out = image.scratch_like();
    let bands: Vec<_> = out.data[stride..(rows + 1) * stride]
        .chunks_mut(OPEN_BAND_ROWS * stride)
        .enumerate()
        .collect();
    parallel::map(bands, |(b, band)| {
        let first = b * OPEN_BAND_ROWS;
        // Eroded rows y - 1, y and y + 1 with a background cell at each end, rows outside the
        // image all background.
        let mut ring = [vec![0u8; stride], vec![0u8; stride], vec![0u8; stride]];
        let ones = vec![1u8; image.cols];
        if first > 0 {
            erode_row(image, first - 1, &ones, &mut ring[0]);
        }
        erode_row(image, first, &ones, &mut ring[1]);
        for (i, row) in band.chunks_mut(stride).enumerate() {
            let y = first + i;
            if y + 1 < rows {
                erode_row(image, y + 1, &ones, &mut ring[2]);
            } else {
                ring[2].fill(0);
            }
            let [up, mid, down] = &ring;
            for (x, o) in row[1..stride - 1].iter_mut().enumerate() {
                *o = mid[x + 1] | mid[x] | mid[x + 2] | up[x + 1] | down[x + 1];
            }
            ring.rotate_left(1);
        }
    });
    out
}

/// Rows per band of [`open_cross`].
const OPEN_BAND_ROWS: usize = 32;

/// Erosion of row `y` by the 3x3 cross, outside the image foreground, into `out[1..=cols]`.
fn erode_row(image: &BinaryImage, y: usize, ones: &[u8], out: &mut [u8]) {
    let (rows, cols) = (image.rows, image.cols);
    let up = if y == 0 { ones } else { image.row(y - 1) };
    let down = if y + 1 == rows {
        ones
    } else {
        image.row(y + 1)
    };
    let start = image.index(y, 0);
    // The row with its two (background) border cells.
    let mid = &image.data[start - 1..start + cols + 1];
    for x in 0..cols {
        out[x + 1] = mid[x + 1] & mid[x] & mid[x + 2] & up[x] & down[x];
    }
    // At the image's left and right edges the missing neighbour counts as foreground.
    let inside = |x: usize| mid[x + 1];
    out[1] = inside(0) & up[0] & down[0] & if cols > 1 { inside(1) } else { 1 };
    out[cols] = inside(cols - 1)
        & up[cols - 1]
        & down[cols - 1]
        & if cols > 1 { inside(cols - 2) } else { 1 };
}

/// Dilation by a `k x k` square anchored at `(k / 2, k / 2)`, equal to `cv2.dilate(m, np.ones((k, k)))`.
///
/// A foreground pixel at `(y, x)` marks rows `y - (k - 1 - k / 2) ..= y + k / 2` and the same
/// columns, clipped to the image. Separable: rows first, then a sliding count down the columns.
pub(crate) fn dilate_box(image: &BinaryImage, k: u32) -> BinaryImage {
    let (before, after) = box_reach(k);
    let (rows, cols, stride) = (image.rows, image.cols, image.stride);
    // Junctions are sparse: only their rows are dilated horizontally, each into its own slot,
    // and the output is the one full-size image written.
    let occupied: Vec<usize> = (0..rows).filter(|&y| any_set(image.row(y))).collect();
    let mut slot_of = vec![usize::MAX; rows];
    for (slot, &y) in occupied.iter().enumerate() {
        slot_of[y] = slot;
    }
    let mut horizontal = vec![0u8; occupied.len() * cols];
    let lines: Vec<_> = horizontal.chunks_mut(cols).zip(&occupied).collect();
    parallel::map(lines, |(line, &y)| {
        dilate_line(image.row(y), line, before, after)
    });
    let lines = Lines {
        horizontal: &horizontal,
        slot_of: &slot_of,
        cols,
        before,
        after,
    };
    // Output row y is the OR of horizontal rows y - after ..= y + before: a count per column
    // slides down each band of rows, started from the band's first window. A column's count is
    // at most the window's height, so the default box counts in bytes, 16 to a vector lane.
    let mut out = image.scratch_like();
    let bands = parallel::current_threads().min(rows);
    let band_rows = rows.div_ceil(bands);
    let items: Vec<(usize, &mut [u8])> = out.data[stride..(rows + 1) * stride]
        .chunks_mut(band_rows * stride)
        .enumerate()
        .map(|(b, chunk)| (b * band_rows, chunk))
        .collect();
    let bytes_suffice = (before + after + 1).min(rows) <= usize::from(u8::MAX);
    parallel::map(items, |(first, chunk)| {
        if bytes_suffice {
            lines.slide::<u8>(first, chunk, stride);
        } else {
            lines.slide::<u32>(first, chunk, stride);
        }
    });
    out
}

/// The horizontally dilated occupied rows of [`dilate_box`], and the box's vertical reach.
struct Lines<'a> {
    horizontal: &'a [u8],
    /// Each image row's slot in `horizontal`, `usize::MAX` for an empty row.
    slot_of: &'a [usize],
    cols: usize,
    before: usize,
    after: usize,
}

impl Lines<'_> {
    fn row(&self, y: usize) -> Option<&[u8]> {
        let slot = self.slot_of[y];
        (slot != usize::MAX).then(|| &self.horizontal[slot * self.cols..][..self.cols])
    }

    /// Writes output rows `first..` into `chunk` (padded rows of `stride`), counting in `C`.
    fn slide<C>(&self, first: usize, chunk: &mut [u8], stride: usize)
    where
        C: Copy + Default + PartialEq + From<u8> + std::ops::AddAssign + std::ops::SubAssign,
    {
        let (rows, cols, before, after) = (self.slot_of.len(), self.cols, self.before, self.after);
        let mut counts = vec![C::default(); cols];
        let mut busy_in_window = 0usize;
        // Two loops rather than a branch inside one, so that each vectorizes.
        let enter = |counts: &mut [C], row: &[u8]| {
            counts
                .iter_mut()
                .zip(row)
                .for_each(|(c, &v)| *c += C::from(v));
        };
        let leave = |counts: &mut [C], row: &[u8]| {
            counts
                .iter_mut()
                .zip(row)
                .for_each(|(c, &v)| *c -= C::from(v));
        };
        let window = first.saturating_sub(after)..(first + before + 1).min(rows);
        for row in window.filter_map(|r| self.row(r)) {
            enter(&mut counts, row);
            busy_in_window += 1;
        }
        // Only an occupied row entering or leaving the window changes the output row, so
        // between such events the row above is copied rather than recomputed.
        let mut changed = true;
        for i in 0..chunk.len() / stride {
            let y = first + i;
            let out = i * stride + 1..i * stride + 1 + cols;
            if busy_in_window == 0 {
                chunk[out].fill(0);
            } else if changed {
                for (o, &c) in chunk[out].iter_mut().zip(&counts) {
                    *o = u8::from(c != C::default());
                }
            } else {
                chunk.copy_within(out.start - stride..out.end - stride, out.start);
            }
            changed = false;
            let entering = y.checked_add(before + 1).filter(|&r| r < rows);
            if let Some(row) = entering.and_then(|r| self.row(r)) {
                enter(&mut counts, row);
                busy_in_window += 1;
                changed = true;
            }
            if let Some(row) = y.checked_sub(after).and_then(|r| self.row(r)) {
                leave(&mut counts, row);
                busy_in_window -= 1;
                changed = true;
            }
        }
    }
}

/// How far a `k x k` box with OpenCV's anchor reaches before and after its pixel.
fn box_reach(k: u32) -> (usize, usize) {
    let k = k as usize;
    (k - 1 - k / 2, k / 2)
}

/// 1-D dilation: each set `src[j]` sets `dst[j - before ..= j + after]`, clipped.
pub(crate) fn dilate_line(src: &[u8], dst: &mut [u8], before: usize, after: usize) {
    let n = dst.len();
    let mut filled = 0;
    for (j, _) in src.iter().enumerate().filter(|(_, &v)| v != 0) {
        let start = j.saturating_sub(before).max(filled);
        let end = j.saturating_add(after).saturating_add(1).min(n);
        if start < end {
            dst[start..end].fill(1);
            filled = end;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, render};

    #[test]
    fn opening_keeps_the_image_edge_and_removes_spurs() {
        // The bar touching the top edge survives (outside is foreground for the erosion);
        // the one-pixel line and the lone pixel do not.
        let img = parse(
            "
            ####....
            ####...#
            ####....
            ........
            .######.
            ........",
        );
        assert_eq!(
            render(&open_cross(&img)),
            "####....\n####....\n###.....\n........\n........\n........"
        );
    }

    #[test]
    fn opening_a_plus_keeps_it() {
        let plus = ".#.\n###\n.#.";
        assert_eq!(render(&open_cross(&parse(plus))), plus);
    }

    #[test]
    fn opening_in_bands_equals_the_definition() {
        // Threads meet in a pool: a deadlock fails the test instead of hanging it.
        crate::parallel::finishes_within(60, || {
            let mut next = crate::image::test_rng(21);
            for case in 0..12 {
                let (rows, cols) = (1 + next(120) as usize, 1 + next(40) as usize);
                let img = crate::image::random_image(&mut next, rows, cols, 7);
                // `all` (erosion) or any (dilation) of the cross around each pixel, with pixels
                // outside the image counted as `outside`.
                let cross_op = |im: &BinaryImage, outside: u8, all: bool| {
                    let at = |y: isize, x: isize| {
                        if y < 0 || x < 0 || y >= rows as isize || x >= cols as isize {
                            outside
                        } else {
                            im.row(y as usize)[x as usize]
                        }
                    };
                    let mut out = im.zeros_like();
                    for y in 0..rows {
                        for x in 0..cols {
                            let (yi, xi) = (y as isize, x as isize);
                            let mut set = [(0, 0), (0, -1), (0, 1), (-1, 0), (1, 0)]
                                .iter()
                                .map(|&(dy, dx)| at(yi + dy, xi + dx) == 1);
                            out.row_mut(y)[x] =
                                u8::from(if all { set.all(|v| v) } else { set.any(|v| v) });
                        }
                    }
                    out
                };
                // Outside the image: foreground for the erosion, background for the dilation.
                let expected = cross_op(&cross_op(&img, 1, true), 0, false);
                for threads in [1, 2, 3] {
                    let got = parallel::run(threads, || open_cross(&img));
                    assert_eq!(
                        got.data, expected.data,
                        "case {case} ({rows}x{cols}), {threads} threads"
                    );
                }
            }
        });
    }

    #[test]
    fn box_dilation_uses_opencv_anchor() {
        let img = parse(".....\n.....\n..#..\n.....\n.....");
        // k = 2: anchor 1, the box reaches 0 before and 1 after.
        assert_eq!(
            render(&dilate_box(&img, 2)),
            ".....\n.....\n..##.\n..##.\n....."
        );
        // k = 4: anchor 2, reaches 1 before and 2 after, clipped at the edge.
        assert_eq!(
            render(&dilate_box(&img, 4)),
            ".....\n.####\n.####\n.####\n.####"
        );
        assert_eq!(render(&dilate_box(&img, 1)), render(&img));
    }

    #[test]
    fn huge_boxes_cover_everything_in_linear_time() {
        let img = parse("....\n...#\n....");
        assert_eq!(
            render(&dilate_box(&img, i32::MAX as u32)),
            "####\n####\n####"
        );
    }

    #[test]
    fn box_dilation_in_bands_equals_the_definition() {
        // Threads meet in a pool: a deadlock fails the test instead of hanging it.
        crate::parallel::finishes_within(60, || {
            // Scattered pixels, dilated serially and in 2 and 3 bands, against marking each box.
            let (rows, cols) = (45, 23);
            let mut img = BinaryImage::zeros(rows, cols).unwrap();
            for (y, x) in [
                (0, 0),
                (7, 11),
                (8, 12),
                (20, 3),
                (31, 22),
                (44, 9),
                (44, 0),
            ] {
                let i = img.index(y, x);
                img.data[i] = 1;
            }
            for k in [1, 2, 5, 8, 31] {
                let (before, after) = box_reach(k);
                let mut expected = img.zeros_like();
                for y in 0..rows {
                    for x in 0..cols {
                        if img.row(y)[x] == 1 {
                            for yy in y.saturating_sub(before)..(y + after + 1).min(rows) {
                                let (lo, hi) =
                                    (x.saturating_sub(before), (x + after + 1).min(cols));
                                expected.row_mut(yy)[lo..hi].fill(1);
                            }
                        }
                    }
                }
                for threads in [1, 2, 3] {
                    let got = parallel::run(threads, || dilate_box(&img, k));
                    assert_eq!(render(&got), render(&expected), "k {k}, {threads} threads");
                }
            }
        });
    }

    #[test]
    fn tall_windows_count_past_a_byte() {
        // Threads meet in a pool: a deadlock fails the test instead of hanging it.
        crate::parallel::finishes_within(60, || {
            // 256 occupied rows inside one window: a byte count would wrap to 0.
            let (rows, cols) = (256, 3);
            let mut img = BinaryImage::zeros(rows, cols).unwrap();
            for y in 0..rows {
                img.row_mut(y)[0] = 1;
            }
            for threads in [1, 2] {
                let got = parallel::run(threads, || dilate_box(&img, 1001));
                assert_eq!(got.count(), (rows * cols) as u64, "{threads} threads");
                // A 3 x 3 box counts in bytes and reaches column 1.
                let near = parallel::run(threads, || dilate_box(&img, 3));
                assert_eq!(near.count(), (rows * 2) as u64, "{threads} threads");
            }
        });
    }

    #[test]
    fn line_dilation_merges_overlapping_spans() {
        let mut dst = [0u8; 10];
        dilate_line(&[0, 1, 0, 1, 0, 0, 0, 0, 0, 1], &mut dst, 1, 2);
        assert_eq!(dst, [1, 1, 1, 1, 1, 1, 0, 0, 1, 1]);
    }
}
