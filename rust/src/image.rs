//! A binary image stored with a one-pixel zero border.
//!
//! Every 3x3 neighbourhood kernel (thinning, junction response, labelling) then reads its eight
//! neighbours without bounds checks, which is both simpler and faster than clamping at the edges.

use std::ops::Range;

use ndarray::{Array2, ArrayView2, ShapeBuilder};

use crate::error::{Error, Result};
use crate::parallel;

/// A `rows x cols` image of 0/1 bytes, padded by one background pixel on every side.
#[derive(Debug, PartialEq, Eq)]
pub(crate) struct BinaryImage {
    pub rows: usize,
    pub cols: usize,
    /// Length of a padded row, `cols + 2`.
    pub stride: usize,
    pub data: Vec<u8>,
}

impl BinaryImage {
    /// An all-background image.
    #[cfg(test)]
    pub fn zeros(rows: usize, cols: usize) -> Result<Self> {
        Self::check_size(rows, cols)?;
        let stride = cols + 2;
        Ok(Self {
            rows,
            cols,
            stride,
            data: buffers::take((rows + 2) * stride),
        })
    }

    /// Fails for empty axes or sizes beyond 32-bit indexing.
    pub fn check_size(rows: usize, cols: usize) -> Result<()> {
        if rows == 0 || cols == 0 {
            return Err(Error::EmptyImage { rows, cols });
        }
        let max = u64::from(u32::MAX);
        let padded = (rows as u64 + 2).saturating_mul(cols as u64 + 2);
        if padded > max {
            return Err(Error::ImageTooLarge { rows, cols, max });
        }
        Ok(())
    }

    /// Any non-zero byte is foreground; works for every memory layout of the view.
    pub fn from_view(view: ArrayView2<'_, u8>) -> Result<Self> {
        let (rows, cols) = view.dim();
        Self::check_size(rows, cols)?;
        let mut image = Self::scratch(rows, cols);
        let stride = image.stride;
        parallel::for_each_row(&mut image.data, stride, rows, |y, dst| {
            let src = view.row(y);
            // A contiguous row gets its own, vectorized, copy of the loop.
            match src.as_slice() {
                Some(contiguous) => binarize(dst, contiguous),
                None => binarize(dst, src),
            }
        });
        Ok(image)
    }

    /// An empty image of the same shape.
    pub fn zeros_like(&self) -> Self {
        Self {
            rows: self.rows,
            cols: self.cols,
            stride: self.stride,
            data: buffers::take(self.data.len()),
        }
    }

    /// An image of the same shape whose inner pixels are arbitrary (the border is 0), for
    /// producers that write every inner pixel: it skips zeroing a reused buffer.
    pub fn scratch_like(&self) -> Self {
        Self::scratch(self.rows, self.cols)
    }

    /// [`Self::scratch_like`] of a `rows x cols` image (a size `check_size` accepts).
    fn scratch(rows: usize, cols: usize) -> Self {
        let stride = cols + 2;
        let mut data = buffers::take_dirty((rows + 2) * stride);
        data[..stride].fill(0);
        data[(rows + 1) * stride..].fill(0);
        for y in 1..=rows {
            data[y * stride] = 0;
            data[y * stride + stride - 1] = 0;
        }
        Self {
            rows,
            cols,
            stride,
            data,
        }
    }

    /// Padded index of pixel `(y, x)`.
    #[inline]
    pub fn index(&self, y: usize, x: usize) -> usize {
        (y + 1) * self.stride + x + 1
    }

    /// The `cols` pixels of row `y`, without the border.
    #[inline]
    pub fn row(&self, y: usize) -> &[u8] {
        let start = self.index(y, 0);
        &self.data[start..start + self.cols]
    }

    #[inline]
    pub fn row_mut(&mut self, y: usize) -> &mut [u8] {
        let start = self.index(y, 0);
        let cols = self.cols;
        &mut self.data[start..start + cols]
    }

    /// Number of foreground pixels.
    pub fn count(&self) -> u64 {
        self.sum_bands(|span| count_set(&self.data[span]))
    }

