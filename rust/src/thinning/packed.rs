//! Tile-parallel thinning: the image packed into 8x8-pixel tiles of one word each, and each
//! sub-iteration's rule evaluated as boolean logic on whole tiles ([`super::rules`]).
//!
//! Both algorithms are synchronous (every pixel is judged on the image as the sub-iteration found
//! it), so the result does not depend on the order of evaluation or the thread count. Four
//! things keep the work small and the workers apart:
//! - **Tiles, not row words.** A sub-iteration's work is the tiles along the contours being
//!   peeled. A square tile holds eight pixels of a contour in any direction; a 64x1 row word
//!   holds one of a vertical contour. On branch masks the tiles with deletions are a quarter of
//!   the row words with deletions, at every density.
//! - **Dirty tiles.** A tile's verdict depends only on its 3x3 block of tiles, so a tile is judged
//!   again only after a pixel of that block next to it changed. Each tile row keeps, per
//!   sub-iteration, a mask of its tiles to judge.
//! - **In place.** Tile rows are swept top to bottom. A tile row's deletions wait until the row
//!   below has been judged, the last reader of the row as it was, so a sweep copies nothing.
//! - **One barrier per four iterations.** Worker `w` sweeps its own copy of a band of tile rows
//!   and of one tile row of each neighbour (its halo) for four iterations alone. A pixel's
//!   verdict depends on its 3x3 neighbourhood, so an error that the halo's stale surroundings
//!   cause spreads a pixel per sub-iteration, too slowly to reach the band in eight. Then each
//!   band reports its deletions and its boundary rows, and after a barrier every
//!   worker takes its halo's true rows from its neighbours, skipping those that neither side
//!   changed; the reports are atomics, so nobody waits on a lock. Thick masks take hundreds of
//!   sub-iterations of a few microseconds each, and at a barrier after each one every worker
//!   waits for that sub-iteration's slowest. The bands start with equal foreground and keep
//!   their rows: moving rows to the idler band at the exchanges measured no faster on the
//!   README's frame loop.

use std::borrow::Cow;
use std::marker::PhantomData;
use std::mem::MaybeUninit;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::Relaxed};

use ndarray::{Array2, ArrayView2};

use super::rules::{GuoHall, Neighbours, OpenCvGuoHall, Rule, Zhang, ZhangSuen1984};
use super::Method;
use crate::error::Result;
use crate::image::BinaryImage;
use crate::parallel;

/// Bands of fewer tile rows than this cost more in synchronisation than they save.
const MIN_BAND_TILE_ROWS: usize = 4;

/// Bit `8 r + c` of a tile is its pixel in row `r`, column `c`: these are column 0, column 7,
/// row 0 and row 7.
const COL0: u64 = 0x0101_0101_0101_0101;
const COL7: u64 = COL0 << 7;
const ROW0: u64 = 0xff;
const ROW7: u64 = ROW0 << 56;

/// Thins `image` in place with `method`, up to `max_iter` full iterations (`None`: until an
/// iteration deletes nothing).
pub(super) fn thin(image: &mut BinaryImage, method: Method, max_iter: Option<u32>) {
    let packed = Packed::from_image(image);
    thin_packed(&packed, method, max_iter, &RowsOut::of_image(image));
}

/// The thinning of `view`'s non-zero pixels, packed straight from the view and unpacked straight
/// into the result: the kernels called on their own skip the byte image, two passes over the frame.
pub(super) fn thin_view(
    view: ArrayView2<'_, u8>,
    method: Method,
    max_iter: Option<u32>,
) -> Result<Array2<bool>> {
    let (rows, cols) = view.dim();
    BinaryImage::check_size(rows, cols)?;
    let packed = Packed::pack(rows, cols, |y| {
        let row = view.row(y);
        row.to_slice()
            .map_or_else(|| Cow::Owned(row.to_vec()), Cow::Borrowed)
    });
    let mut out = Array2::<bool>::uninit((rows, cols));
    thin_packed(&packed, method, max_iter, &RowsOut::of_bools(&mut out));
    // SAFETY: the bands wrote every pixel (`RowsOut`).
    Ok(unsafe { out.assume_init() })
}

/// Thins `packed` into `out`.
fn thin_packed(packed: &Packed, method: Method, max_iter: Option<u32>, out: &RowsOut) {
    // (`FROZEN` is `method.frozen_border()`, as a constant for the inner loop.)
    match method {
        Method::Zhang => run::<Zhang, false>(packed, max_iter, out),
        Method::GuoHall => run::<GuoHall, false>(packed, max_iter, out),
        Method::OpenCvZhangSuen => run::<ZhangSuen1984, true>(packed, max_iter, out),
        Method::OpenCvGuoHall => run::<OpenCvGuoHall, true>(packed, max_iter, out),
    }
}

/// A tiled image: pixel `(y, x)` is bit `8 (y % 8) + x % 8` of tile `1 + x / 8` of tile row
/// `1 + y / 8`. A zero tile pads every tile row on either side and a zero tile row lies above and
/// below, so every tile of the image has its eight neighbour tiles.
struct Packed {
    rows: usize,
    cols: usize,
    /// Tiles per padded tile row.
    stride: usize,
    tiles: Vec<u64>,
    /// Foreground pixels per tile row of the image as packed (the weights of the thinning bands).
    counts: Vec<u64>,
}

/// The non-zero bytes of a word, as its low eight bits (byte `i` in bit `i`).
#[inline(always)]
fn nonzero_bits(word: u64) -> u64 {
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    // The top bit of each byte: set by the byte's own top bit or by a carry out of its low seven.
    let tops = (((word & LOW7) + LOW7) | word) & !LOW7;
    // Every product term lands in its own bit; the eight wanted ones in the top byte.
    tops.wrapping_mul(0x0002_0408_1020_4081) >> 56
}

