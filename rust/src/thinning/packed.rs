//! Word-parallel thinning: the image packed 64 pixels to a word, and each sub-iteration's rule
//! evaluated as boolean logic on whole words ([`super::rules`]).
//!
//! Both algorithms are synchronous (every pixel is judged on the image as the sub-iteration found
//! it), so the result does not depend on the order of evaluation or the thread count. Three
//! things keep the work small:
//! - **Dirty words.** A word's verdict depends only on its 3x3 block of words, so a word is judged
//!   again only after a word of that block changed. Each row keeps, per sub-iteration, a mask of
//!   its words to judge (bit `k` for word `k`); a thick branch costs its contour's words per
//!   sub-iteration, not the image's.
//! - **In place.** Rows are swept top to bottom and each row's deletions are applied at once; the
//!   row below still needs the old row, so a changed row is first copied aside.
//! - **One barrier per sub-iteration.** Worker `w` owns a band of rows. Before each barrier it
//!   publishes its first and last rows and which of their words changed ("edges", one slot per
//!   sub-iteration parity); after it, each worker reads its neighbours' edges. A slot is written
//!   again two barriers later, when every reader is done with it.

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use super::rules::{GuoHall, Neighbours, OpenCvGuoHall, Rule, Zhang, ZhangSuen1984};
use super::Method;
use crate::image::BinaryImage;
use crate::parallel;

/// Bands of fewer rows than this cost more in synchronisation than they save.
const MIN_BAND_ROWS: usize = 32;

/// Thins `image` in place with `method`, up to `max_iter` full iterations (`None`: until an
/// iteration deletes nothing).
pub(super) fn thin(image: &mut BinaryImage, method: Method, max_iter: Option<u32>) {
    let (mut packed, counts) = Packed::pack(image);
    // (`FROZEN` is `method.frozen_border()`, as a constant for the inner loop.)
    match method {
        Method::Zhang => run::<Zhang, false>(&mut packed, &counts, max_iter),
        Method::GuoHall => run::<GuoHall, false>(&mut packed, &counts, max_iter),
        Method::OpenCvZhangSuen => run::<ZhangSuen1984, true>(&mut packed, &counts, max_iter),
        Method::OpenCvGuoHall => run::<OpenCvGuoHall, true>(&mut packed, &counts, max_iter),
    }
    packed.unpack_into(image);
}

/// A bit-packed image: pixel `(y, x)` is bit `x % 64` of word `1 + x / 64` of row `y + 1`. A zero
/// word pads every row on either side and a zero row lies above and below, so every word of the
/// image has its eight neighbour words.
struct Packed {
    rows: usize,
    cols: usize,
    /// Words per padded row.
    stride: usize,
    words: Vec<u64>,
}

/// Packs eight 0/1 bytes into the low eight bits, first byte lowest: every product term lands in
/// its own bit of the top byte, and none carries.
#[inline(always)]
fn pack8(bytes: [u8; 8]) -> u64 {
    u64::from_le_bytes(bytes).wrapping_mul(0x0102_0408_1020_4080) >> 56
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
    /// Packs `image` and counts each row's foreground (the weights of the thinning bands).
    fn pack(image: &BinaryImage) -> (Self, Vec<u64>) {
        let (rows, cols) = (image.rows, image.cols);
        let stride = cols.div_ceil(64) + 2;
        let mut words = vec![0u64; (rows + 2) * stride];
        let bands = parallel::row_bands(rows);
        let chunks: Vec<_> = words[stride..]
            .chunks_mut(parallel::BAND_ROWS * stride)
            .zip(bands)
            .collect();
        let counts = parallel::map(chunks, |(chunk, band)| {
            let mut counts = Vec::with_capacity(band.len());
            for (y, dst) in band.zip(chunk.chunks_mut(stride)) {
                let mut count = 0;
                for (word, src) in dst[1..].iter_mut().zip(image.row(y).chunks(64)) {
                    *word = pack_word(src);
                    count += u64::from(word.count_ones());
                }
                counts.push(count);
            }
            counts
        });
        let packed = Self {
            rows,
            cols,
            stride,
            words,
        };
        (packed, counts.concat())
    }

    /// Writes the packed pixels back into `image`'s bytes (its border stays background).
    fn unpack_into(&self, image: &mut BinaryImage) {
        let (stride, cols) = (self.stride, self.cols);
        parallel::for_each_row(&mut image.data, cols + 2, self.rows, |y, dst| {
            let row = &self.words[(y + 1) * stride + 1..(y + 2) * stride - 1];
            for (&word, dst) in row.iter().zip(dst.chunks_mut(64)) {
                unpack_word(word, dst);
            }
        });
    }
}