    /// `self AND NOT other`, pixel by pixel.
    #[cfg(test)]
    pub fn and_not(&self, other: &Self) -> Self {
        self.zip_with(other, |a, b| a & !b & 1)
    }

    /// Pixel count of `self AND other`, without building that image.
    pub fn count_and(&self, other: &Self) -> u64 {
        debug_assert_eq!((self.rows, self.cols), (other.rows, other.cols));
        self.sum_bands(|span| {
            self.data[span.clone()]
                .chunks(255)
                .zip(other.data[span].chunks(255))
                .map(|(a, b)| u64::from(a.iter().zip(b).map(|(x, y)| x & y).sum::<u8>()))
                .sum()
        })
    }

    /// `f(span)` summed over the buffer spans of bands of whole rows (border bytes, which are
    /// background, included), in parallel: the filter's statistics count seven full-size images
    /// per frame, 0.3 ms of reading for one core at 720x1280.
    fn sum_bands(&self, f: impl Fn(Range<usize>) -> u64 + Sync + Send) -> u64 {
        let span =
            |rows: Range<usize>| (rows.start + 1) * self.stride..(rows.end + 1) * self.stride;
        parallel::map(parallel::row_bands(self.rows), |band| f(span(band)))
            .into_iter()
            .sum()
    }

    pub fn or(&self, other: &Self) -> Self {
        self.zip_with(other, |a, b| a | b)
    }

    fn zip_with(&self, other: &Self, op: impl Fn(u8, u8) -> u8 + Sync + Send) -> Self {
        debug_assert_eq!((self.rows, self.cols), (other.rows, other.cols));
        let mut out = self.scratch_like();
        parallel::for_each_row(&mut out.data, self.stride, self.rows, |y, row| {
            for ((o, &a), &b) in row.iter_mut().zip(self.row(y)).zip(other.row(y)) {
                *o = op(a, b);
            }
        });
        out
    }

    /// The unpadded image as an owned `bool` array, made in its own buffer: each row moves down
    /// over the border bytes before it. The filter's layers leave this way, which writes no
    /// second full-size buffer per layer and frame. The array keeps the whole buffer (its
    /// unused tail zeroed), so [`buffers::give_back_array`] can return it for the next frame.
    pub fn into_array(mut self) -> Array2<bool> {
        let (rows, cols) = (self.rows, self.cols);
        let mut data = std::mem::take(&mut self.data);
        for y in 0..rows {
            // Row y starts cols + 2y + 3 bytes after where it goes, so the two never overlap.
            let (head, tail) = data.split_at_mut(self.index(y, 0));
            binarize(&mut head[y * cols..(y + 1) * cols], &tail[..cols]);
        }
        data[rows * cols..].fill(0);
        let mut data = std::mem::ManuallyDrop::new(data);
        // SAFETY: every byte is now 0 or 1, a valid `bool`, which has the size and alignment
        // of `u8`; the allocation is handed over with its length and capacity.
        let bools = unsafe {
            Vec::from_raw_parts(
                data.as_mut_ptr().cast::<bool>(),
                data.len(),
                data.capacity(),
            )
        };
        // Explicit C strides let the array sit at the start of a longer buffer.
        Array2::from_shape_vec((rows, cols).strides((cols, 1)), bools).expect("rows * cols pixels")
    }
}

fn binarize<'a>(dst: &mut [u8], src: impl IntoIterator<Item = &'a u8>) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = u8::from(s != 0);
    }
}

impl Clone for BinaryImage {
    fn clone(&self) -> Self {
        let mut copy = self.scratch_like();
        copy.data.copy_from_slice(&self.data);
        copy
    }
}

impl Drop for BinaryImage {
    fn drop(&mut self) {
        buffers::give_back(std::mem::take(&mut self.data));
    }
}

/// A cache of image buffers: the filter makes a dozen full-size images per frame, and fresh
/// allocations of that size come straight from the kernel as pages that fault in on first
/// touch, which costs more than the work done on them. Reusing them makes a frame loop allocate
/// nothing after its first frame. One cache serves every thread, because the filter runs on a
/// pool thread while Python frees the layers it returned on the caller's.
pub(crate) mod buffers {
    use std::sync::{Mutex, MutexGuard, TryLockError};