/// The non-zero bytes of sixteen, as the low sixteen bits (byte `i` in bit `i`).
#[inline(always)]
fn nonzero_bits16(bytes: &[u8; 16]) -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{
            _mm_cmpeq_epi8, _mm_loadu_si128, _mm_movemask_epi8, _mm_setzero_si128,
        };
        // SAFETY: SSE2 is part of x86-64, and the load reads the sixteen bytes of `bytes`.
        let zero = unsafe {
            let v = _mm_loadu_si128(bytes.as_ptr().cast());
            _mm_movemask_epi8(_mm_cmpeq_epi8(v, _mm_setzero_si128()))
        };
        u64::from(!(zero as u16))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let half = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().expect("eight"));
        nonzero_bits(half(0)) | nonzero_bits(half(8)) << 8
    }
}

/// `SPREAD[b]` holds bit `i` of `b` in byte `i`, as 0/1: unpacking is a lookup per eight pixels.
const SPREAD: [u64; 256] = {
    let mut table = [0u64; 256];
    let mut b = 0;
    while b < 256 {
        let mut i = 0;
        while i < 8 {
            table[b] |= ((b as u64 >> i) & 1) << (8 * i);
            i += 1;
        }
        b += 1;
    }
    table
};

impl Packed {
    /// Packs the `rows x cols` image whose row `y` is `row(y)` (non-zero bytes are foreground).
    fn pack<'a>(rows: usize, cols: usize, row: impl Fn(usize) -> Cow<'a, [u8]> + Sync) -> Self {
        let stride = cols.div_ceil(8) + 2;
        let mut tiles = vec![0u64; (rows.div_ceil(8) + 2) * stride];
        // Work items of `BAND_ROWS` image rows, eight tile rows.
        let per_item = parallel::BAND_ROWS / 8;
        let chunks: Vec<_> = tiles[stride..]
            .chunks_mut(per_item * stride)
            .enumerate()
            .collect();
        let counts = parallel::map(chunks, |(item, chunk)| {
            let mut counts = Vec::with_capacity(per_item);
            for (i, dst) in chunk.chunks_mut(stride).enumerate() {
                let top = (item * per_item + i) * 8;
                // The tile row's eight image rows (zero below the image).
                let eight: [Cow<'_, [u8]>; 8] = std::array::from_fn(|r| match top + r {
                    y if y < rows => row(y),
                    _ => Cow::Owned(vec![0; cols]),
                });
                // Sixteen columns, two tiles, at a time.
                let whole = 16 * (cols / 16);
                let heads: [&[u8]; 8] = std::array::from_fn(|r| &eight[r][..whole]);
                for (j, pair) in dst[1..=whole / 8].chunks_exact_mut(2).enumerate() {
                    let (mut left, mut right) = (0, 0);
                    for (r, head) in heads.iter().enumerate() {
                        let bytes = head[16 * j..16 * j + 16].try_into().expect("sixteen bytes");
                        let bits = nonzero_bits16(bytes);
                        left |= (bits & 0xff) << (8 * r);
                        right |= (bits >> 8) << (8 * r);
                    }
                    (pair[0], pair[1]) = (left, right);
                }
                // The last fifteen columns or fewer: at most two tiles, the second partial.
                let tiles = &mut dst[1 + whole / 8..];
                for (r, bytes) in eight.iter().enumerate() {
                    for (tile, part) in tiles.iter_mut().zip(bytes[whole..].chunks(8)) {
                        let mut bytes = [0u8; 8];
                        bytes[..part.len()].copy_from_slice(part);
                        *tile |= nonzero_bits(u64::from_le_bytes(bytes)) << (8 * r);
                    }
                }
                counts.push(dst.iter().map(|t| u64::from(t.count_ones())).sum());
            }
            counts
        });
        let mut counts = counts.concat();
        // (The last chunk may hold the zero tile row below the image.)
        counts.truncate(rows.div_ceil(8));
        Self {
            rows,
            cols,
            stride,
            tiles,
            counts,
        }
    }

    /// Packs a byte image.
    fn from_image(image: &BinaryImage) -> Self {
        Self::pack(image.rows, image.cols, |y| Cow::Borrowed(image.row(y)))
    }
}

/// Writes pixel row `y8` (0..8) of the padded tile row `tiles`, of an image `dst.len()` pixels
/// wide, into `dst` as 0/1 bytes.
#[inline(always)]
fn unpack_row(tiles: &[u64], y8: usize, dst: &mut [u8]) {
    let spread = |tile: u64| SPREAD[(tile >> (8 * y8)) as usize & 255].to_le_bytes();
    let last = tiles[1 + dst.len() / 8];
    let mut whole = dst.chunks_exact_mut(8);
    // (Tile 0 is the padding.)
    for (&tile, bytes) in tiles[1..].iter().zip(&mut whole) {
        bytes.copy_from_slice(&spread(tile));
    }
    let rest = whole.into_remainder();
    if !rest.is_empty() {
        rest.copy_from_slice(&spread(last)[..rest.len()]);
    }
}

/// The pixel rows of a thinning's result, which the workers write in even shares when the bands
/// are done: one pass over the result, shared out.
struct RowsOut<'a> {
    /// Pixel `(y, x)` is byte `y * stride + x` from here, as 0 or 1.
    first: *mut u8,
    stride: usize,
    rows: usize,
    cols: usize,
    _borrow: PhantomData<&'a mut [u8]>,
}

// SAFETY: the bands write disjoint rows (`RowsOut::write`).
unsafe impl Sync for RowsOut<'_> {}

impl<'a> RowsOut<'a> {
    /// The inner pixels of `image` (its border stays as it is).
    fn of_image(image: &'a mut BinaryImage) -> Self {
        Self {
            first: image.data[image.stride + 1..].as_mut_ptr(),
            stride: image.stride,
            rows: image.rows,
            cols: image.cols,
            _borrow: PhantomData,
        }
    }

    /// A fresh array: `u8` 0 and 1 are the `bool`s `false` and `true`, of the same layout.
    fn of_bools(out: &'a mut Array2<MaybeUninit<bool>>) -> Self {
        let (rows, cols) = out.dim();
        let data = out
            .as_slice_mut()
            .expect("a fresh array is contiguous, in row order");
        Self {
            first: data.as_mut_ptr().cast(),
            stride: cols,
            rows,
            cols,
            _borrow: PhantomData,
        }
    }