/// Up to 64 bytes of 0/1 as a word, first byte in bit 0.
fn pack_word(src: &[u8]) -> u64 {
    let mut chunks = src.chunks_exact(8);
    let mut word = 0;
    for (i, bytes) in (&mut chunks).enumerate() {
        word |= pack8(bytes.try_into().expect("8 bytes")) << (8 * i);
    }
    let rest = chunks.remainder();
    if !rest.is_empty() {
        let mut eight = [0u8; 8];
        eight[..rest.len()].copy_from_slice(rest);
        word |= pack8(eight) << (src.len() - rest.len());
    }
    word
}

/// Writes a word's low `dst.len()` (at most 64) bits into `dst` as 0/1 bytes.
fn unpack_word(word: u64, dst: &mut [u8]) {
    let byte = |i: usize| SPREAD[(word >> (8 * i)) as usize & 255].to_le_bytes();
    let full = dst.len() / 8;
    let mut chunks = dst.chunks_exact_mut(8);
    for (i, bytes) in (&mut chunks).enumerate() {
        bytes.copy_from_slice(&byte(i));
    }
    let rest = chunks.into_remainder();
    if !rest.is_empty() {
        rest.copy_from_slice(&byte(full)[..rest.len()]);
    }
}

/// The eight neighbour words of word `k` of `mid`, with `up` and `down` the rows around it.
#[inline(always)]
fn neighbours(up: &[u64], mid: &[u64], down: &[u64], k: usize) -> Neighbours {
    // Bit `i` of a row's west word is the pixel left of bit `i`: the word shifted up one bit,
    // with the top bit of the word before it.
    let west = |r: &[u64]| (r[k] << 1) | (r[k - 1] >> 63);
    let east = |r: &[u64]| (r[k] >> 1) | (r[k + 1] << 63);
    Neighbours {
        nw: west(up),
        n: up[k],
        ne: east(up),
        e: east(mid),
        se: east(down),
        s: down[k],
        sw: west(down),
        w: west(mid),
    }
}

/// A band's first and last rows and the masks of their words that changed, as of one barrier.
#[derive(Clone)]
struct Edges {
    first: Vec<u64>,
    last: Vec<u64>,
    first_changed: u64,
    last_changed: u64,
}

