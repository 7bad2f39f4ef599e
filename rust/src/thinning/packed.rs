//! Tile-parallel thinning: the image packed into 8x8-pixel tiles of one word each, and each
//! sub-iteration's rule evaluated as boolean logic on whole tiles ([`super::rules`]).
//!
//! Both algorithms are synchronous (every pixel is judged on the image as the sub-iteration found
//! it), so the result does not depend on the order of evaluation or the thread count. Five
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
//!   band reports its deletions, its time and its boundary rows, and after a barrier every
//!   worker takes its halo's true rows from its neighbours, skipping those that neither side
//!   changed; the reports are atomics, so nobody waits on a lock. Thick masks take hundreds of
//!   sub-iterations of a few microseconds each, and at a barrier after each one every worker
//!   waits for that sub-iteration's slowest.
//! - **Rows move to the idler band.** Bands start with equal foreground, but the work ends where
//!   the thickest shapes are and swings between the bands from period to period, and a vCPU of
//!   this VM can run slower than the other for seconds. At each exchange a band more than an
//!   eighth slower than its neighbour gives it up to [`MAX_ROW_MOVE`] rows: as many as even out
//!   the period's times, if each row took the band's time in proportion to the tiles judged in
//!   it (a row's work changes little from one period to the next: a contour moves four pixels).
//!   The giver shows the rows, with their dirty marks, after a second barrier that only periods
//!   with moves take, so the reports carry just the halo and frozen rows otherwise.

use std::borrow::Cow;
use std::marker::PhantomData;
use std::mem::MaybeUninit;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicUsize, Ordering::Relaxed};
use std::sync::OnceLock;
use std::time::Instant;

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
    thin_balanced(packed, method, max_iter, even_times, out);
}

/// [`thin_packed`], with `balance` choosing which way rows move between bands.
fn thin_balanced(
    packed: &Packed,
    method: Method,
    max_iter: Option<u32>,
    balance: Balance,
    out: &RowsOut,
) {
    // (`FROZEN` is `method.frozen_border()`, as a constant for the inner loop.)
    match method {
        Method::Zhang => run::<Zhang, false>(packed, max_iter, balance, out),
        Method::GuoHall => run::<GuoHall, false>(packed, max_iter, balance, out),
        Method::OpenCvZhangSuen => run::<ZhangSuen1984, true>(packed, max_iter, balance, out),
        Method::OpenCvGuoHall => run::<OpenCvGuoHall, true>(packed, max_iter, balance, out),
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

    #[inline(always)]
    fn count(self) -> u32 {
        self.0.iter().map(|word| word.count_ones()).sum()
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

/// Most rows that change hands at one seam in one exchange. The work of a thick mask swings
/// between two bands by a few rows' worth in a period; one row per exchange followed too
/// slowly.
const MAX_ROW_MOVE: usize = 8;

/// Own rows a band shows each neighbour at every exchange: the neighbour's halo and frozen row.
const SHOWN_ROWS: usize = HALO_TILE_ROWS + 1;

/// Own rows a band may show a neighbour at an exchange: up to [`MAX_ROW_MOVE`] that change
/// hands, then the neighbour's halo and frozen row beyond them.
const EDGE_ROWS: usize = MAX_ROW_MOVE + SHOWN_ROWS;
const _: () = assert!(MIN_BAND_TILE_ROWS >= SHOWN_ROWS);

/// How a band's exchange period went.
struct Load<'a> {
    /// Pixels deleted from the band's own rows in each iteration of the period.
    deleted: [usize; ITERATIONS_PER_EXCHANGE],
    /// Per own row, top first: the tiles judged in the period's counted iteration.
    work: &'a [AtomicU32],
    /// Time the band's sweeps took.
    nanos: u64,
}

impl Load<'_> {
    fn rows(&self) -> usize {
        self.work.len()
    }

    /// The work of the own rows, from the seam at `side` inwards.
    fn work_from(&self, side: Side) -> impl Iterator<Item = u64> + '_ {
        let n = self.work.len();
        (0..n).map(move |i| {
            let r = match side {
                Side::Above => i,
                Side::Below => n - 1 - i,
            };
            u64::from(self.work[r].load(Relaxed))
        })
    }

    /// Rows the band can give at each end, keeping at least [`MIN_BAND_TILE_ROWS`]; its edge
    /// rows hold them and the rows beyond that the neighbour needs.
    fn can_give(&self) -> isize {
        let rows = self.rows().saturating_sub(MIN_BAND_TILE_ROWS) / 2;
        rows.min(MAX_ROW_MOVE) as isize
    }
}