    /// Writes the pixels of the padded tile rows `rows` from `tiles`, a padded tiled image.
    ///
    /// # Safety
    /// No other thread writes the same tile rows meanwhile.
    unsafe fn write(&self, rows: Range<usize>, tiles: &[u64], tile_stride: usize) {
        for r in rows {
            let row = &tiles[r * tile_stride..(r + 1) * tile_stride];
            for y in 8 * (r - 1)..(8 * r).min(self.rows) {
                // SAFETY: row `y` lies in the buffer, and only this thread writes it (above).
                let dst = unsafe {
                    std::slice::from_raw_parts_mut(self.first.add(y * self.stride), self.cols)
                };
                unpack_row(row, y % 8, dst);
            }
        }
    }
}

/// The eight neighbour planes of tile `k` of `mid`, with `up` and `down` the tile rows around it:
/// bit `i` of `n` is the north neighbour of pixel `i`, and so on.
#[inline(always)]
fn neighbours(up: &[u64], mid: &[u64], down: &[u64], k: usize) -> Neighbours {
    // Shifting a tile by a row moves its pixels down (north plane) or up (south plane), the
    // missing row coming from the tile above or below; shifting by a column likewise.
    let north = |i: usize| (mid[i] << 8) | (up[i] >> 56);
    let south = |i: usize| (mid[i] >> 8) | (down[i] << 56);
    let west = |tile: u64, left: u64| ((tile << 1) & !COL0) | ((left >> 7) & COL0);
    let east = |tile: u64, right: u64| ((tile >> 1) & !COL7) | ((right << 7) & COL7);
    let (n, s) = (north(k), south(k));
    Neighbours {
        nw: west(n, north(k - 1)),
        n,
        ne: east(n, north(k + 1)),
        e: east(mid[k], mid[k + 1]),
        se: east(s, south(k + 1)),
        s,
        sw: west(s, south(k - 1)),
        w: west(mid[k], mid[k - 1]),
    }
}

/// A set of tiles of one tile row: bit `k >> shift` (of 256) for tile `k` (see [`Groups`]).
#[derive(Clone, Copy, Default, PartialEq, Eq, Debug)]
struct Mask([u64; 4]);

impl Mask {
    #[inline(always)]
    fn is_empty(self) -> bool {
        self.0 == [0; 4]
    }

    /// Adds bit `b` if `on`.
    #[inline(always)]
    fn set(&mut self, b: usize, on: bool) {
        self.0[b / 64] |= u64::from(on) << (b % 64);
    }

    #[inline(always)]
    fn or(&mut self, other: Mask) {
        for (a, b) in self.0.iter_mut().zip(other.0) {
            *a |= b;
        }
    }

    /// Calls `f` with each set bit, in order.
    #[inline(always)]
    fn for_each(self, mut f: impl FnMut(usize)) {
        for (i, mut word) in self.0.into_iter().enumerate() {
            while word != 0 {
                f(64 * i + word.trailing_zeros() as usize);
                word &= word - 1;
            }
        }
    }
}

/// The mask bits: bit `b` stands for the tiles `b << shift ..`, `1 << shift` the fewest tiles
/// per bit (a power of two, so no division) that fit a tile row into 256 bits: one tile per bit
/// up to 2032 columns, two for 4K frames.
#[derive(Clone, Copy)]
struct Groups {
    shift: u32,
    /// Tiles per padded tile row.
    stride: usize,
    /// The bits of the image's tiles (not the padding tiles).
    all: Mask,
}

impl Groups {
    fn new(stride: usize) -> Self {
        let shift = stride.div_ceil(256).next_power_of_two().trailing_zeros();
        let mut all = Mask::default();
        for k in 1..stride - 1 {
            all.set(k >> shift, true);
        }
        Self { shift, stride, all }
    }

    /// The image tiles of bit `b`.
    #[inline(always)]
    fn tiles(self, b: usize) -> Range<usize> {
        (b << self.shift).max(1)..((b + 1) << self.shift).min(self.stride - 1)
    }

    /// Adds to `[up, mid, down]` the tiles that tile `k`'s deletions `gone` make dirty in the
    /// tile rows above, at and below it: a deletion reaches a neighbour tile only from the pixels
    /// on their shared side.
    #[inline(always)]
    fn reach(self, k: usize, gone: u64, [up, mid, down]: &mut [Mask; 3]) {
        let (left, here, right) = (
            (k - 1) >> self.shift,
            k >> self.shift,
            (k + 1) >> self.shift,
        );
        up.set(left, gone & 1 != 0);
        up.set(here, gone & ROW0 != 0);
        up.set(right, gone & (1 << 7) != 0);
        mid.set(left, gone & COL0 != 0);
        mid.set(here, true);
        mid.set(right, gone & COL7 != 0);
        down.set(left, gone & (1 << 56) != 0);
        down.set(here, gone & ROW7 != 0);
        down.set(right, gone & (1 << 63) != 0);
    }

    /// Adds tiles `k - 1`, `k` and `k + 1` to `mask`.
    #[inline(always)]
    fn touch(self, k: usize, mask: &mut Mask) {
        for t in [k - 1, k, k + 1] {
            mask.set(t >> self.shift, true);
        }
    }
}

/// What OpenCV's methods may not delete: the image's border pixels, as the clear bits of a
/// tile row's and a tile column's masks.
struct Border {
    rows: Vec<u64>,
    cols: Vec<u64>,
}

impl Border {
    fn new(packed: &Packed) -> Self {
        let edge = |i: usize, last: usize, first_line: u64, line: fn(usize) -> u64| {
            let mut frozen = 0;
            if i == 0 {
                frozen |= first_line;
            }
            if i == last / 8 {
                frozen |= line(last % 8);
            }
            !frozen
        };
        let (rows, cols) = (packed.rows, packed.cols);
        Self {
            rows: (0..rows.div_ceil(8))
                .map(|ty| edge(ty, rows - 1, ROW0, |r| ROW0 << (8 * r)))
                .collect(),
            // Tile 0 is padding: tile `k` holds columns `8 (k - 1) ..`.
            cols: (0..packed.stride)
                .map(|k| match k {
                    0 => 0,
                    _ => edge(k - 1, cols - 1, COL0, |c| COL0 << c),
                })
                .collect(),
        }
    }
}