/// Thins `packed` with rule `R`, never deleting a border pixel if `FROZEN`; `counts` are the
/// rows' foreground pixels.
fn run<R: Rule, const FROZEN: bool>(packed: &mut Packed, counts: &[u64], max_iter: Option<u32>) {
    let (rows, stride) = (packed.rows, packed.stride);
    let workers = parallel::spmd_threads().min(rows / MIN_BAND_ROWS).max(1);
    // The work follows the foreground, so bands of equal foreground keep the workers equally busy.
    let weights: Vec<u64> = counts.iter().map(|n| n + 1).collect();
    let ranges = parallel::balanced_bands(&weights, workers);
    let groups = Groups::new(stride);
    let border = Border {
        last_row: rows - 1,
        movable: (0..stride)
            .map(|k| {
                let first = u64::from(k == 1);
                let last = if k == stride - 2 {
                    1 << ((packed.cols - 1) % 64)
                } else {
                    0
                };
                !(first | last)
            })
            .collect(),
    };

    let row = |y: usize| packed.words[(y + 1) * stride..(y + 2) * stride].to_vec();
    let edges: Vec<[Mutex<Edges>; 2]> = ranges
        .iter()
        .map(|band| {
            let now = Edges {
                first: row(band.start),
                last: row(band.end - 1),
                first_changed: 0,
                last_changed: 0,
            };
            [Mutex::new(now.clone()), Mutex::new(now)]
        })
        .collect();
    let bands: Vec<Mutex<Option<&mut [u64]>>> = split_bands(&mut packed.words, &ranges, stride)
        .into_iter()
        .map(|band| Mutex::new(Some(band)))
        .collect();
    // Deletions per iteration, by iteration parity: a worker reads an iteration's count after
    // its last barrier, while others may already be counting the next one.
    let deleted = [AtomicUsize::new(0), AtomicUsize::new(0)];

    parallel::spmd(ranges.len(), |w, barrier| {
        let mine = bands[w]
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
            .expect("each band is taken once");
        let n = ranges[w].len();
        let mut band = Band {
            rows: ranges[w].clone(),
            stride,
            groups,
            words: mine,
            dirty: [vec![groups.all; n], vec![groups.all; n]],
            above: vec![0; stride],
            below: vec![0; stride],
            judged: Vec::with_capacity(stride),
            pending: Vec::with_capacity(stride),
            first_changed: 0,
            last_changed: 0,
        };
        let mut iterations = 0;
        while max_iter.is_none_or(|m| iterations < m) {
            let counter = &deleted[iterations as usize % 2];
            for sub in 0..2 {
                let read = |i: usize| edges[i][sub].lock().unwrap_or_else(|e| e.into_inner());
                if w > 0 {
                    let e = read(w - 1);
                    band.above.copy_from_slice(&e.last);
                    band.dirty[0][0] |= e.last_changed;
                    band.dirty[1][0] |= e.last_changed;
                }
                if w + 1 < ranges.len() {
                    let e = read(w + 1);
                    band.below.copy_from_slice(&e.first);
                    band.dirty[0][n - 1] |= e.first_changed;
                    band.dirty[1][n - 1] |= e.first_changed;
                }
                if sub == 1 && w == 0 {
                    // Every worker read the other counter before the barrier just passed, and
                    // none adds to it before the next one.
                    deleted[(iterations as usize + 1) % 2].store(0, Ordering::Relaxed);
                }
                let gone = if sub == 0 {
                    band.sweep::<FROZEN>(0, R::first, &border)
                } else {
                    band.sweep::<FROZEN>(1, R::second, &border)
                };
                counter.fetch_add(gone, Ordering::Relaxed);
                band.publish(&mut edges[w][1 - sub].lock().unwrap_or_else(|e| e.into_inner()));
                barrier.wait();
            }
            iterations += 1;
            if counter.load(Ordering::Relaxed) == 0 {
                break;
            }
        }
    });
}

/// What OpenCV's methods may not delete: the first and last rows, and in every row the bits of
/// `movable` that are clear (the first and last columns).
struct Border {
    last_row: usize,
    movable: Vec<u64>,
}

/// The dirty masks' bits: bit `b` of a row's mask stands for the row's words `b << shift ..`,
/// `1 << shift` the fewest words per bit (a power of two, so no division) that fit a row into 64
/// bits: one word per bit up to 3968 columns, which covers 4K frames.
#[derive(Clone, Copy)]
struct Groups {
    shift: u32,
    stride: usize,
    /// The bits of the image's words (not the padding words).
    all: u64,
}

impl Groups {
    fn new(stride: usize) -> Self {
        let shift = stride.div_ceil(64).next_power_of_two().trailing_zeros();
        let all = (1..stride - 1).fold(0, |m, k| m | 1 << (k >> shift));
        Self { shift, stride, all }
    }

    /// The bit of word `k`.
    #[inline(always)]
    fn bit(self, k: usize) -> u64 {
        1 << (k >> self.shift)
    }

