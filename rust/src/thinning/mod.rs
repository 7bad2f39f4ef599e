//! Two-sub-iteration parallel thinning: Zhang–Suen (scikit-image's variant) and Guo–Hall.
//!
//! Both algorithms are *synchronous*: in each sub-iteration every pixel is judged on the image as
//! it stood when the sub-iteration began, and the deletions are applied together. The result is
//! therefore a pure function of the input, whatever the order of evaluation or the thread count.
//!
//! Two consequences make this fast:
//! - Only the pixels whose 3x3 neighbourhood changed since they were last judged in a given
//!   sub-iteration need judging again (a pixel's verdict depends on nothing else). Each pixel
//!   carries two "stale" flags, one per sub-iteration, and an active list holds the pixels with a
//!   flag set: the work is proportional to the boundary pixels swept, not to iterations x area.
//! - The rows are split into bands, each owning its rows' pixels, flags and active list; a
//!   sub-iteration is one parallel judging phase (reading the shared image) and one parallel
//!   phase that applies each band's deletions and wakes their neighbours in its own rows.

pub mod lut;

use std::ops::Range;

use ndarray::{Array2, ArrayView2};

use crate::error::{Error, Result};
use crate::image::{neighbourhood, BinaryImage};
use crate::parallel;

/// Skeleton of a binary image, bit-identical to `skimage.morphology.skeletonize` (2-D, "zhang").
///
/// Non-zero bytes are foreground; pixels outside the image are background.
///
/// # Examples
/// ```
/// // A 3 x 7 bar thins to a line (scikit-image 0.26 gives the same pixels).
/// let bar = ndarray::Array2::from_shape_fn((5, 9), |(y, x)| u8::from((1..4).contains(&y) && (1..8).contains(&x)));
/// let skeleton = branchfilter::skeletonize(bar.view()).unwrap();
/// let pixels: Vec<(usize, usize)> = skeleton.indexed_iter().filter(|(_, &v)| v).map(|(i, _)| i).collect();
/// assert_eq!(pixels, [(1, 6), (2, 1), (2, 2), (2, 3), (2, 4), (2, 5)]);
/// ```
pub fn skeletonize(image: ArrayView2<'_, u8>) -> Result<Array2<bool>> {
    thin_with(image, Method::Zhang, None)
}

/// Guo–Hall thinning, bit-identical to `skimage.morphology.thin`.
///
/// `max_num_iter` bounds the number of full iterations (both sub-iterations); `None` runs to
/// convergence. Zero is an error rather than scikit-image's "unlimited".
pub fn thin(image: ArrayView2<'_, u8>, max_num_iter: Option<u32>) -> Result<Array2<bool>> {
    thin_with(image, Method::GuoHall, max_num_iter)
}

/// Which thinning: the deletion table and what happens at the image border.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// scikit-image's `skeletonize` (its variant of Zhang–Suen); outside the image is background.
    Zhang,
    /// scikit-image's `thin` (Guo–Hall); outside the image is background.
    GuoHall,
    /// `cv2.ximgproc.thinning(THINNING_ZHANGSUEN)`: the 1984 conditions, border pixels never change.
    OpenCvZhangSuen,
    /// `cv2.ximgproc.thinning(THINNING_GUOHALL)`: border pixels never change.
    OpenCvGuoHall,
}

impl Method {
    fn table(self) -> &'static [u8; 256] {
        match self {
            Method::Zhang => &lut::ZHANG,
            Method::GuoHall => &lut::GUO_HALL,
            Method::OpenCvZhangSuen => &lut::ZHANG_SUEN_1984,
            Method::OpenCvGuoHall => &lut::OPENCV_GUO_HALL,
        }
    }

    /// OpenCV only thins pixels off the image border, whose neighbourhoods it can read.
    fn frozen_border(self) -> bool {
        matches!(self, Method::OpenCvZhangSuen | Method::OpenCvGuoHall)
    }
}