/// Tile rows of each neighbour that a band sweeps as its halo, against a frozen copy of the row
/// beyond. An error from the frozen row spreads at most one pixel per sub-iteration, starting in
/// the second, so it needs `8 * HALO_TILE_ROWS + 1` sub-iterations to reach the halo's pixel row
/// next to the band, one more than a period holds. Two rows would halve the exchanges for the
/// price of sweeping one more row each side: no faster on the Table 5 masks
/// (`benches/table5.py`).
const HALO_TILE_ROWS: usize = 1;

/// Iterations a band runs between exchanges with its neighbours: as many as keep the band's own
/// rows exact ([`HALO_TILE_ROWS`]).
const ITERATIONS_PER_EXCHANGE: usize = 4 * HALO_TILE_ROWS;

/// Own rows a band shows each neighbour at every exchange: the neighbour's halo and frozen row.
const SHOWN_ROWS: usize = HALO_TILE_ROWS + 1;

const _: () = assert!(MIN_BAND_TILE_ROWS >= SHOWN_ROWS);

/// What a band tells the others at the end of an exchange period. The band writes it before the
/// barrier that ends the period and the others read it after; it is written again only after the
/// next barrier (reports alternate by period parity). The barrier orders every access, so relaxed
/// atomics do, and no worker waits on a lock or moves a lock's cache line at the exchange.
struct Report {
    /// Pixels deleted from the band's own rows in each iteration of the period.
    deleted: [AtomicUsize; ITERATIONS_PER_EXCHANGE],
    /// The band's first and last [`SHOWN_ROWS`] own tile rows, outermost first.
    top: [EdgeRow; SHOWN_ROWS],
    bottom: [EdgeRow; SHOWN_ROWS],
}

/// An own tile row of a band, as its neighbour needs it.
struct EdgeRow {
    /// Whether the row changed in the period: a neighbour whose copy of it did not change either
    /// skips it. Late in a thick mask's thinning most edge rows are settled.
    changed: AtomicBool,
    tiles: Vec<AtomicU64>,
}

impl Report {
    /// A report of edge rows of `edge_tiles` tiles.
    fn new(edge_tiles: usize) -> Self {
        let edge = || EdgeRow {
            changed: AtomicBool::new(true),
            tiles: (0..edge_tiles).map(|_| AtomicU64::new(0)).collect(),
        };
        Self {
            deleted: Default::default(),
            top: std::array::from_fn(|_| edge()),
            bottom: std::array::from_fn(|_| edge()),
        }
    }

    fn deleted(&self) -> [usize; ITERATIONS_PER_EXCHANGE] {
        std::array::from_fn(|j| self.deleted[j].load(Relaxed))
    }

    fn edges(&self, side: Side) -> &[EdgeRow; SHOWN_ROWS] {
        match side {
            Side::Above => &self.top,
            Side::Below => &self.bottom,
        }
    }
}

/// Thins `packed` into `out` with rule `R`, never deleting a border pixel if `FROZEN`.
fn run<R: Rule, const FROZEN: bool>(packed: &Packed, max_iter: Option<u32>, out: &RowsOut) {
    let (tile_rows, stride) = (packed.counts.len(), packed.stride);
    let workers = parallel::spmd_threads()
        .min(tile_rows / MIN_BAND_TILE_ROWS)
        .max(1);
    // The work follows the foreground, so bands of equal foreground keep the workers about
    // equally busy.
    let weights: Vec<u64> = packed.counts.iter().map(|n| n + 1).collect();
    let ranges = parallel::balanced_bands(&weights, workers, MIN_BAND_TILE_ROWS);
    let last = ranges.len() - 1;
    let groups = Groups::new(stride);
    let border = FROZEN.then(|| Border::new(packed));
    // A lone band has nobody to exchange with, and stops after the first idle iteration.
    let per_exchange = if last > 0 { ITERATIONS_PER_EXCHANGE } else { 1 };

    let image = &packed.tiles;
    // (A lone band shows nobody any rows.)
    let shown = if last > 0 { stride } else { 0 };
    let reports: Vec<[Report; 2]> = ranges
        .iter()
        .map(|_| [Report::new(shown), Report::new(shown)])
        .collect();

    parallel::spmd(ranges.len(), |w, barrier| {
        let mut band = Band::new(image, ranges[w].clone(), w > 0, w < last, groups);
        let (mut iterations, mut period) = (0, 0);
        loop {
            let todo = max_iter.map_or(per_exchange, |m| {
                per_exchange.min((m as usize).saturating_sub(iterations))
            });
            if todo == 0 {
                break;
            }
            let mut deleted = [0; ITERATIONS_PER_EXCHANGE];
            for gone in &mut deleted[..todo] {
                *gone = band.iterate::<R, FROZEN>(border.as_ref());
            }
            let slot = period % 2;
            band.report(&reports[w][slot], slot, deleted);
            barrier.wait();
            iterations += todo;
            // Every worker reads the same reports, so all stop after the same period. An
            // iteration that deleted nothing anywhere left a fixed point, which the later ones
            // of its period kept.
            let deleted: Vec<_> = reports.iter().map(|r| r[slot].deleted()).collect();
            if (0..todo).any(|j| deleted.iter().all(|band| band[j] == 0)) {
                break;
            }
            if w > 0 {
                band.take_edge(Side::Above, reports[w - 1][slot].edges(Side::Below));
            }
            if w < last {
                band.take_edge(Side::Below, reports[w + 1][slot].edges(Side::Above));
            }
            period += 1;
        }
        // SAFETY: the bands' own rows partition the image's tile rows, one band to each worker.
        unsafe { out.write(band.own.clone(), &band.tiles, stride) };
    });
}

/// The end of a band that faces a neighbour.
#[derive(Clone, Copy)]
enum Side {
    Above,
    Below,
}

