//! Two-sub-iteration thinning: Zhang–Suen (scikit-image's variant and the 1984 original) and
//! Guo–Hall (scikit-image's and OpenCV's).
//!
//! Both algorithms are *synchronous*: in each sub-iteration every pixel is judged on the image as
//! it stood when the sub-iteration began, and the deletions are applied together. The result is
//! therefore a pure function of the input, whatever the order of evaluation or the thread count.
//! Whole images are thinned in 8x8-pixel tiles, 64 pixels at a time ([`packed`]); re-thinning a
//! few pixels of a skeleton ([`rethin`]) judges them one by one with the tables of [`lut`].

pub mod lut;
mod packed;
mod rules;

use ndarray::{Array2, ArrayView2};

use crate::error::{Error, Result};
use crate::image::{neighbourhood, neighbours, BinaryImage};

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
            value: "0".to_string(),
            allowed: "None or an integer >= 1".to_string(),
        });
    }
    packed::thin_view(image, method, max_num_iter)
}

/// Thins `image` in place with `method`, up to `max_iter` full iterations.
pub(crate) fn thin_in_place(image: &mut BinaryImage, method: Method, max_iter: Option<u32>) {
    packed::thin(image, method, max_iter);
}

/// Re-thins `image`, a fixed point of `method` (a thinning run to convergence, not one cut short
/// by `max_iter`) from which the pixels `removed` (padded indices) were then deleted, and returns
/// the pixels the re-thinning deletes.
///
/// Every pixel of a fixed point is undeletable in both sub-iterations, and a pixel's verdict
/// depends only on its 3x3 neighbourhood, so only the neighbours of changed pixels can be
/// deletable: judging those alone gives the result of [`thin_in_place`] without scanning the
/// image. It runs serially; spur pruning changes a few pixels per junction.
pub(crate) fn rethin(image: &mut BinaryImage, method: Method, removed: &[u32]) -> Vec<u32> {
    let (table, stride) = (method.table(), image.stride);
    let movable = |p: usize| {
        !method.frozen_border() || {
            let (r, c) = (p / stride, p % stride);
            r > 1 && r < image.rows && c > 1 && c < image.cols
        }
    };
    // Pixels next to any change so far, foreground or not (a background one never goes).
    let mut near: Vec<usize> = Vec::new();
    let wake = |near: &mut Vec<usize>, changed: &[u32]| {
        near.extend(changed.iter().flat_map(|&p| neighbours(p as usize, stride)));
        near.sort_unstable();
        near.dedup();
    };
    wake(&mut near, removed);
    let mut deleted = Vec::new();
    loop {
        let before = deleted.len();
        for sub in [1u8, 2] {
            let gone: Vec<u32> = near
                .iter()
                .filter(|&&p| {
                    image.data[p] != 0
                        && movable(p)
                        && table[neighbourhood(&image.data, p, stride) as usize] & sub != 0
                })
                .map(|&p| p as u32)
                .collect();
            for &p in &gone {
                image.data[p as usize] = 0;
            }
            wake(&mut near, &gone);
            deleted.extend(gone);
        }
        if deleted.len() == before {
            return deleted;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, render};
    use crate::parallel;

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
        let threaded = parallel::finishes_within(60, move || {
            [2, 3, 4].map(|threads| (threads, skeleton_art(&art, threads)))
        });
        for (threads, skeleton) in threaded {
            assert_eq!(skeleton, serial, "{threads} threads");
        }
    }

    /// Thinning as defined: every sub-iteration judges every pixel with the method's table, on
    /// the image as the sub-iteration found it, until an iteration deletes nothing.
    fn thin_by_definition(image: &mut BinaryImage, method: Method) {
        let (table, stride) = (method.table(), image.stride);
        let movable = |y: usize, x: usize| {
            !method.frozen_border() || (y > 0 && y + 1 < image.rows && x > 0 && x + 1 < image.cols)
        };
        loop {
            let mut changed = false;
            for sub in [1u8, 2] {
                let gone: Vec<usize> = (0..image.rows)
                    .flat_map(|y| (0..image.cols).map(move |x| (y, x)))
                    .filter(|&(y, x)| movable(y, x))
                    .map(|(y, x)| image.index(y, x))
                    .filter(|&p| {
                        image.data[p] != 0
                            && table[neighbourhood(&image.data, p, stride) as usize] & sub != 0
                    })
                    .collect();
                for &p in &gone {
                    image.data[p] = 0;
                }
                changed |= !gone.is_empty();
            }
            if !changed {
                return;
            }
        }
    }

    /// Every method, on rectangles and on branches: the packed kernel against the definition.
    #[test]
    fn packed_thinning_equals_thinning_by_the_tables() {
        // Many thread counts and bands: a deadlock fails the test instead of hanging it.
        let checked = parallel::finishes_within(300, || {
            let mut checked = 0;
            let mut next = crate::image::test_rng(7);
            let mut images = Vec::new();
            // 4100 columns take two words per dirty bit; 70 and 130 cross word boundaries.
            for (rows, cols) in [(40, 70), (64, 130), (24, 4100)] {
                let mut image = BinaryImage::zeros(rows, cols).unwrap();
                for _ in 0..rows * cols / 300 {
                    let (y, x) = (next(rows as u64) as usize, next(cols as u64) as usize);
                    let (h, w) = (1 + next(12) as usize, 1 + next(12) as usize);
                    for yy in y..(y + h).min(rows) {
                        image.row_mut(yy)[x..(x + w).min(cols)].fill(1);
                    }
                }
                images.push(image);
            }
            // Tall enough for several bands, whose edges the branches cross (seeds where dropping
            // any one of the marks that cross band edges fails).
            for seed in [9, 19, 39] {
                let scene = crate::synth::branch_scene(
                    400,
                    150,
                    1 + seed as usize % 5,
                    0.1 + 0.1 * (seed % 5) as f64,
                    seed,
                );
                images.push(BinaryImage::from_view(scene.view()).unwrap());
            }
            for image in images {
                let (rows, cols) = (image.rows, image.cols);
                for method in [
                    Method::Zhang,
                    Method::GuoHall,
                    Method::OpenCvZhangSuen,
                    Method::OpenCvGuoHall,
                ] {
                    let mut expected = BinaryImage {
                        data: image.data.clone(),
                        ..image
                    };
                    thin_by_definition(&mut expected, method);
                    for threads in [1, 2, 3, 4] {
                        let mut got = BinaryImage {
                            data: image.data.clone(),
                            ..image
                        };
                        parallel::run(threads, || thin_in_place(&mut got, method, None));
                        assert!(
                            got == expected,
                            "{method:?}, {rows}x{cols}, {threads} threads"
                        );
                        checked += 1;
                    }
                }
            }
            checked
        });
        assert_eq!(checked, 6 * 4 * 4, "6 images, 4 methods, 4 thread counts");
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