/// Thins with any [`Method`], up to `max_num_iter` full iterations (`None`: until nothing changes).
pub fn thin_with(
    image: ArrayView2<'_, u8>,
    method: Method,
    max_num_iter: Option<u32>,
) -> Result<Array2<bool>> {
    if max_num_iter == Some(0) {
        return Err(Error::InvalidParameter {
            name: "max_num_iter",
            value: 0,
            allowed: "None or an integer >= 1",
        });
    }
    let mut image = BinaryImage::from_view(image)?;
    thin_in_place(&mut image, method, max_num_iter);
    Ok(image.to_array())
}

/// One stale flag per sub-iteration.
const STALE: [u8; 2] = [1, 2];

/// Bands of fewer rows than this cost more in scheduling than they save.
const MIN_BAND_ROWS: usize = 16;

/// Below this many active pixels a sub-iteration runs serially: late sub-iterations touch a few
/// pixels each, and waking the pool would cost more than the work.
const MIN_PARALLEL_ACTIVE: usize = 4096;

/// A pixel deleted in the current sub-iteration, with its neighbourhood code at the time.
type Deletion = (u32, u8);

/// Thins `image` in place with `method`, up to `max_iter` full iterations.
pub(crate) fn thin_in_place(image: &mut BinaryImage, method: Method, max_iter: Option<u32>) {
    let table = method.table();
    debug_assert_eq!(table[255], 0, "interior pixels must never be deletable");
    let (stride, rows, cols) = (image.stride, image.rows, image.cols);
    // Pixels that may ever be deleted (all but the border for OpenCV's methods).
    let frozen = method.frozen_border();
    let movable = move |p: usize| {
        !frozen || {
            let (r, c) = (p / stride, p % stride);
            r > 1 && r < rows && c > 1 && c < cols
        }
    };
    let threads = parallel::current_threads();
    let parts = if threads == 1 {
        1
    } else {
        (threads * 8).min(image.rows / MIN_BAND_ROWS)
    };
    let ranges = parallel::bands(image.rows, parts);
    let mut flags = vec![0u8; image.data.len()];
    let mut active: Vec<Vec<u32>> = vec![Vec::new(); ranges.len()];
    let mut deleted: Vec<Vec<Deletion>> = vec![Vec::new(); ranges.len()];

    // A pixel starts stale only for the sub-iterations that would delete it now: judging it in
    // the others would just clear the flag.
    {
        let data = &image.data;
        let mut work: Vec<_> = split_rows(&mut flags, &ranges, stride)
            .into_iter()
            .zip(active.iter_mut())
            .zip(&ranges)
            .collect();
        parallel::for_each_mut(true, &mut work, |_, ((flags, active), rows)| {
            let base = (rows.start + 1) * stride;
            for p in base + 1..base + flags.len() - 1 {
                if data[p] != 0 && movable(p) {
                    let verdict = table[neighbourhood(data, p, stride) as usize];
                    if verdict != 0 {
                        flags[p - base] = verdict;
                        active.push(p as u32);
                    }
                }
            }
        });
    }

    let mut iterations = 0;
    while max_iter.is_none_or(|m| iterations < m) {
        let mut removed = 0;
        for stale in STALE {
            let parallel = active.iter().map(Vec::len).sum::<usize>() >= MIN_PARALLEL_ACTIVE;
            judge(
                image,
                table,
                stale,
                &ranges,
                &mut flags,
                &mut active,
                &mut deleted,
                parallel,
            );
            removed += deleted.iter().map(Vec::len).sum::<usize>();
            apply(
                image,
                &ranges,
                &mut flags,
                &mut active,
                &deleted,
                &movable,
                parallel,
            );
        }
        iterations += 1;
        if removed == 0 {
            break;
        }
    }
}