/// One worker's copy of the image, of which it sweeps its own tile rows and the halo rows on each
/// side with a neighbour. Rows are padded rows of the image (image tile row `t` is row `t + 1`).
struct Band {
    /// The rows swept: the halo above (if any), the own rows, the halo below.
    swept: Range<usize>,
    own: Range<usize>,
    groups: Groups,
    tiles: Vec<u64>,
    /// Per sub-iteration, per row, the tiles to judge.
    dirty: [Vec<Mask>; 2],
    /// `(tile, deletions)` of the tile row being judged, and of the row above, not yet applied.
    judged: Vec<(usize, u64)>,
    pending: Vec<(usize, u64)>,
    /// Reports written so far, plus one; per row, the value it had when the row last changed.
    epoch: u32,
    stamps: Vec<u32>,
    /// Per report slot and side, per edge row: the row it holds and the epoch it was written at.
    sent: [[[(usize, u32); SHOWN_ROWS]; 2]; 2],
}

impl Band {
    /// The band that owns image tile rows `own` of the padded `tiles`.
    fn new(
        tiles: &[u64],
        own: Range<usize>,
        halo_above: bool,
        halo_below: bool,
        groups: Groups,
    ) -> Self {
        let (s, n) = (groups.stride, tiles.len() / groups.stride);
        let own = own.start + 1..own.end + 1;
        let halo = |neighbour: bool| if neighbour { HALO_TILE_ROWS } else { 0 };
        let swept = own.start - halo(halo_above)..own.end + halo(halo_below);
        // The swept rows and the frozen ones around them; a row is copied in before any other
        // is read.
        let mut copy = vec![0; tiles.len()];
        let read = (swept.start - 1) * s..(swept.end + 1) * s;
        copy[read.clone()].copy_from_slice(&tiles[read]);
        Self {
            swept,
            own,
            groups,
            tiles: copy,
            dirty: [vec![groups.all; n], vec![groups.all; n]],
            judged: Vec::with_capacity(groups.stride),
            pending: Vec::with_capacity(groups.stride),
            epoch: 1,
            stamps: vec![0; n],
            sent: [[[(usize::MAX, 0); SHOWN_ROWS]; 2]; 2],
        }
    }

    /// Whether the band has a neighbour at `side`.
    fn faces(&self, side: Side) -> bool {
        match side {
            Side::Above => self.swept.start < self.own.start,
            Side::Below => self.own.end < self.swept.end,
        }
    }

    fn row(&self, r: usize) -> &[u64] {
        &self.tiles[r * self.groups.stride..(r + 1) * self.groups.stride]
    }

    fn row_mut(&mut self, r: usize) -> &mut [u64] {
        let s = self.groups.stride;
        &mut self.tiles[r * s..(r + 1) * s]
    }

    /// Publishes the period's deletions and the [`SHOWN_ROWS`] own rows at each end that face a
    /// neighbour into `report`, the one of parity `slot`. A row that slot holds already,
    /// unchanged since, is not copied again.
    fn report(&mut self, report: &Report, slot: usize, deleted: [usize; ITERATIONS_PER_EXCHANGE]) {
        for (to, gone) in report.deleted.iter().zip(deleted) {
            to.store(gone, Relaxed);
        }
        for side in [Side::Above, Side::Below] {
            if !self.faces(side) {
                continue;
            }
            for (p, edge) in report.edges(side).iter().enumerate() {
                let r = self.inward(side, p);
                edge.changed.store(self.stamps[r] == self.epoch, Relaxed);
                let sent = &mut self.sent[slot][side as usize][p];
                if sent.0 != r || self.stamps[r] > sent.1 {
                    *sent = (r, self.epoch);
                    for (to, &tile) in edge.tiles.iter().zip(self.row(r)) {
                        to.store(tile, Relaxed);
                    }
                }
            }
        }
        self.epoch += 1;
    }

    /// Own row `p` from the band's `side`, its own row at that end for 0.
    fn inward(&self, side: Side, p: usize) -> usize {
        match side {
            Side::Above => self.own.start + p,
            Side::Below => self.own.end - 1 - p,
        }
    }

    /// Row `p` from the band's `side`: its own row at that end for 0, then the halo rows, then
    /// the frozen row.
    fn outward(&self, side: Side, p: usize) -> usize {
        match side {
            Side::Above => self.own.start - p,
            Side::Below => self.own.end - 1 + p,
        }
    }

    /// Takes the true rows of the neighbour at `side` from its report's `edge` rows (its own rows
    /// from the seam on): the halo rows and the frozen row beyond them.
    fn take_edge(&mut self, side: Side, edge: &[EdgeRow; SHOWN_ROWS]) {
        // The halo rows' marks hold for the rows as they were, so a halo tile is judged again if
        // a tile of its 3x3 block changed. (The own rows need no marks: the halo's pixel row next
        // to them was exact.) A row that neither band changed in the period was exact after the
        // last exchange and still is (the halo rows and the frozen row are the neighbour's rows
        // of the same index).
        let groups = self.groups;
        let mut changed = Mask::default();
        for (j, truth) in edge.iter().enumerate() {
            let r = self.outward(side, j + 1);
            let swept_here = self.stamps[r] + 1 >= self.epoch;
            if !swept_here && !truth.changed.load(Relaxed) {
                continue;
            }
            for (k, (tile, true_tile)) in self.row_mut(r).iter_mut().zip(&truth.tiles).enumerate() {
                let true_tile = true_tile.load(Relaxed);
                if *tile != true_tile {
                    *tile = true_tile;
                    groups.touch(k, &mut changed);
                }
            }
        }
        for p in 1..=HALO_TILE_ROWS {
            let r = self.outward(side, p);
            for dirty in &mut self.dirty {
                dirty[r].or(changed);
            }
        }
    }

    /// One iteration of rule `R`: its two sub-iterations ([`Band::sweep`]).
    fn iterate<R: Rule, const FROZEN: bool>(&mut self, border: Option<&Border>) -> usize {
        self.sweep::<FROZEN>(0, R::first, border) + self.sweep::<FROZEN>(1, R::second, border)
    }