/// What a band tells the others at the end of an exchange period. The band writes it before the
/// barrier that ends the period and the others read it after; it is written again only after the
/// next barrier (reports alternate by period parity). The barrier orders every access, so relaxed
/// atomics do, and no worker waits on a lock or moves a lock's cache line at the exchange.
struct Report {
    deleted: [AtomicUsize; ITERATIONS_PER_EXCHANGE],
    rows: AtomicUsize,
    /// Per own row, top first (room for every tile row): [`Load::work`].
    work: Vec<AtomicU32>,
    nanos: AtomicU64,
    /// The band's first and last own tile rows, outermost first: [`SHOWN_ROWS`] of them, and
    /// those a neighbour takes over with their marks, once the moves are known.
    top: [EdgeRow; EDGE_ROWS],
    bottom: [EdgeRow; EDGE_ROWS],
}

/// An own tile row of a band, as its neighbour needs it.
struct EdgeRow {
    /// Whether the row changed in the period: a neighbour whose copy of it did not change either
    /// skips it. Late in a thick mask's thinning most edge rows are settled.
    changed: AtomicBool,
    tiles: Vec<AtomicU64>,
    /// The row's dirty tiles per sub-iteration, for a neighbour that takes the row over.
    dirty: [[AtomicU64; 4]; 2],
}

impl Report {
    /// A report of edge rows of `edge_tiles` tiles, with room for the work of `tile_rows` rows.
    fn new(edge_tiles: usize, tile_rows: usize) -> Self {
        let edge = || EdgeRow {
            changed: AtomicBool::new(true),
            tiles: (0..edge_tiles).map(|_| AtomicU64::new(0)).collect(),
            dirty: Default::default(),
        };
        Self {
            deleted: Default::default(),
            rows: AtomicUsize::new(0),
            work: (0..tile_rows).map(|_| AtomicU32::new(0)).collect(),
            nanos: AtomicU64::new(0),
            top: std::array::from_fn(|_| edge()),
            bottom: std::array::from_fn(|_| edge()),
        }
    }

    fn load(&self) -> Load<'_> {
        Load {
            deleted: std::array::from_fn(|j| self.deleted[j].load(Relaxed)),
            work: &self.work[..self.rows.load(Relaxed)],
            nanos: self.nanos.load(Relaxed),
        }
    }

    fn edges(&self, side: Side) -> &[EdgeRow; EDGE_ROWS] {
        match side {
            Side::Above => &self.top,
            Side::Below => &self.bottom,
        }
    }
}

/// From the loads of two neighbouring bands, how many of its last rows the band above should
/// give the band below (negative: how many of its first rows the band below should give).
type Balance = fn(&Load, &Load) -> isize;

/// Moves rows from the slower band, if it was more than an eighth slower, to even out the two
/// bands' times, each row taking its band's time in proportion to its judged tiles plus one (a
/// row with none still costs a pass). The tiles alone do not say it: in a trial that evened
/// them out, the two bands' times differed more than with one row moved per exchange.
fn even_times(above: &Load, below: &Load) -> isize {
    let (a, b) = (above.nanos, below.nanos);
    if a.abs_diff(b) <= a.max(b) / 8 {
        return 0;
    }
    let (giver, side, sign) = if a > b {
        (above, Side::Below, 1)
    } else {
        (below, Side::Above, -1)
    };
    let tiles = giver.work_from(side).sum::<u64>() + giver.rows() as u64;
    let per_tile = giver.nanos as f64 / tiles as f64;
    // Each row given moves its time from one side of the difference to the other; ties keep
    // the fewer moves.
    let mut excess = a.abs_diff(b) as f64;
    let (mut best, mut best_rows) = (excess, 0);
    for (rows, work) in (1..=MAX_ROW_MOVE as isize).zip(giver.work_from(side)) {
        excess -= 2.0 * per_tile * (work + 1) as f64;
        if excess.abs() < best {
            (best, best_rows) = (excess.abs(), rows);
        }
        if excess <= 0.0 {
            break;
        }
    }
    sign * best_rows
}

/// What `balance` wants, as far as the giving band can give (it may give rows at each end in the
/// same exchange). Both neighbours decide from the same two loads.
fn row_moves(above: &Load, below: &Load, balance: Balance) -> isize {
    balance(above, below).clamp(-below.can_give(), above.can_give())
}