/// Judges every pixel that is stale for this sub-iteration; deletable ones go to `deleted`.
#[allow(clippy::too_many_arguments)]
fn judge(
    image: &BinaryImage,
    table: &[u8; 256],
    stale: u8,
    ranges: &[Range<usize>],
    flags: &mut [u8],
    active: &mut [Vec<u32>],
    deleted: &mut [Vec<Deletion>],
    parallel: bool,
) {
    let (data, stride) = (&image.data, image.stride);
    let mut work: Vec<_> = split_rows(flags, ranges, stride)
        .into_iter()
        .zip(active.iter_mut())
        .zip(deleted.iter_mut())
        .zip(ranges)
        .collect();
    parallel::for_each_mut(
        parallel,
        &mut work,
        |_, (((flags, active), deleted), rows)| {
            let base = (rows.start + 1) * stride;
            deleted.clear();
            active.retain(|&p| {
                let flag = &mut flags[p as usize - base];
                if *flag & stale != 0 {
                    let code = neighbourhood(data, p as usize, stride);
                    let verdict = table[code as usize];
                    if verdict & stale != 0 {
                        deleted.push((p, code));
                        return false;
                    }
                    // Unless a neighbour goes first (which makes the pixel stale again), the other
                    // sub-iteration sees this same neighbourhood: keep it only if that one deletes it.
                    *flag = verdict & !stale;
                }
                *flag != 0
            });
        },
    );
}

/// Removes the deleted pixels and marks their surviving neighbours stale for both sub-iterations.
///
/// Each band touches only its own rows; deletions in the neighbouring bands' edge rows wake
/// pixels across the boundary, so every band also reads the lists of the bands beside it.
fn apply(
    image: &mut BinaryImage,
    ranges: &[Range<usize>],
    flags: &mut [u8],
    active: &mut [Vec<u32>],
    deleted: &[Vec<Deletion>],
    movable: &(impl Fn(usize) -> bool + Sync),
    parallel: bool,
) {
    let stride = image.stride;
    let s = stride as isize;
    // Offsets of the neighbours in the bit order of the neighbourhood code.
    let offsets = [-s - 1, -s, -s + 1, 1, s + 1, s, s - 1, -1];
    let mut work: Vec<_> = split_rows(&mut image.data, ranges, stride)
        .into_iter()
        .zip(split_rows(flags, ranges, stride))
        .zip(active.iter_mut())
        .zip(ranges)
        .collect();
    parallel::for_each_mut(
        parallel,
        &mut work,
        |band, (((data, flags), active), rows)| {
            let base = (rows.start + 1) * stride;
            for &(p, _) in &deleted[band] {
                data[p as usize - base] = 0;
                flags[p as usize - base] = 0;
            }
            let (lo, hi) = (base, base + data.len());
            let neighbours = band.saturating_sub(1)..(band + 2).min(deleted.len());
            for list in &deleted[neighbours] {
                for &(p, code) in list {
                    let p = p as usize;
                    if p + stride + 1 < lo || p > hi + stride {
                        continue;
                    }
                    // Only neighbours that were foreground can need judging again.
                    let mut bits = code;
                    while bits != 0 {
                        let q = p.wrapping_add_signed(offsets[bits.trailing_zeros() as usize]);
                        bits &= bits - 1;
                        if (lo..hi).contains(&q) && data[q - lo] != 0 && movable(q) {
                            let flag = &mut flags[q - lo];
                            if *flag == 0 {
                                active.push(q as u32);
                            }
                            *flag = STALE[0] | STALE[1];
                        }
                    }
                }
            }
        },
    );
}