    /// The image words of bit `b`.
    #[inline(always)]
    fn words(self, b: usize) -> Range<usize> {
        (b << self.shift).max(1)..((b + 1) << self.shift).min(self.stride - 1)
    }
}

/// The padded rows of each band as disjoint mutable slices (band rows `y` are padded rows `y + 1`).
fn split_bands<'a>(
    words: &'a mut [u64],
    ranges: &[Range<usize>],
    stride: usize,
) -> Vec<&'a mut [u64]> {
    let mut rest = &mut words[stride..];
    let mut out = Vec::with_capacity(ranges.len());
    for r in ranges {
        let (chunk, tail) = rest.split_at_mut(r.len() * stride);
        out.push(chunk);
        rest = tail;
    }
    out
}

/// One worker's rows and what it knows of the rows around them.
struct Band<'a> {
    rows: Range<usize>,
    stride: usize,
    groups: Groups,
    words: &'a mut [u64],
    /// Per sub-iteration, per row, the mask of words to judge.
    dirty: [Vec<u64>; 2],
    /// The rows just outside the band as the neighbours last published them (zero at the image's
    /// top and bottom).
    above: Vec<u64>,
    below: Vec<u64>,
    /// `(word, deletions)` of the row being judged, and of the row above, not yet applied.
    judged: Vec<(usize, u64)>,
    pending: Vec<(usize, u64)>,
    /// The masks of the words that the first and last rows' deletions made dirty.
    first_changed: u64,
    last_changed: u64,
}

impl Band<'_> {
    /// Publishes the band's edge rows for the neighbours' next sub-iteration.
    fn publish(&self, edges: &mut Edges) {
        let s = self.stride;
        edges.first.copy_from_slice(&self.words[..s]);
        edges
            .last
            .copy_from_slice(&self.words[self.words.len() - s..]);
        edges.first_changed = self.first_changed;
        edges.last_changed = self.last_changed;
    }

    /// One sub-iteration over the band: judges the dirty words of every row against the image
    /// as the sub-iteration found it, deletes, and marks the words around each deletion dirty.
    /// Returns the number of pixels deleted.
    ///
    /// A row's deletions wait until the row below has been judged, the last reader of the row
    /// as it was, so no row needs copying.
    fn sweep<const FROZEN: bool>(
        &mut self,
        sub: usize,
        rule: impl Fn(Neighbours) -> u64,
        border: &Border,
    ) -> usize {
        let (s, n, groups) = (self.stride, self.rows.len(), self.groups);
        let other = 1 - sub;
        let mut deleted = 0;
        // The words that the row above's deletions make dirty for this row in this sweep: they
        // are for the next time, as this row is judged on the image before them.
        let mut carry = 0;
        self.first_changed = 0;
        self.last_changed = 0;
        for r in 0..n {
            let todo = std::mem::replace(&mut self.dirty[sub][r], carry);
            carry = 0;
            let y = self.rows.start + r;
            self.judged.clear();
            if todo != 0 && !(FROZEN && (y == 0 || y == border.last_row)) {
                let up: &[u64] = if r == 0 {
                    &self.above
                } else {
                    &self.words[(r - 1) * s..r * s]
                };
                let mid = &self.words[r * s..(r + 1) * s];
                let down: &[u64] = if r + 1 == n {
                    &self.below
                } else {
                    &self.words[(r + 1) * s..(r + 2) * s]
                };
                let mut judge = |k: usize| {
                    if mid[k] != 0 {
                        let mut gone = mid[k] & rule(neighbours(up, mid, down, k));
                        if FROZEN {
                            gone &= border.movable[k];
                        }
                        if gone != 0 {
                            self.judged.push((k, gone));
                        }
                    }
                };
                let mut bits = todo;
                while bits != 0 {
                    let b = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    // (One word per bit, as in all but very wide images, spares the loop.)
                    if groups.shift == 0 {
                        judge(b);
                    } else {
                        groups.words(b).for_each(&mut judge);
                    }
                }
            }
            if r > 0 {
                apply(&self.pending, &mut self.words[(r - 1) * s..r * s]);
            }
            std::mem::swap(&mut self.pending, &mut self.judged);
            if self.pending.is_empty() {
                continue;
            }
            let mut spread = 0;
            for &(k, gone) in &self.pending {
                deleted += gone.count_ones() as usize;
                // The word and, where a pixel at its end went, the word beside it.
                spread |= groups.bit(k)
                    | groups.bit(k - usize::from(gone & 1 != 0))
                    | groups.bit(k + (gone >> 63) as usize);
            }
            spread &= groups.all;
            // Judged again: in the other sub-iteration the rows around the change, in this one
            // the row above and this row next time, and the row below (not yet judged) next time.
            if r > 0 {
                self.dirty[sub][r - 1] |= spread;
                self.dirty[other][r - 1] |= spread;
            } else {
                self.first_changed = spread;
            }
            self.dirty[sub][r] |= spread;
            self.dirty[other][r] |= spread;
            if r + 1 < n {
                self.dirty[other][r + 1] |= spread;
                carry = spread;
            } else {
                self.last_changed = spread;
            }
        }
        apply(&self.pending, &mut self.words[(n - 1) * s..]);
        self.pending.clear();
        deleted
    }
}

