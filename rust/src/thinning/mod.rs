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
//! - The rows are split into bands of equal foreground, one per worker, each owning its rows'
//!   pixels, flags and active list; a sub-iteration is a judging phase (reading the shared image)
//!   and a phase that applies each band's deletions and wakes their neighbours in its own rows.
//!   A thick branch takes hundreds of such phases of microseconds each, so they run in one
//!   `parallel::spmd` region with barriers rather than as separate parallel loops.

pub mod lut;

use std::ops::Range;
use std::sync::atomic::{AtomicU8, AtomicUsize, Ordering};
use std::sync::{Mutex, RwLock};

use ndarray::{Array2, ArrayView2};

use crate::error::{Error, Result};
use crate::image::{buffers, for_each_run, neighbours, BinaryImage};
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

/// Bands of fewer rows than this cost more in synchronisation than they save.
const MIN_BAND_ROWS: usize = 32;

/// A pixel deleted in the current sub-iteration, with its neighbourhood code at the time.
type Deletion = (u32, u8);

/// Thins `image` in place with `method`, up to `max_iter` full iterations.
pub(crate) fn thin_in_place(image: &mut BinaryImage, method: Method, max_iter: Option<u32>) {
    thin_from(image, method, max_iter, Start::Scan);
}

/// Re-thins `image`, a fixed point of `method` (a thinning run to convergence, not one cut short
/// by `max_iter`) from which the pixels `removed` (padded indices) were then deleted, and returns
/// the pixels the re-thinning deletes.
///
/// Every pixel of a fixed point is undeletable in both sub-iterations, and a pixel's verdict
/// depends only on its 3x3 neighbourhood, so only the neighbours of `removed` can start out
/// deletable: the result is that of [`thin_in_place`] without scanning the image.
pub(crate) fn rethin(image: &mut BinaryImage, method: Method, removed: &[u32]) -> Vec<u32> {
    thin_from(image, method, None, Start::Near(removed)).unwrap_or_default()
}

/// Where [`thin_from`] finds the pixels to judge first.
enum Start<'a> {
    /// Every foreground pixel, in bands of equal foreground, one per worker.
    Scan,
    /// The neighbours of these deleted pixels, in one band; the deletions are logged.
    Near(&'a [u32]),
}

