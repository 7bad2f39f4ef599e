//! A binary image stored with a one-pixel zero border.
//!
//! Every 3x3 neighbourhood kernel (thinning, junction response, labelling) then reads its eight
//! neighbours without bounds checks, which is both simpler and faster than clamping at the edges.

use ndarray::{Array2, ArrayView2};

use crate::error::{Error, Result};

/// A `rows x cols` image of 0/1 bytes, padded by one background pixel on every side.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct BinaryImage {
    pub rows: usize,
    pub cols: usize,
    /// Length of a padded row, `cols + 2`.
    pub stride: usize,
    pub data: Vec<u8>,
}

impl BinaryImage {
    /// An all-background image; fails for empty axes or sizes beyond 32-bit indexing.
    pub fn zeros(rows: usize, cols: usize) -> Result<Self> {
        if rows == 0 || cols == 0 {
            return Err(Error::EmptyImage { rows, cols });
        }
        let max = u64::from(u32::MAX);
        let padded = (rows as u64 + 2).saturating_mul(cols as u64 + 2);
        if padded > max {
            return Err(Error::ImageTooLarge { rows, cols, max });
        }
        let stride = cols + 2;
        Ok(Self {
            rows,
            cols,
            stride,
            data: vec![0; (rows + 2) * stride],
        })
    }

    /// Any non-zero byte is foreground; works for every memory layout of the view.
    pub fn from_view(view: ArrayView2<'_, u8>) -> Result<Self> {
        let (rows, cols) = view.dim();
        let mut image = Self::zeros(rows, cols)?;
        for (y, src) in view.outer_iter().enumerate() {
            let dst = image.row_mut(y);
            if let Some(src) = src.as_slice() {
                for (d, &s) in dst.iter_mut().zip(src) {
                    *d = u8::from(s != 0);
                }
            } else {
                for (d, &s) in dst.iter_mut().zip(src.iter()) {
                    *d = u8::from(s != 0);
                }
            }
        }
        Ok(image)
    }

    /// An empty image of the same shape.
    pub fn zeros_like(&self) -> Self {
        Self {
            rows: self.rows,
            cols: self.cols,
            stride: self.stride,
            data: vec![0; self.data.len()],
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

    /// Number of foreground pixels (the border is always background).
    pub fn count(&self) -> u64 {
        self.data.iter().map(|&v| u64::from(v)).sum()
    }

    /// `self AND NOT other`, pixel by pixel.
    pub fn and_not(&self, other: &Self) -> Self {
        self.zip_with(other, |a, b| a & !b & 1)
    }

    pub fn and(&self, other: &Self) -> Self {
        self.zip_with(other, |a, b| a & b)
    }

    pub fn or(&self, other: &Self) -> Self {
        self.zip_with(other, |a, b| a | b)
    }

    fn zip_with(&self, other: &Self, op: impl Fn(u8, u8) -> u8) -> Self {
        debug_assert_eq!((self.rows, self.cols), (other.rows, other.cols));
        Self {
            rows: self.rows,
            cols: self.cols,
            stride: self.stride,
            data: self
                .data
                .iter()
                .zip(&other.data)
                .map(|(&a, &b)| op(a, b))
                .collect(),
        }
    }

    /// The unpadded image as an owned `bool` array.
    pub fn to_array(&self) -> Array2<bool> {
        let mut out = Vec::with_capacity(self.rows * self.cols);
        for y in 0..self.rows {
            out.extend(self.row(y).iter().map(|&v| v != 0));
        }
        Array2::from_shape_vec((self.rows, self.cols), out).expect("shape matches length")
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