/// Clears a row's deleted pixels.
fn apply(deletions: &[(usize, u64)], row: &mut [u64]) {
    for &(k, gone) in deletions {
        row[k] &= !gone;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, random_image, render, test_rng};

    #[test]
    fn groups_cover_every_image_word_once() {
        for stride in [3, 22, 64, 65, 66, 200] {
            let g = Groups::new(stride);
            let words: Vec<usize> = (0..64).flat_map(|b| g.words(b)).collect();
            assert_eq!(
                words,
                (1..stride - 1).collect::<Vec<_>>(),
                "stride {stride}"
            );
            assert!(words.iter().all(|&k| g.all & g.bit(k) != 0));
        }
    }
    #[test]
    fn pack8_puts_the_first_byte_lowest() {
        assert_eq!(pack8([1, 0, 0, 0, 0, 0, 0, 0]), 1);
        assert_eq!(pack8([0, 0, 0, 0, 0, 0, 0, 1]), 0x80);
        assert_eq!(pack8([1, 1, 0, 1, 0, 0, 1, 1]), 0b1100_1011);
        assert_eq!(pack8([1; 8]), 0xff);
        for (b, spread) in SPREAD.iter().enumerate() {
            assert_eq!(pack8(spread.to_le_bytes()), b as u64);
        }
    }

    #[test]
    fn packing_round_trips_at_every_width() {
        for cols in [1, 7, 63, 64, 65, 130, 200] {
            let image = random_image(&mut test_rng(cols as u64), 9, cols, 5);
            let (packed, counts) = Packed::pack(&image);
            let expected: Vec<u64> = (0..image.rows)
                .map(|y| image.row(y).iter().map(|&v| u64::from(v)).sum())
                .collect();
            assert_eq!(counts, expected);
            let mut back = image.scratch_like();
            back.data.fill(0);
            packed.unpack_into(&mut back);
            assert_eq!(render(&back), render(&image), "{cols} columns");
        }
    }

    #[test]
    fn neighbour_words_cross_word_boundaries() {
        // Pixel 64 (bit 0 of the second word) has west neighbour 63 and pixel 63 has east 64.
        let mut art = vec![vec!['.'; 130]; 3];
        art[0][63] = '#';
        art[1][64] = '#';
        art[2][65] = '#';
        let text: Vec<String> = art.iter().map(|r| r.iter().collect()).collect();
        let (packed, _) = Packed::pack(&parse(&text.join("\n")));
        let s = packed.stride;
        let row = |y: usize| &packed.words[(y + 1) * s..(y + 2) * s];
        let second = neighbours(row(0), row(1), row(2), 2);
        assert_eq!((second.nw & 1, second.se & 1), (1, 1));
        let first = neighbours(row(0), row(1), row(2), 1);
        assert_eq!(first.e >> 63, 1);
    }
}