    /// One sub-iteration over the swept rows: judges the dirty tiles of every row against the
    /// rows as the sub-iteration found them, deletes, and marks the tiles each deletion reaches
    /// dirty. Returns the number of pixels deleted from the own rows.
    fn sweep<const FROZEN: bool>(
        &mut self,
        sub: usize,
        rule: impl Fn(Neighbours) -> u64,
        border: Option<&Border>,
    ) -> usize {
        let (s, groups) = (self.groups.stride, self.groups);
        let other = 1 - sub;
        let mut deleted = 0;
        // The tiles that the row above's deletions make dirty in this row for this sweep: they
        // are for the next time, as this row is judged on the image before them.
        let mut carry = Mask::default();
        for r in self.swept.clone() {
            let todo = std::mem::replace(&mut self.dirty[sub][r], carry);
            carry = Mask::default();
            self.judged.clear();
            if !todo.is_empty() {
                let up = &self.tiles[(r - 1) * s..r * s];
                let mid = &self.tiles[r * s..(r + 1) * s];
                let down = &self.tiles[(r + 1) * s..(r + 2) * s];
                let movable_row = border.map_or(!0, |b| b.rows[r - 1]);
                let mut judge = |k: usize| {
                    if mid[k] != 0 {
                        let mut gone = mid[k] & rule(neighbours(up, mid, down, k));
                        if FROZEN {
                            gone &= movable_row & border.map_or(!0, |b| b.cols[k]);
                        }
                        if gone != 0 {
                            self.judged.push((k, gone));
                        }
                    }
                };
                todo.for_each(|b| {
                    // (One tile per bit, as in all but very wide images, spares the loop.)
                    if groups.shift == 0 {
                        judge(b);
                    } else {
                        groups.tiles(b).for_each(&mut judge);
                    }
                });
            }
            if r > self.swept.start {
                self.apply_pending(r - 1);
            }
            std::mem::swap(&mut self.pending, &mut self.judged);
            if self.pending.is_empty() {
                continue;
            }
            let mut reached = [Mask::default(); 3];
            let mut gone_here = 0;
            for &(k, gone) in &self.pending {
                gone_here += gone.count_ones() as usize;
                groups.reach(k, gone, &mut reached);
            }
            if self.own.contains(&r) {
                deleted += gone_here;
            }
            let [up, here, down] = reached;
            // Judged again: in the other sub-iteration every tile reached, in this one the rows
            // above and at the change next time, and the row below (not yet judged) next time.
            // (Marks on the frozen rows are overwritten when a row enters the swept ones.)
            self.dirty[sub][r - 1].or(up);
            self.dirty[other][r - 1].or(up);
            self.dirty[sub][r].or(here);
            self.dirty[other][r].or(here);
            self.dirty[other][r + 1].or(down);
            carry = down;
        }
        self.apply_pending(self.swept.end - 1);
        self.pending.clear();
        deleted
    }

    /// Clears the pending deletions from row `r`, and stamps it as changed if any.
    fn apply_pending(&mut self, r: usize) {
        if self.pending.is_empty() {
            return;
        }
        let row = &mut self.tiles[r * self.groups.stride..(r + 1) * self.groups.stride];
        for &(k, gone) in &self.pending {
            row[k] &= !gone;
        }
        self.stamps[r] = self.epoch;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, random_image, render, test_rng};

    #[test]
    fn groups_cover_every_image_tile_once() {
        for stride in [3, 22, 256, 257, 258, 600] {
            let g = Groups::new(stride);
            let tiles: Vec<usize> = (0..256).flat_map(|b| g.tiles(b)).collect();
            assert_eq!(
                tiles,
                (1..stride - 1).collect::<Vec<_>>(),
                "stride {stride}"
            );
            let mut all = Mask::default();
            tiles.iter().for_each(|&k| all.set(k >> g.shift, true));
            assert_eq!(all, g.all);
        }
    }

    #[test]
    fn nonzero_bits_puts_the_first_byte_lowest() {
        let bits = |bytes: [u8; 8]| nonzero_bits(u64::from_le_bytes(bytes));
        assert_eq!(bits([1, 0, 0, 0, 0, 0, 0, 0]), 1);
        assert_eq!(bits([0, 0, 0, 0, 0, 0, 0, 1]), 0x80);
        assert_eq!(bits([1, 1, 0, 1, 0, 0, 1, 1]), 0b1100_1011);
        assert_eq!(bits([0x80, 0x7f, 0, 0xff, 0, 0, 2, 0x81]), 0b1100_1011);
        assert_eq!(bits([0xff; 8]), 0xff);
        for (b, spread) in SPREAD.iter().enumerate() {
            assert_eq!(bits(spread.to_le_bytes()), b as u64);
            // Any non-zero byte counts, whatever its bits (and no byte's carry reaches the next).
            let scaled = spread.to_le_bytes().map(|v| v * (b as u8 | 1));
            assert_eq!(bits(scaled), b as u64);
        }
    }

    #[test]
    fn packing_round_trips_at_every_size() {
        for (rows, cols) in [
            (1, 1),
            (9, 7),
            (8, 64),
            (17, 65),
            (30, 130),
            (5, 25),
            (11, 47),
        ] {
            let image = random_image(&mut test_rng(cols as u64), rows, cols, 5);
            let packed = Packed::from_image(&image);
            let counts = &packed.counts;
            let expected: Vec<u64> = (0..rows.div_ceil(8))
                .map(|ty| {
                    (8 * ty..(8 * ty + 8).min(rows))
                        .flat_map(|y| image.row(y).iter().map(|&v| u64::from(v)))
                        .sum()
                })
                .collect();
            assert_eq!(counts, &expected);
            let mut back = image.scratch_like();
            back.data.fill(0);
            let all = 1..packed.counts.len() + 1;
            // SAFETY: one thread writes.
            unsafe { RowsOut::of_image(&mut back).write(all, &packed.tiles, packed.stride) };
            assert_eq!(render(&back), render(&image), "{rows}x{cols}");
        }
    }