/// The thinning behind [`thin_in_place`] and [`rethin`]; returns the deletions for `Start::Near`.
///
/// Runs as one `parallel::spmd` region: worker `w` owns the rows of band `w` (their pixels,
/// stale flags and active list). A sub-iteration is a judging phase, which reads the whole image,
/// and an applying phase, which writes only the worker's own rows; a barrier separates them.
fn thin_from(
    image: &mut BinaryImage,
    method: Method,
    max_iter: Option<u32>,
    start: Start<'_>,
) -> Option<Vec<u32>> {
    let table = method.table();
    debug_assert_eq!(table[255], 0, "interior pixels must never be deletable");
    // The unchecked loads rely on it (see `load`).
    assert!(
        image.border_is_clear(),
        "thinning needs a background border"
    );
    let (stride, rows, cols) = (image.stride, image.rows, image.cols);
    // Pixels that may ever be deleted (all but the border for OpenCV's methods).
    let frozen = method.frozen_border();
    let movable = move |p: usize| {
        !frozen || {
            let (r, c) = (p / stride, p % stride);
            r > 1 && r < rows && c > 1 && c < cols
        }
    };
    let mut flag_bytes = buffers::take(image.data.len());
    let image_ref = &*image;
    let (ranges, initial, log) = match start {
        Start::Scan => {
            let workers = parallel::spmd_threads().min(rows / MIN_BAND_ROWS).max(1);
            // The work is one judgement or more per foreground pixel, so bands of equal
            // foreground keep the workers equally busy far better than bands of equal height.
            let weights: Vec<u64> = image.row_counts().iter().map(|n| n + 1).collect();
            let ranges = parallel::balanced_bands(&weights, workers);
            let bands: Vec<_> = split_rows(&mut flag_bytes, &ranges, stride)
                .into_iter()
                .zip(&ranges)
                .collect();
            // A pixel starts stale only for the sub-iterations that would delete it now.
            let initial = parallel::map(bands, |(flags, band)| {
                let base = (band.start + 1) * stride;
                let (mut active, mut codes) = (Vec::new(), Vec::new());
                for y in band.clone() {
                    let row = image_ref.index(y, 0);
                    for_each_run(image_ref.row(y), |start, end| {
                        let p0 = row + start;
                        run_codes(&image_ref.data, p0, end - start, stride, &mut codes);
                        for (i, &code) in codes.iter().enumerate() {
                            let p = p0 + i;
                            let verdict = if movable(p) { table[code as usize] } else { 0 };
                            // (The flags start at 0.)
                            if verdict != 0 {
                                flags[p - base] = verdict;
                                active.push(p as u32);
                            }
                        }
                    });
                }
                Mutex::new(active)
            });
            (ranges, initial, None)
        }
        Start::Near(removed) => {
            let mut active = Vec::new();
            for &r in removed {
                for q in neighbours(r as usize, stride) {
                    if image_ref.data[q] != 0 && flag_bytes[q] == 0 && movable(q) {
                        let code = crate::image::neighbourhood(&image_ref.data, q, stride);
                        flag_bytes[q] = table[code as usize];
                        if flag_bytes[q] != 0 {
                            active.push(q as u32);
                        }
                    }
                }
            }
            let whole = 0..rows;
            (
                vec![whole],
                vec![Mutex::new(active)],
                Some(Mutex::new(Vec::new())),
            )
        }
    };
    let (data, flags) = (atomic(&mut image.data), atomic(&mut flag_bytes));
    let deleted: Vec<RwLock<Vec<Deletion>>> = ranges.iter().map(|_| RwLock::default()).collect();
    let total_deleted = AtomicUsize::new(0);

    parallel::spmd(ranges.len(), |w, barrier| {
        // Padded indices of this worker's rows.
        let own = (ranges[w].start + 1) * stride..(ranges[w].end + 1) * stride;
        let code = |p: usize| neighbourhood(data, p, stride);
        let mut active = std::mem::take(&mut *initial[w].lock().unwrap_or_else(|e| e.into_inner()));
        // Deletions so far, read where no worker can be adding to the count.
        let (mut seen, mut removed) = (0, 0);
        let mut iterations = 0;
        while max_iter.is_none_or(|m| iterations < m) {
            for stale in STALE {
                // Judge: every pixel stale for this sub-iteration, against the image as it stands.
                {
                    let mut mine = deleted[w].write().unwrap_or_else(|e| e.into_inner());
                    judge(
                        &mut active,
                        &mut mine,
                        stale,
                        |p| {
                            let c = code(p);
                            (c, table[c as usize])
                        },
                        flags,
                    );
                    total_deleted.fetch_add(mine.len(), Ordering::Relaxed);
                    if let Some(log) = &log {
                        let mut log = log.lock().unwrap_or_else(|e| e.into_inner());
                        log.extend(mine.iter().map(|&(p, _)| p));
                    }
                }
                barrier.wait();
                if stale == STALE[1] {
                    let now = total_deleted.load(Ordering::Relaxed);
                    (removed, seen) = (now - seen, now);
                }
                apply(
                    data,
                    flags,
                    &deleted,
                    w,
                    own.clone(),
                    stride,
                    &movable,
                    &mut active,
                );
                barrier.wait();
            }
            iterations += 1;
            if removed == 0 {
                break;
            }
        }
    });
    buffers::give_back(flag_bytes);
    log.map(|log| log.into_inner().unwrap_or_else(|e| e.into_inner()))
}