    static CACHE: Cache = Cache::new(96 << 20);

    /// A zeroed buffer of `len` bytes, reused when one of that size is spare.
    pub fn take(len: usize) -> Vec<u8> {
        CACHE.take(len)
    }

    /// A buffer of `len` bytes with arbitrary contents.
    pub fn take_dirty(len: usize) -> Vec<u8> {
        CACHE.take_dirty(len)
    }

    /// Keeps `buffer` for a later [`take`] of its length, while the cache has room.
    pub fn give_back(buffer: Vec<u8>) {
        CACHE.give_back(buffer);
    }

    /// Gives the buffer of a `bool` array back, for the filter's layers (made by
    /// [`super::BinaryImage::into_array`]) that their user is done with; other arrays are kept
    /// too, but no image asks for their size.
    #[cfg(feature = "python")]
    pub fn give_back_array(array: ndarray::Array2<bool>) {
        CACHE.give_back(bytes_of(array));
    }

    /// The allocation of a `bool` array as bytes.
    #[cfg(any(test, feature = "python"))]
    fn bytes_of(array: ndarray::Array2<bool>) -> Vec<u8> {
        let (bools, _) = array.into_raw_vec_and_offset();
        let mut bools = std::mem::ManuallyDrop::new(bools);
        // SAFETY: a `bool` is a valid `u8` of the same size and alignment, and the allocation
        // moves over whole.
        unsafe {
            Vec::from_raw_parts(
                bools.as_mut_ptr().cast::<u8>(),
                bools.len(),
                bools.capacity(),
            )
        }
    }

    struct Cache {
        spare: Mutex<Vec<Vec<u8>>>,
        /// At most this many bytes are kept.
        keep_bytes: usize,
    }

    impl Cache {
        const fn new(keep_bytes: usize) -> Self {
            Self {
                spare: Mutex::new(Vec::new()),
                keep_bytes,
            }
        }

        /// The spare buffers, or `None` while another thread holds them: the caller then
        /// allocates or frees as if there were no cache, rather than wait (and a lock held by a
        /// thread that did not survive a `fork` cannot hang the child).
        fn spare(&self) -> Option<MutexGuard<'_, Vec<Vec<u8>>>> {
            match self.spare.try_lock() {
                Ok(guard) => Some(guard),
                Err(TryLockError::Poisoned(poisoned)) => Some(poisoned.into_inner()),
                Err(TryLockError::WouldBlock) => None,
            }
        }

        fn take(&self, len: usize) -> Vec<u8> {
            match self.reuse(len) {
                Some(mut buffer) => {
                    buffer.fill(0);
                    buffer
                }
                None => vec![0; len],
            }
        }

        fn take_dirty(&self, len: usize) -> Vec<u8> {
            self.reuse(len).unwrap_or_else(|| vec![0; len])
        }

        /// The spare buffer of `len` bytes given back last, the likeliest to be in cache.
        fn reuse(&self, len: usize) -> Option<Vec<u8>> {
            let mut spare = self.spare()?;
            let i = spare.iter().rposition(|b| b.len() == len)?;
            Some(spare.remove(i))
        }