/// Thins `packed` into `out` with rule `R`, never deleting a border pixel if `FROZEN`.
fn run<R: Rule, const FROZEN: bool>(
    packed: &Packed,
    max_iter: Option<u32>,
    balance: Balance,
    out: &RowsOut,
) {
    let (tile_rows, stride) = (packed.counts.len(), packed.stride);
    let workers = parallel::spmd_threads()
        .min(tile_rows / MIN_BAND_TILE_ROWS)
        .max(1);
    // The work follows the foreground, so bands of equal foreground start the workers equally
    // busy; rows then move to where the work is as it concentrates.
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
        .map(|_| [Report::new(shown, tile_rows), Report::new(shown, tile_rows)])
        .collect();

    let done: Vec<OnceLock<Band>> = ranges.iter().map(|_| OnceLock::new()).collect();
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
            let start = Instant::now();
            let mut deleted = [0; ITERATIONS_PER_EXCHANGE];
            for (j, gone) in deleted[..todo].iter_mut().enumerate() {
                // The balance needs to know where the work lies, and one iteration a period
                // shows it (counting in every sweep made the sweeps 1.5 % slower).
                *gone = if last > 0 && j + 1 == todo {
                    band.iterate::<R, FROZEN, true>(border.as_ref())
                } else {
                    band.iterate::<R, FROZEN, false>(border.as_ref())
                };
            }
            let nanos = u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX);
            let slot = period % 2;
            band.report(&reports[w][slot], slot, deleted, nanos);
            barrier.wait();
            iterations += todo;
            // Every worker reads the same reports, so all stop after the same period. An
            // iteration that deleted nothing anywhere left a fixed point, which the later ones
            // of its period kept.
            let loads: Vec<Load> = reports.iter().map(|r| r[slot].load()).collect();
            if (0..todo).any(|j| loads.iter().all(|load| load.deleted[j] == 0)) {
                break;
            }
            // Per seam, the rows the band above gives the band below. Every worker knows them
            // all, so all meet again if any rows change hands, once the givers have shown them.
            let moves: Vec<isize> = (0..last)
                .map(|seam| row_moves(&loads[seam], &loads[seam + 1], balance))
                .collect();
            let above = if w > 0 { moves[w - 1] } else { 0 };
            let below = if w < last { moves[w] } else { 0 };
            if moves.iter().any(|&m| m != 0) {
                band.hand_over(&reports[w][slot], Side::Above, -above);
                band.hand_over(&reports[w][slot], Side::Below, below);
                barrier.wait();
            }
            if w > 0 {
                band.take_edge(Side::Above, reports[w - 1][slot].edges(Side::Below), above);
            }
            if w < last {
                band.take_edge(Side::Below, reports[w + 1][slot].edges(Side::Above), -below);
            }
            period += 1;
        }
        // Rows move, so the bands end up of any size: the result's rows are written in even
        // shares, each from the band that owns it, once all are done.
        done[w].get_or_init(|| band);
        barrier.wait();
        let bands = ranges.len();
        let share = 1 + tile_rows * w / bands..1 + tile_rows * (w + 1) / bands;
        for band in &done {
            let band = band.get().expect("every band is done after the barrier");
            let rows = band.own.start.max(share.start)..band.own.end.min(share.end);
            // SAFETY: the shares partition the image's tile rows, one to each worker.
            unsafe { out.write(rows, &band.tiles, stride) };
        }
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
    /// Per row, the tiles judged in the sweeps that count them since the last report.
    work: Vec<u32>,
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
            work: vec![0; n],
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

    /// Publishes the period's deletions, work and time, and the [`SHOWN_ROWS`] own rows at each
    /// end that face a neighbour, into `report`, the one of parity `slot`. A row that slot holds
    /// already, unchanged since, is not copied again.
    fn report(
        &mut self,
        report: &Report,
        slot: usize,
        deleted: [usize; ITERATIONS_PER_EXCHANGE],
        nanos: u64,
    ) {
        for (to, gone) in report.deleted.iter().zip(deleted) {
            to.store(gone, Relaxed);
        }
        report.nanos.store(nanos, Relaxed);
        report.rows.store(self.own.len(), Relaxed);
        if self.faces(Side::Above) || self.faces(Side::Below) {
            for (to, &work) in report.work.iter().zip(&self.work[self.own.clone()]) {
                to.store(work, Relaxed);
            }
            self.work.fill(0);
        }
        for side in [Side::Above, Side::Below] {
            if !self.faces(side) {
                continue;
            }
            for (p, edge) in report.edges(side)[..SHOWN_ROWS].iter().enumerate() {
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

    /// Shows the neighbour at `side`, in `report` (this exchange's), the rest of the rows it
    /// takes over when the band gives it `given` rows, and the marks of all it takes over. (A
    /// band keeps at least [`MIN_BAND_TILE_ROWS`] rows, so it has them: see [`Load::can_give`].)
    fn hand_over(&self, report: &Report, side: Side, given: isize) {
        let Ok(given @ 1..) = usize::try_from(given) else {
            return;
        };
        let edge = &report.edges(side)[..given + SHOWN_ROWS];
        for (p, row) in edge.iter().enumerate() {
            let r = self.inward(side, p);
            if p >= SHOWN_ROWS {
                for (to, &tile) in row.tiles.iter().zip(self.row(r)) {
                    to.store(tile, Relaxed);
                }
            }
            for (to, marks) in row.dirty.iter().zip(&self.dirty) {
                for (to, &word) in to.iter().zip(&marks[r].0) {
                    to.store(word, Relaxed);
                }
            }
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
    /// from the seam on), after `gained` rows (see [`row_moves`]) changed hands at that end (the
    /// neighbour handed them over, [`Band::hand_over`]).
    fn take_edge(&mut self, side: Side, edge: &[EdgeRow; EDGE_ROWS], gained: isize) {
        let old = self.own.clone();
        // Edge row `j`'s row: the `j`th beyond the seam as it was.
        let beyond = |j: usize| match side {
            Side::Above => old.start - 1 - j,
            Side::Below => old.end + j,
        };
        let (own, swept) = match side {
            Side::Above => (&mut self.own.start, &mut self.swept.start),
            Side::Below => (&mut self.own.end, &mut self.swept.end),
        };
        let grow = |end: &mut usize| match side {
            Side::Above => *end = end.wrapping_add_signed(-gained),
            Side::Below => *end = end.wrapping_add_signed(gained),
        };
        grow(own);
        grow(swept);
        let groups = self.groups;
        if let Ok(gained @ 1..) = usize::try_from(gained) {
            // The edge rows fill the gained rows, the halo and the frozen row. The neighbour swept
            // the gained and the halo rows as its own, exact rows, and the rows around them are
            // now the true ones here too, so its marks hold for them.
            for (j, truth) in edge[..gained + SHOWN_ROWS].iter().enumerate() {
                let r = beyond(j);
                for (tile, true_tile) in self.row_mut(r).iter_mut().zip(&truth.tiles) {
                    *tile = true_tile.load(Relaxed);
                }
                for (dirty, marks) in self.dirty.iter_mut().zip(&truth.dirty) {
                    dirty[r] = Mask(std::array::from_fn(|i| marks[i].load(Relaxed)));
                }
                // A gained row may be one the band reported before it gave it away: the report
                // slot that still holds that copy must not pass for current.
                if j < gained {
                    self.stamps[r] = self.epoch;
                }
            }
            return;
        }
        // Otherwise the halo rows' marks hold for the rows as they were, so a halo tile is judged
        // again if a tile of its 3x3 block changed. (The own rows need no marks: the halo's pixel
        // row next to them was exact.)
        // The edge rows fill the halo and frozen rows beyond the old seam; those before it, after
        // rows were given, are old own rows, exact.
        // A row that neither band changed in the period was exact after the last exchange and
        // still is (the halo rows and the frozen row are the neighbour's rows of the same index).
        let given = gained.unsigned_abs();
        let mut changed = Mask::default();
        let rows_beyond = SHOWN_ROWS.saturating_sub(given);
        for (j, truth) in edge[..rows_beyond].iter().enumerate() {
            let r = beyond(j);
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
    fn iterate<R: Rule, const FROZEN: bool, const COUNT: bool>(
        &mut self,
        border: Option<&Border>,
    ) -> usize {
        self.sweep::<FROZEN, COUNT>(0, R::first, border)
            + self.sweep::<FROZEN, COUNT>(1, R::second, border)
    }

    /// One sub-iteration over the swept rows: judges the dirty tiles of every row against the
    /// rows as the sub-iteration found them, deletes, and marks the tiles each deletion reaches
    /// dirty. Returns the number of pixels deleted from the own rows; adds the tiles judged to
    /// the rows' work if `COUNT`.
    fn sweep<const FROZEN: bool, const COUNT: bool>(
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
                if COUNT {
                    self.work[r] += todo.count();
                }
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
            band.sweep::<false, false>(0, R::first, None);
            scramble(&mut band);
            band.sweep::<false, false>(1, R::second, None);
        }
        let (mut alone, mut whole) = (image.clone(), image.clone());
        // SAFETY: one thread writes.
        unsafe {
            RowsOut::of_image(&mut alone).write(band.own.clone(), &band.tiles, packed.stride)
        };
        let iterations = Some(ITERATIONS_PER_EXCHANGE as u32);
        let out = RowsOut::of_image(&mut whole);
        parallel::run(1, || run::<R, false>(&packed, iterations, even_times, &out));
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
        let tile_rows = packed.counts.len();
        let report = || {
            [
                Report::new(packed.stride, tile_rows),
                Report::new(packed.stride, tile_rows),
            ]
        };
        (
            Band::new(&packed.tiles, 0..10, false, true, groups),
            Band::new(&packed.tiles, 10..20, true, false, groups),
            [report(), report()],
        )
    }

    /// One exchange as `run` makes it, with `moves` rows going from `above` to `below`; then
    /// checks that each band's halo and frozen rows equal their owner's.
    fn exchange(
        [above, below]: [&mut Band; 2],
        reports: &[[Report; 2]; 2],
        period: usize,
        moves: isize,
    ) {
        let slot = period % 2;
        above.report(&reports[0][slot], slot, [1; ITERATIONS_PER_EXCHANGE], 0);
        below.report(&reports[1][slot], slot, [1; ITERATIONS_PER_EXCHANGE], 0);
        above.hand_over(&reports[0][slot], Side::Below, moves);
        below.hand_over(&reports[1][slot], Side::Above, -moves);
        above.take_edge(Side::Below, reports[1][slot].edges(Side::Above), -moves);
        below.take_edge(Side::Above, reports[0][slot].edges(Side::Below), moves);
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
            exchange([&mut above, &mut below], &reports, period, 0);
        }
    }

    /// A row that comes back to a band is news, though the band did not sweep it: the report slot
    /// that holds the band's copy from before it gave the row away is stale.
    #[test]
    fn a_row_taken_back_is_reported_again() {
        for moved in [1, 2, MAX_ROW_MOVE] {
            let (mut above, mut below, reports) = two_bands();
            // `below` reports its first rows into slot 0, then gives them to `above`, which
            // changes the first of them and gives them back; then `above` changes its halo copy
            // of it, so it reads slot 0 again.
            let row = below.own.start;
            exchange([&mut above, &mut below], &reports, 0, -(moved as isize));
            erase_one(&mut above, row);
            exchange([&mut above, &mut below], &reports, 1, moved as isize);
            erase_one(&mut above, row);
            exchange([&mut above, &mut below], &reports, 2, 0);
        }
    }

    /// Moves up to [`MAX_ROW_MOVE`] rows either way at most exchanges, whatever the work.
    fn shuffled(above: &Load, below: &Load) -> isize {
        let choice = above.deleted[0] + 3 * below.deleted[1] + above.rows();
        [1, -1, 0, 3, -2, 8, -8][choice % 7]
    }

    /// Several bands exchange rows only every few iterations, and move rows between them: stopped
    /// after any number of iterations, on shapes thick enough to keep peeling across band edges
    /// for many periods, they equal one band.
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
                        let thinned = |threads, balance| {
                            let packed = Packed::from_image(image);
                            let mut got = image.clone();
                            let out = RowsOut::of_image(&mut got);
                            parallel::run(threads, || {
                                thin_balanced(&packed, method, max_iter, balance, &out)
                            });
                            got
                        };
                        let serial = thinned(1, even_times);
                        for threads in [2, 3, 4] {
                            for (name, balance) in [
                                ("even times", even_times as Balance),
                                ("shuffled", shuffled),
                            ] {
                                assert!(
                                    thinned(threads, balance) == serial,
                                    "image {i}, {method:?}, {max_iter:?} iterations, {threads} threads, {name}"
                                );
                                checked += 1;
                            }
                        }
                    }
                }
            }
            checked
        });
        assert_eq!(
            checked,
            4 * 4 * 20 * 3 * 2,
            "images, methods, limits, threads, balances"
        );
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