/// Judges the active pixels for sub-iteration `stale`: deletable ones move to `deleted`, the rest
/// keep the flag of the other sub-iteration only if it would delete them.
///
/// Whether a judged pixel goes is data-dependent and unpredictable, so that part has no branch
/// on it: both lists are written at every step and their lengths advance by the outcome. Pixels
/// not stale for this sub-iteration are passed over before their neighbourhood is read.
fn judge(
    active: &mut Vec<u32>,
    deleted: &mut Vec<Deletion>,
    stale: u8,
    look: impl Fn(usize) -> (u8, u8),
    flags: &[AtomicU8],
) {
    deleted.clear();
    deleted.resize(active.len(), (0, 0));
    let (mut kept, mut gone) = (0, 0);
    for i in 0..active.len() {
        let p = active[i];
        let flag = load(flags, p as usize);
        if flag & stale == 0 {
            active[kept] = p;
            kept += usize::from(flag != 0);
            continue;
        }
        let (code, verdict) = look(p as usize);
        let goes = verdict & stale != 0;
        // Unless a neighbour goes first (which makes the pixel stale again), the other
        // sub-iteration sees this same neighbourhood.
        let flag = verdict & !stale;
        store(flags, p as usize, flag);
        deleted[gone] = (p, code);
        gone += usize::from(goes);
        active[kept] = p;
        kept += usize::from(!goes & (flag != 0));
    }
    active.truncate(kept);
    deleted.truncate(gone);
}

/// Removes this worker's deletions and marks the surviving neighbours of every deletion next to
/// its rows stale for both sub-iterations (deletions in the bands beside it reach across).
#[allow(clippy::too_many_arguments)]
fn apply(
    data: &[AtomicU8],
    flags: &[AtomicU8],
    deleted: &[RwLock<Vec<Deletion>>],
    w: usize,
    own: Range<usize>,
    stride: usize,
    movable: &impl Fn(usize) -> bool,
    active: &mut Vec<u32>,
) {
    let read = |i: usize| deleted[i].read().unwrap_or_else(|e| e.into_inner());
    for &(p, _) in read(w).iter() {
        store(data, p as usize, 0);
        store(flags, p as usize, 0);
    }
    let s = stride as isize;
    // Offsets of the neighbours in the bit order of the neighbourhood code.
    let offsets = [-s - 1, -s, -s + 1, 1, s + 1, s, s - 1, -1];
    // Deletions whose whole 3x3 lies in this band's rows (most of them) need no band test.
    let inner = own.start + stride + 1..own.end.saturating_sub(stride + 1);
    for band in w.saturating_sub(1)..(w + 2).min(deleted.len()) {
        for &(p, code) in read(band).iter() {
            let p = p as usize;
            if p + stride + 1 < own.start || p > own.end + stride {
                continue;
            }
            let whole = inner.contains(&p);
            // Only neighbours that were foreground can need judging again.
            let mut bits = code;
            while bits != 0 {
                // (`& 7`: a set bit of a byte, which spares the bounds check.)
                let q = p.wrapping_add_signed(offsets[(bits.trailing_zeros() & 7) as usize]);
                bits &= bits - 1;
                if (whole || own.contains(&q)) && load(data, q) != 0 && movable(q) {
                    if load(flags, q) == 0 {
                        active.push(q as u32);
                    }
                    store(flags, q, STALE[0] | STALE[1]);
                }
            }
        }
    }
}