        fn give_back(&self, buffer: Vec<u8>) {
            if buffer.is_empty() {
                return;
            }
            if let Some(mut spare) = self.spare() {
                let kept: usize = spare.iter().map(Vec::len).sum();
                if kept + buffer.len() <= self.keep_bytes {
                    spare.push(buffer);
                }
            }
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use crate::image::BinaryImage;

        #[test]
        fn an_array_given_back_is_the_next_buffer_of_its_size() {
            let cache = Cache::new(1 << 20);
            let img = BinaryImage::from_view(ndarray::array![[1u8, 0, 1]].view()).unwrap();
            let len = img.data.len();
            let array = img.into_array();
            let ptr = array.as_ptr().cast::<u8>();
            cache.give_back(vec![1; len]);
            cache.give_back(bytes_of(array));
            cache.give_back(vec![0; len + 1]);
            let next = cache.take_dirty(len);
            assert_eq!((next.as_ptr(), next.len()), (ptr, len));
            assert_eq!(cache.take(len), vec![0; len], "the older one, zeroed");
            assert_eq!(cache.spare().unwrap().len(), 1);
        }

        #[test]
        fn a_full_or_busy_cache_keeps_nothing() {
            let cache = Cache::new(100);
            cache.give_back(vec![1; 60]);
            cache.give_back(vec![1; 60]);
            assert_eq!(cache.spare().unwrap().len(), 1, "over keep_bytes");
            let held = cache.spare();
            assert!(
                cache.reuse(60).is_none() && held.is_some(),
                "a busy cache is bypassed"
            );
            cache.give_back(vec![1; 30]);
            drop(held);
            assert_eq!(cache.spare().unwrap().len(), 1, "nothing kept while busy");
        }
    }
}

/// The number of 1s in a slice of 0/1 bytes.
pub(crate) fn count_set(bytes: &[u8]) -> u64 {
    // Summing up to 255 such bytes in a byte cannot overflow, and byte sums vectorize where a
    // 64-bit counter per byte does not.
    bytes
        .chunks(255)
        .map(|chunk| u64::from(chunk.iter().sum::<u8>()))
        .sum()
}

/// Whether a slice of 0/1 bytes holds a 1: an OR over all of it, which vectorizes, where an
/// early exit (`contains`) goes byte by byte.
pub(crate) fn any_set(bytes: &[u8]) -> bool {
    bytes.iter().fold(0, |acc, &v| acc | v) != 0
}

/// Calls `f(start, end)` for every run `start..end` of foreground in a row of 0/1 bytes.
///
/// Masks are mostly long stretches of one value, so it steps through them 32 or 8 bytes at a time.
pub(crate) fn for_each_run(row: &[u8], mut f: impl FnMut(usize, usize)) {
    const ALL_SET: u64 = 0x0101_0101_0101_0101;
    let word = |x: usize| u64::from_ne_bytes(row[x..x + 8].try_into().expect("8 bytes"));
    let n = row.len();
    let mut x = 0;
    while x < n {
        while x + 32 <= n && !any_set(&row[x..x + 32]) {
            x += 32;
        }
        while x + 8 <= n && word(x) == 0 {
            x += 8;
        }
        while x < n && row[x] == 0 {
            x += 1;
        }
        if x == n {
            break;
        }
        let start = x;
        while x + 8 <= n && word(x) == ALL_SET {
            x += 8;
        }
        while x < n && row[x] != 0 {
            x += 1;
        }
        f(start, x);
    }
}

/// The 8-neighbourhood code of padded index `p`, bits clockwise from the north-west:
/// 1 NW, 2 N, 4 NE, 8 E, 16 SE, 32 S, 64 SW, 128 W (scikit-image's skeletonize order).
#[inline(always)]
pub(crate) fn neighbourhood(data: &[u8], p: usize, stride: usize) -> u8 {
    data[p - stride - 1]
        | data[p - stride] << 1
        | data[p - stride + 1] << 2
        | data[p + 1] << 3
        | data[p + stride + 1] << 4
        | data[p + stride] << 5
        | data[p + stride - 1] << 6
        | data[p - 1] << 7
}

/// The padded indices of the 8 neighbours of padded index `p`.
#[inline]
pub(crate) fn neighbours(p: usize, stride: usize) -> [usize; 8] {
    [
        p - stride - 1,
        p - stride,
        p - stride + 1,
        p - 1,
        p + 1,
        p + stride - 1,
        p + stride,
        p + stride + 1,
    ]
}

/// A deterministic generator for tests: `next(n)` draws from `0..n` (a 64-bit LCG's high bits).
#[cfg(test)]
pub(crate) fn test_rng(seed: u64) -> impl FnMut(u64) -> u64 {
    let mut state = seed;
    move |n| {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) % n
    }
}