/// The padded rows of each band as disjoint mutable slices (band rows `r` are padded rows `r + 1`).
fn split_rows<'a>(buf: &'a mut [u8], ranges: &[Range<usize>], stride: usize) -> Vec<&'a mut [u8]> {
    let mut rest = &mut buf[stride..];
    let mut out = Vec::with_capacity(ranges.len());
    for r in ranges {
        let (chunk, tail) = rest.split_at_mut(r.len() * stride);
        out.push(chunk);
        rest = tail;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, render};

    fn skeleton_art(art: &str, threads: usize) -> String {
        let mut img = parse(art);
        parallel::run(threads, || thin_in_place(&mut img, Method::Zhang, None));
        render(&img)
    }

    fn thin_art(art: &str, max_iter: Option<u32>) -> String {
        let mut img = parse(art);
        thin_in_place(&mut img, Method::GuoHall, max_iter);
        render(&img)
    }

    const ELLIPSE: &str = "
        ...###...
        ..#####..
        ..#####..
        ..#####..
        ..#####..
        ..#####..
        ..#####..
        ..#####..
        ...###...";

    const TEE: &str = "
        ...........
        .#########.
        .#########.
        .#########.
        ....###....
        ....###....
        ....###....
        ....###....
        ...........";

    // Expected outputs below are scikit-image 0.26's for the same drawings.
    #[test]
    fn skeletonize_ellipse_as_scikit_image() {
        let expected = ".........\n.........\n.........\n....#....\n....#....\n....#....\n....#....\n.........\n.........";
        assert_eq!(skeleton_art(ELLIPSE, 1), expected);
    }

    #[test]
    fn skeletonize_tee_as_scikit_image() {
        let expected = "...........\n........#..\n.#######...\n.....#.....\n.....#.....\n.....#.....\n...........\n...........\n...........";
        assert_eq!(skeleton_art(TEE, 1), expected);
    }

    #[test]
    fn thin_tee_as_scikit_image() {
        let expected = "...........\n...........\n..##..###..\n....##.....\n.....#.....\n.....#.....\n.....#.....\n...........\n...........";
        assert_eq!(thin_art(TEE, None), expected);
        let one = "...........\n...........\n..#######..\n....###....\n.....#.....\n.....#.....\n.....#.....\n...........\n...........";
        assert_eq!(thin_art(TEE, Some(1)), one);
    }

    #[test]
    fn thin_square_with_tail_as_scikit_image_docstring() {
        let square = ".#.....\n..###..\n..###..\n..###..\n..###..\n..###..\n.......";
        let expected = ".#.....\n..#....\n...#...\n...#...\n...#...\n.......\n.......";
        assert_eq!(thin_art(square, None), expected);
    }

    #[test]
    fn full_image_thins_from_its_border() {
        assert_eq!(
            skeleton_art("#####\n#####\n#####\n#####", 1),
            ".....\n..#..\n.#...\n....."
        );
        assert_eq!(
            thin_art("#####\n#####\n#####\n#####", None),
            ".....\n.....\n.##..\n....."
        );
    }

    #[test]
    fn lines_and_empty_images_are_fixed_points() {
        for art in ["#######", "#\n#\n#\n#", ".....\n.....", "#"] {
            assert_eq!(skeleton_art(art, 1), art.replace(' ', ""));
        }
    }

    #[test]
    fn thread_count_does_not_change_the_result() {
        let rows: Vec<String> = (0..97i32)
            .map(|y| {
                (0..61i32)
                    .map(|x| {
                        let (dy, dx) = (y - 48, x - 30);
                        let ring = (dy * dy + dx * dx - 900).abs() < 300;
                        let bar = (40..56).contains(&y) || (10..22).contains(&x);
                        if ring || bar {
                            '#'
                        } else {
                            '.'
                        }
                    })
                    .collect()
            })
            .collect();
        let art = rows.join("\n");
        let serial = skeleton_art(&art, 1);
        for threads in [2, 3, 4] {
            assert_eq!(skeleton_art(&art, threads), serial, "{threads} threads");
        }
    }

    #[test]
    fn opencv_methods_never_touch_the_border() {
        let full = "#####\n#####\n#####\n#####";
        for method in [Method::OpenCvZhangSuen, Method::OpenCvGuoHall] {
            let mut img = parse(full);
            thin_in_place(&mut img, method, None);
            // The inner 2 x 3 block is all that may change, and its pixels all have 8 neighbours.
            assert_eq!(render(&img), full.replace(' ', ""), "{method:?}");
        }
        let mut img = parse("......\n.####.\n.####.\n.####.\n......");
        thin_in_place(&mut img, Method::OpenCvZhangSuen, None);
        assert!(img.count() < 12 && img.count() > 0);
    }

    #[test]
    fn zero_iterations_is_an_error() {
        let image = ndarray::Array2::<u8>::ones((3, 3));
        assert!(matches!(
            thin(image.view(), Some(0)),
            Err(Error::InvalidParameter {
                name: "max_num_iter",
                ..
            })
        ));
    }
}