/// The neighbourhood codes (bits as `image::neighbourhood`) of the `len` pixels from padded index
/// `p0` on, into `out`: written over whole rows of neighbours, with no per-pixel bounds checks,
/// so the loop vectorizes.
fn run_codes(data: &[u8], p0: usize, len: usize, stride: usize, out: &mut Vec<u8>) {
    let (up, mid, down) = (
        &data[p0 - stride - 1..p0 - stride + len + 1],
        &data[p0 - 1..p0 + len + 1],
        &data[p0 + stride - 1..p0 + stride + len + 1],
    );
    out.clear();
    out.extend((0..len).map(|i| {
        up[i]
            | up[i + 1] << 1
            | up[i + 2] << 2
            | mid[i + 2] << 3
            | down[i + 2] << 4
            | down[i + 1] << 5
            | down[i] << 6
            | mid[i] << 7
    }));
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

/// Views a byte buffer as atomics, so that workers can share it: each writes only its own rows,
/// and the barriers order those writes before anyone else reads them.
fn atomic(bytes: &mut [u8]) -> &[AtomicU8] {
    // SAFETY: `AtomicU8` has the size and alignment of `u8`, and the exclusive borrow of `bytes`
    // guarantees that nothing accesses them non-atomically while the atomic view lives.
    unsafe { &*(bytes as *mut [u8] as *const [AtomicU8]) }
}

/// Reads byte `i`, which must be in bounds: every index the kernel forms is a foreground pixel
/// or a neighbour of one, and `thin_from` checks that foreground lies inside the image's zero
/// border, so the neighbours are inside the buffer. The hot loops form ten such indices per
/// judgement, and their bounds checks cost a fifth of the kernel's instructions.
#[inline(always)]
fn load(buf: &[AtomicU8], i: usize) -> u8 {
    debug_assert!(i < buf.len());
    // SAFETY: `i < buf.len()`, as above.
    unsafe { buf.get_unchecked(i) }.load(Ordering::Relaxed)
}

/// Writes byte `i`, which must be in bounds (as for [`load`]).
#[inline(always)]
fn store(buf: &[AtomicU8], i: usize, v: u8) {
    debug_assert!(i < buf.len());
    // SAFETY: `i < buf.len()`, as for `load`.
    unsafe { buf.get_unchecked(i) }.store(v, Ordering::Relaxed)
}

/// The 8-neighbourhood code of padded index `p` of a shared image (bits as `image::neighbourhood`).
#[inline(always)]
fn neighbourhood(data: &[AtomicU8], p: usize, stride: usize) -> u8 {
    load(data, p - stride - 1)
        | load(data, p - stride) << 1
        | load(data, p - stride + 1) << 2
        | load(data, p + 1) << 3
        | load(data, p + stride + 1) << 4
        | load(data, p + stride) << 5
        | load(data, p + stride - 1) << 6
        | load(data, p - 1) << 7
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
    fn run_codes_are_the_neighbourhood_codes() {
        let img = parse("#.##.#..\n.###.##.\n##..####\n.#.#.#.#");
        let mut codes = Vec::new();
        for y in 0..img.rows {
            let p0 = img.index(y, 0);
            run_codes(&img.data, p0, img.cols, img.stride, &mut codes);
            let expected: Vec<u8> = (p0..p0 + img.cols)
                .map(|p| crate::image::neighbourhood(&img.data, p, img.stride))
                .collect();
            assert_eq!(codes, expected, "row {y}");
        }
    }

    #[test]
    fn rethinning_a_skeleton_with_pixels_removed_is_thinning_it_again() {
        // Thick crossing strokes, thinned; then every skeleton pixel on one side of a cut goes,
        // which leaves knots where the cut meets the junctions.
        let art: String = (0..40)
            .map(|y: i32| {
                (0..50)
                    .map(|x: i32| {
                        let on =
                            (x - y).abs() < 4 || (x + y - 45).abs() < 3 || (18..24).contains(&y);
                        if on {
                            '#'
                        } else {
                            '.'
                        }
                    })
                    .collect::<String>()
            })
            .collect::<Vec<_>>()
            .join("\n");
        for method in [Method::Zhang, Method::GuoHall, Method::OpenCvZhangSuen] {
            let mut thinned = parse(&art);
            thin_in_place(&mut thinned, method, None);
            let mut deletions = 0;
            for cut in 10..40 {
                let mut skeleton = BinaryImage {
                    data: thinned.data.clone(),
                    ..thinned
                };
                let removed: Vec<u32> = (0..skeleton.data.len())
                    .filter(|&p| skeleton.data[p] != 0 && p % skeleton.stride < cut)
                    .map(|p| p as u32)
                    .collect();
                for &p in &removed {
                    skeleton.data[p as usize] = 0;
                }
                let mut expected = BinaryImage {
                    data: skeleton.data.clone(),
                    ..skeleton
                };
                thin_in_place(&mut expected, method, None);
                let before = skeleton.data.clone();
                let mut deleted = rethin(&mut skeleton, method, &removed);
                assert_eq!(
                    render(&skeleton),
                    render(&expected),
                    "{method:?}, cut {cut}"
                );
                let changed: Vec<u32> = (0..before.len() as u32)
                    .filter(|&p| before[p as usize] != skeleton.data[p as usize])
                    .collect();
                deleted.sort_unstable();
                assert_eq!(deleted, changed, "{method:?}, cut {cut}: the log");
                deletions += deleted.len();
            }
            assert!(
                deletions > 0,
                "{method:?}: the cuts leave something to re-thin"
            );
        }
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