    #[test]
    fn neighbour_planes_cross_tile_edges() {
        // Pixel (8, 8) is the top-left pixel of tile (1, 1): its neighbours lie in four tiles.
        let mut art = vec![vec!['.'; 20]; 20];
        for (y, x) in [
            (7, 7),
            (7, 8),
            (7, 9),
            (8, 9),
            (9, 9),
            (9, 8),
            (9, 7),
            (8, 7),
        ] {
            art[y][x] = '#';
        }
        let text: Vec<String> = art.iter().map(|r| r.iter().collect()).collect();
        let packed = Packed::from_image(&parse(&text.join("\n")));
        let s = packed.stride;
        let row = |ty: usize| &packed.tiles[(ty + 1) * s..(ty + 2) * s];
        let x = neighbours(row(0), row(1), row(2), 2);
        for plane in [x.nw, x.n, x.ne, x.e, x.se, x.s, x.sw, x.w] {
            assert_eq!(plane & 1, 1, "{x:?}");
        }
        // Pixel (8, 9) has the ring's pixels above and below, and itself to the west.
        assert_eq!((x.n >> 1 & 1, x.s >> 1 & 1, x.w >> 1 & 1), (1, 1, 0));
    }

    #[test]
    fn a_deletion_reaches_the_tiles_beside_its_pixel() {
        let g = Groups::new(10);
        let bits = |m: Mask| {
            let mut v = Vec::new();
            m.for_each(|b| v.push(b));
            v
        };
        let reach = |gone| {
            let mut masks = [Mask::default(); 3];
            g.reach(4, gone, &mut masks);
            masks.map(bits)
        };
        assert_eq!(reach(1 << 27), [vec![], vec![4], vec![]], "inner pixel");
        assert_eq!(
            reach(1),
            [vec![3, 4], vec![3, 4], vec![]],
            "top-left corner"
        );
        assert_eq!(
            reach(1 << 63),
            [vec![], vec![4, 5], vec![4, 5]],
            "bottom-right"
        );
        assert_eq!(reach(1 << 15), [vec![], vec![4, 5], vec![]], "east side");
    }

    /// A period of rule `R` on band `own` alone, its frozen rows scrambled before every
    /// sub-iteration: the pixels of its own rows, and those of one band thinning the whole image.
    fn period_alone<R: Rule>(image: &BinaryImage, own: Range<usize>, seed: u64) -> [Vec<u8>; 2] {
        let packed = Packed::from_image(image);
        let mut next = test_rng(seed);
        let mut scramble = |band: &mut Band| {
            for r in [band.swept.start - 1, band.swept.end] {
                let row = band.row_mut(r);
                let last = row.len() - 1;
                for tile in &mut row[1..last] {
                    *tile = next(1 << 31) | next(1 << 31) << 31 | next(4) << 62;
                }
            }
        };
        let mut band = Band::new(
            &packed.tiles,
            own.clone(),
            true,
            true,
            Groups::new(packed.stride),
        );
        for _ in 0..ITERATIONS_PER_EXCHANGE {
            scramble(&mut band);
            band.sweep::<false>(0, R::first, None);
            scramble(&mut band);
            band.sweep::<false>(1, R::second, None);
        }
        let (mut alone, mut whole) = (image.clone(), image.clone());
        // SAFETY: one thread writes.
        unsafe {
            RowsOut::of_image(&mut alone).write(band.own.clone(), &band.tiles, packed.stride)
        };
        let iterations = Some(ITERATIONS_PER_EXCHANGE as u32);
        let out = RowsOut::of_image(&mut whole);
        parallel::run(1, || run::<R, false>(&packed, iterations, &out));
        let pixels = |img: &BinaryImage| -> Vec<u8> {
            (8 * own.start..8 * own.end)
                .flat_map(|y| img.row(y).to_vec())
                .collect()
        };
        [pixels(&alone), pixels(&whole)]
    }

    /// What the exchanges rest on: after a period a band's own rows are exact whatever the rows
    /// beyond its halo did meanwhile, on noise (where verdicts depend on each other most) as on
    /// branches. The bound in [`HALO_TILE_ROWS`] is the guarantee; these images reach it less
    /// fast (with a one-row halo they first fail at eight iterations a period, not five).
    #[test]
    fn a_period_keeps_the_own_rows_exact_whatever_lies_beyond_the_halo() {
        let mut images = Vec::new();
        let mut next = test_rng(1);
        for tenths in [3, 5, 7, 9] {
            images.push(random_image(&mut next, 120, 70, tenths));
        }
        for seed in [2, 5] {
            let scene = crate::synth::branch_scene(120, 70, 2, 0.6, seed);
            images.push(BinaryImage::from_view(scene.view()).unwrap());
        }
        for (i, image) in images.iter().enumerate() {
            let own = 3..image.rows.div_ceil(8) - 3;
            for seed in 0..4 {
                let periods = [
                    period_alone::<Zhang>(image, own.clone(), seed),
                    period_alone::<GuoHall>(image, own.clone(), seed),
                    period_alone::<ZhangSuen1984>(image, own.clone(), seed),
                    period_alone::<OpenCvGuoHall>(image, own.clone(), seed),
                ];
                for (rule, [band, whole]) in periods.iter().enumerate() {
                    assert!(band == whole, "image {i}, rule {rule}, scramble {seed}");
                }
            }
        }
    }

    /// Deletes the first foreground pixel of row `r` of `band`, as a sweep would.
    fn erase_one(band: &mut Band, r: usize) {
        let row = band.row(r);
        let k = row.iter().position(|&t| t != 0).expect("a foreground tile");
        band.pending = vec![(k, row[k] & row[k].wrapping_neg())];
        band.apply_pending(r);
        band.pending.clear();
    }

    /// Two bands either side of tile row 10 of a random image, and their two report slots each.
    fn two_bands() -> (Band, Band, [[Report; 2]; 2]) {
        let packed = Packed::from_image(&random_image(&mut test_rng(4), 160, 40, 8));
        let groups = Groups::new(packed.stride);
        let report = || [Report::new(packed.stride), Report::new(packed.stride)];
        (
            Band::new(&packed.tiles, 0..10, false, true, groups),
            Band::new(&packed.tiles, 10..20, true, false, groups),
            [report(), report()],
        )
    }