/// A `rows x cols` test image whose pixels are foreground with probability `tenths / 10`.
#[cfg(test)]
pub(crate) fn random_image(
    next: &mut impl FnMut(u64) -> u64,
    rows: usize,
    cols: usize,
    tenths: u64,
) -> BinaryImage {
    let mut img = BinaryImage::zeros(rows, cols).unwrap();
    for y in 0..rows {
        for x in 0..cols {
            img.row_mut(y)[x] = u8::from(next(10) < tenths);
        }
    }
    img
}

/// Parses an ASCII-art image (`#` foreground, `.` background) for the unit tests.
#[cfg(test)]
pub(crate) fn parse(art: &str) -> BinaryImage {
    let lines: Vec<&str> = art
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let mut image = BinaryImage::zeros(lines.len(), lines[0].len()).unwrap();
    for (y, line) in lines.iter().enumerate() {
        assert_eq!(line.len(), image.cols, "ragged ASCII art");
        for (x, c) in line.chars().enumerate() {
            let i = image.index(y, x);
            image.data[i] = u8::from(c == '#');
        }
    }
    image
}

/// Renders an image back to ASCII art, the inverse of [`parse`].
#[cfg(test)]
pub(crate) fn render(image: &BinaryImage) -> String {
    (0..image.rows)
        .map(|y| {
            image
                .row(y)
                .iter()
                .map(|&v| if v != 0 { '#' } else { '.' })
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn any_nonzero_byte_is_foreground_in_any_layout() {
        let a = array![[0u8, 7, 0], [255, 0, 1]];
        let img = BinaryImage::from_view(a.view()).unwrap();
        let t = BinaryImage::from_view(a.t().as_standard_layout().t()).unwrap();
        assert_eq!(img, t);
        assert_eq!(render(&img), ".#.\n#.#");
        assert_eq!(img.count(), 3);
    }

    #[test]
    fn into_array_moves_every_row_to_its_place_for_any_shape() {
        for (rows, cols) in [(1, 1), (1, 9), (9, 1), (40, 2), (3, 300), (37, 53)] {
            let pixels =
                Array2::from_shape_fn((rows, cols), |(y, x)| u8::from((y * 7 + x * 3) % 5 < 2));
            let img = BinaryImage::from_view(pixels.view()).unwrap();
            assert_eq!(img.into_array(), pixels.mapv(|v| v != 0), "{rows}x{cols}");
        }
        // Any non-zero byte reads as foreground, so a stray value cannot make an invalid `bool`.
        let mut img = BinaryImage::from_view(array![[0u8, 1], [0, 0]].view()).unwrap();
        let i = img.index(1, 0);
        img.data[i] = 7;
        assert_eq!(img.into_array(), array![[false, true], [true, false]]);
    }

    #[test]
    fn runs_are_found_across_word_boundaries() {
        let row: Vec<u8> = "0110000000000000111111111111000001"
            .bytes()
            .map(|b| b - b'0')
            .collect();
        let mut runs = Vec::new();
        for_each_run(&row, |a, b| runs.push((a, b)));
        assert_eq!(runs, [(1, 3), (16, 28), (33, 34)]);
        runs.clear();
        for_each_run(&[1; 17], |a, b| runs.push((a, b)));
        assert_eq!(runs, [(0, 17)]);
    }

    #[test]
    fn empty_axes_are_an_error() {
        assert_eq!(
            BinaryImage::zeros(0, 3),
            Err(Error::EmptyImage { rows: 0, cols: 3 })
        );
    }

    #[test]
    fn neighbourhood_bits_go_clockwise_from_north_west() {
        let img = parse("#..\n.#.\n...");
        assert_eq!(neighbourhood(&img.data, img.index(1, 1), img.stride), 1);
        let img = parse("...\n.##\n...");
        assert_eq!(neighbourhood(&img.data, img.index(1, 1), img.stride), 8);
        let img = parse("...\n##.\n...");
        assert_eq!(neighbourhood(&img.data, img.index(1, 1), img.stride), 128);
    }
}