    /// One exchange as `run` makes it; then checks that each band's halo and frozen rows equal
    /// their owner's.
    fn exchange([above, below]: [&mut Band; 2], reports: &[[Report; 2]; 2], period: usize) {
        let slot = period % 2;
        above.report(&reports[0][slot], slot, [1; ITERATIONS_PER_EXCHANGE]);
        below.report(&reports[1][slot], slot, [1; ITERATIONS_PER_EXCHANGE]);
        above.take_edge(Side::Below, reports[1][slot].edges(Side::Above));
        below.take_edge(Side::Above, reports[0][slot].edges(Side::Below));
        let seam = below.own.start;
        assert_eq!(above.own.end, seam);
        for r in seam - SHOWN_ROWS..seam {
            assert_eq!(below.row(r), above.row(r), "period {period}, row {r} below");
        }
        for r in seam..seam + SHOWN_ROWS {
            assert_eq!(above.row(r), below.row(r), "period {period}, row {r} above");
        }
    }

    /// The skipped rows are the unchanged ones: after a period in which only the band changed its
    /// halo row, only its neighbour changed the rows the band copies, or nobody changed anything,
    /// an exchange leaves every halo and frozen row equal to its owner's row.
    #[test]
    fn an_exchange_restores_every_row_that_either_band_changed() {
        let (mut above, mut below, reports) = two_bands();
        let seam = below.own.start;
        // Per period, the pixel deleted: by which band (above?) and in which row.
        let changes = [
            Some((false, seam - 1)),
            Some((true, seam - 1)),
            Some((true, seam - 2)),
            None,
        ];
        for (period, change) in changes.into_iter().enumerate() {
            match change {
                Some((true, r)) => erase_one(&mut above, r),
                Some((false, r)) => erase_one(&mut below, r),
                None => {}
            }
            exchange([&mut above, &mut below], &reports, period);
        }
    }

    /// Several bands exchange rows only every few iterations: stopped after any number of
    /// iterations, on shapes thick enough to keep peeling across band edges for many periods,
    /// they equal one band.
    #[test]
    fn bands_equal_one_band_after_every_iteration() {
        // Bands meet at barriers: a deadlock fails the test instead of hanging it.
        let checked = parallel::finishes_within(300, || {
            let mut checked = 0;
            let mut images = Vec::new();
            for seed in [2, 5] {
                let scene = crate::synth::branch_scene(300, 90, 2, 0.6, seed);
                images.push(BinaryImage::from_view(scene.view()).unwrap());
            }
            let mut next = test_rng(11);
            let mut blobs = BinaryImage::zeros(260, 70).unwrap();
            for _ in 0..6 {
                let (cy, cx, r) = (next(260) as i64, next(70) as i64, 8 + next(30) as i64);
                for y in 0..260i64 {
                    for x in 0..70i64 {
                        if (y - cy).pow(2) + (x - cx).pow(2) <= r * r {
                            blobs.row_mut(y as usize)[x as usize] = 1;
                        }
                    }
                }
            }
            images.push(blobs);
            // Nearly all foreground in the first tile row: bands of equal weight would leave it
            // alone.
            let mut top_heavy = BinaryImage::zeros(64, 24).unwrap();
            for y in 0..64 {
                let row = top_heavy.row_mut(y);
                if y < 10 {
                    row.fill(1);
                } else {
                    row[5..7].fill(1);
                }
            }
            images.push(top_heavy);
            let methods = [
                Method::Zhang,
                Method::GuoHall,
                Method::OpenCvZhangSuen,
                Method::OpenCvGuoHall,
            ];
            for (i, image) in images.iter().enumerate() {
                for method in methods {
                    for max_iter in (1..=19).map(Some).chain([None]) {
                        let thinned = |threads| {
                            let packed = Packed::from_image(image);
                            let mut got = image.clone();
                            let out = RowsOut::of_image(&mut got);
                            parallel::run(threads, || thin_packed(&packed, method, max_iter, &out));
                            got
                        };
                        let serial = thinned(1);
                        for threads in [2, 3, 4] {
                            assert!(
                                thinned(threads) == serial,
                                "image {i}, {method:?}, {max_iter:?} iterations, {threads} threads"
                            );
                            checked += 1;
                        }
                    }
                }
            }
            checked
        });
        assert_eq!(checked, 4 * 4 * 20 * 3, "images, methods, limits, threads");
    }

    #[test]
    fn thinning_a_view_equals_thinning_its_byte_image() {
        use ndarray::{s, Array2};
        let mut next = test_rng(3);
        let methods = [
            Method::Zhang,
            Method::GuoHall,
            Method::OpenCvZhangSuen,
            Method::OpenCvGuoHall,
        ];
        // Widths around the sixteen-column chunks of the packing.
        for (rows, cols) in [
            (1, 1),
            (9, 7),
            (8, 15),
            (16, 16),
            (17, 17),
            (23, 24),
            (30, 41),
        ] {
            let image = random_image(&mut next, rows, cols, 6);
            // Any non-zero byte is foreground, not only 1.
            let bytes = Array2::from_shape_fn((rows, cols), |(y, x)| {
                image.row(y)[x] * (1 + next(255) as u8)
            });
            let strided = {
                let mut wide = Array2::from_elem((rows, 2 * cols), 9u8);
                wide.slice_mut(s![.., ..;2]).assign(&bytes);
                wide
            };
            let transposed = bytes.t().as_standard_layout().into_owned();
            for method in methods {
                let mut expected = image.clone();
                thin(&mut expected, method, None);
                let expected = expected.into_array();
                for view in [bytes.view(), strided.slice(s![.., ..;2]), transposed.t()] {
                    let got = thin_view(view, method, None).unwrap();
                    assert_eq!(got, expected, "{rows}x{cols} {method:?}");
                }
            }
        }
    }
}
