//! Medial clearance, the orientation-invariant alternative to the paper's overlap columns
//! (`docs/clearance.md`): a skeleton pixel is safe when no other branch's body comes
//! within `D` pixels of it, in any direction.
//!
//! Steps, as `docs/clearance.md` numbers them:
//! 1. terminal skeleton pieces of at most `clearance_spur_length` pixels that touch a junction
//!    are pruned and the rest re-thinned once ([`prune_spurs`]);
//! 2. the pruned skeleton without its junctions falls into segments (8-connected components);
//! 3. `k(q)`, the exact squared Euclidean distance from `q` to the nearest background pixel, is
//!    computed separably: vertical distances per column ([`ColumnDistances`]), then, at each
//!    pixel that needs it, the minimum over the row of `dx^2 + g^2`, searched outwards from the
//!    pixel until `dx^2` alone exceeds the best value found (exact, and `O(sqrt k)` per pixel;
//!    only skeleton pixels need `k`, so no full second pass is made);
//! 4. a segment pixel `p` is in conflict when a pixel `q` of another segment has
//!    `|p - q| <= D + sqrt(k(q))`, found with a grid of cells stopping at the first conflict
//!    ([`conflicts`]); on video, `D - relief` where the previous frame was stable ([`Relief`]);
//!    with folds, also a pixel `q` of its own segment more than `f` % of their Chebyshev
//!    distance (at least of the branch width) steps away along it ([`fold_conflicts`]);
//! 5. the buffer is the pruned pixels, the pruned skeleton's junctions and the conflicted
//!    pixels; the mask loses the inscribed disk of every buffer pixel ([`inscribed_disks`]).
//!
//! The width-adaptive options (`docs/clearance.md`, "Width-adaptive buffers") scale the spur
//! limit, the other branch's radius in the conflict test and the junction boxes
//! ([`width_boxes`]) with the local branch width `2 sqrt(k)`, in exact integers ([`widened`]).
//!
//! Every step is a pure function of its input, so the result does not depend on the thread count.
//!
//! References: A. Meijster, J. B. T. M. Roerdink and W. H. Hesselink, "A general algorithm for
//! computing distance transforms in linear time", Mathematical Morphology and its Applications to
//! Image and Signal Processing, 2000 (the separable decomposition used in step 3).

use crate::image::{for_each_run, neighbourhood, neighbours, BinaryImage};
use crate::label::{label8, label8_excluding, Components, Run};
use crate::parallel;
use crate::thinning::{rethin, Method};
use crate::topology::junctions_after_removal;

/// The parameters of medial clearance (`docs/clearance.md`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Rule {
    /// Stage 4's junction threshold `t`.
    pub threshold: u32,
    /// `D`, the free distance.
    pub clearance: u32,
    /// `L`, the fixed part of the spur limit.
    pub spur_length: u32,
    /// `c`: the other branch's radius grows by `c` % of its width in the conflict test.
    pub clearance_width: u32,
    /// `s`: the spur limit grows by `s` % of the width at the spur's junction.
    pub spur_width: u32,
    /// `f`: a segment conflicts with itself where it turns back within reach (0: never).
    pub fold: u32,
    /// Also hand back `k` of every skeleton pixel ([`Clearance::skeleton_squared`]).
    pub skeleton_squared: bool,
}

/// What the medial-clearance stage hands to stages 6 to 9.
pub(crate) struct Clearance {
    /// `J_p`, the junctions of the pruned skeleton; None when nothing was pruned (`J_p = J`).
    pub junctions: Option<BinaryImage>,
    /// `S_p`, the pruned skeleton; None when nothing was pruned (`S_p = S`).
    pub skeleton: Option<BinaryImage>,
    /// `B_clear`: skeleton pixels that are never safe (padded indices, in raster order).
    pub buffer: Vec<usize>,
    /// Pixel count of the conflicted segment pixels.
    pub conflicts: u64,
    /// Number of spur pieces pruned.
    pub pruned_spurs: u64,
    /// The vertical distances of `M_clean`, from which `k` of any pixel follows (for the
    /// width-adaptive junction boxes).
    pub distances: ColumnDistances,
    /// With [`Rule::skeleton_squared`], `k` of every pixel of `S` in raster order (the branch
    /// graph's widths, `docs/graph.md`); None when not asked for, when the mask has no
    /// background (`k = +inf`) or when some `k` exceeds `u32::MAX`.
    pub skeleton_squared: Option<Vec<u32>>,
}

/// Hysteresis of the conflict test (`docs/temporal.md`): a segment pixel of `pixels` is in
/// conflict only within `D - relief` (saturating at 0) of another branch's body, the others
/// within `D`.
#[derive(Clone, Copy)]
pub(crate) struct Relief<'a> {
    /// The relieved pixels (a mask of the image's size).
    pub pixels: &'a BinaryImage,
    /// `delta`, px.
    pub relief: u32,
}

/// [`relieved_clearance`] without a relief.
#[cfg(test)]
pub(crate) fn medial_clearance(
    mask: &BinaryImage,
    skeleton: &BinaryImage,
    junction: &BinaryImage,
    rule: &Rule,
) -> (Clearance, BinaryImage) {
    relieved_clearance(mask, skeleton, junction, rule, None)
}

/// The medial-clearance stage on `mask` (`M_clean`), its `skeleton` (`S`) and the skeleton's
/// `junction` pixels (`J`, stage 4 with `rule.threshold`), the conflict test at `D - relief`
/// on the pixels of `relief` ([`Relief`]); also returns the union of the inscribed disks of the
/// `B_clear` pixels (the `overlap_buffer` layer).
pub(crate) fn relieved_clearance(
    mask: &BinaryImage,
    skeleton: &BinaryImage,
    junction: &BinaryImage,
    rule: &Rule,
    relief: Option<&Relief<'_>>,
) -> (Clearance, BinaryImage) {
    let threshold = rule.threshold;
    // The steps run one after the other, each parallel inside: run side by side, the distances
    // and the segmentation slowed each other more than they overlapped (3.3 against 2.5 ms at
    // 10 % foreground on the project's 2-core machine), and with one thread each they gained
    // nothing.
    let distances = ColumnDistances::new(mask);
    let pieces = label8_excluding(skeleton, junction);
    let limit = SpurLimit {
        length: rule.spur_length,
        width: rule.spur_width,
        distances: &distances,
    };
    let (pruned, pruned_spurs) = prune_spurs(skeleton, junction, &pieces, &limit);
    // Without spurs S_p = S and J_p = J, so the segments are the pieces.
    let (pruned_junctions, segments) = match &pruned {
        Some(pruned) => {
            let pruned_junctions =
                junctions_after_removal(junction, &pruned.skeleton, &pruned.removed, threshold);
            let segments = label8_excluding(&pruned.skeleton, &pruned_junctions);
            (Some(pruned_junctions), segments)
        }
        None => (None, pieces),
    };
    let j_p = pruned_junctions.as_ref().unwrap_or(junction);

    let mut points = Vec::with_capacity(segments.sizes.iter().sum::<u64>() as usize);
    for (run, &segment) in segments.runs.iter().zip(&segments.labels) {
        for x in run.start..run.end {
            points.push(Point {
                y: run.row,
                x,
                segment,
                reach: 0,
                relaxed: 0,
                relieved: false,
            });
        }
    }
    let radii = chunked_map(&points, |p| distances.squared(p.y as usize, p.x as usize));
    let relaxed = rule
        .clearance
        .saturating_sub(relief.map_or(0, |r| r.relief));
    let mut roots = Vec::with_capacity(if rule.fold > 0 { points.len() } else { 0 });
    for (p, &k) in points.iter_mut().zip(&radii) {
        if rule.fold > 0 {
            roots.push(k.map(|k| isqrt(k.into())));
        }
        let k = widened(k, rule.clearance_width);
        p.reach = reach(rule.clearance, k);
        p.relaxed = p.reach;
        if let Some(r) = relief {
            p.relieved = r.pixels.data[r.pixels.index(p.y as usize, p.x as usize)] != 0;
            if relaxed != rule.clearance {
                p.relaxed = reach(relaxed, k);
            }
        }
    }
    let mut conflicted = conflicts(&points, mask.rows, mask.cols);
    if rule.fold > 0 {
        let fold = Fold {
            percent: rule.fold,
            roots: &roots,
        };
        for (hit, folded) in conflicted.iter_mut().zip(fold_conflicts(&points, &fold)) {
            *hit |= folded;
        }
    }

    // B_clear, which is also the disks' centres: the pruned junctions and the pruned pixels (not
    // segment pixels, so their k is computed here), then the conflicted points (k is known).
    let mut others = Vec::new();
    for y in 0..j_p.rows {
        for_each_run(j_p.row(y), |start, end| {
            others.extend((start..end).map(|x| (y as u32, x as u32)));
        });
    }
    let stride = mask.stride;
    for &p in pruned.iter().flat_map(|pruned| &pruned.removed) {
        let (y, x) = (p as usize / stride - 1, p as usize % stride - 1);
        others.push((y as u32, x as u32));
    }
    others.sort_unstable();
    let mut centres = chunked_map(&others, |&(y, x)| Disk {
        y,
        x,
        k: distances.squared(y as usize, x as usize),
    });
    // Every pixel of S is in G, in J_p or pruned: their k, merged in raster order.
    let skeleton_squared = if rule.skeleton_squared {
        let merged = merge_squared(&points, &radii, &centres);
        debug_assert!(merged
            .as_ref()
            .is_none_or(|k| k.len() as u64 == skeleton.count()));
        merged
    } else {
        None
    };
    let before = centres.len();
    for ((p, &k), _) in points
        .iter()
        .zip(&radii)
        .zip(&conflicted)
        .filter(|(_, &hit)| hit)
    {
        centres.push(Disk { y: p.y, x: p.x, k });
    }
    let conflict_count = (centres.len() - before) as u64;
    // Two sorted runs (the points are in raster order): the stable sort merges them.
    centres.sort_by_key(|c| (c.y, c.x));
    let buffer = centres
        .iter()
        .map(|c| mask.index(c.y as usize, c.x as usize))
        .collect();
    let disks = inscribed_disks(mask, &centres);
    let clearance = Clearance {
        junctions: pruned_junctions,
        skeleton: pruned.map(|pruned| pruned.skeleton),
        buffer,
        conflicts: conflict_count,
        pruned_spurs,
        distances,
        skeleton_squared,
    };
    (clearance, disks)
}

/// `k` of the `points` (radii `radii`) and of the `others`, both in raster order, merged in
/// raster order; None if some `k` is `+inf` or does not fit in 32 bits.
fn merge_squared(points: &[Point], radii: &[Option<u64>], others: &[Disk]) -> Option<Vec<u32>> {
    let mut merged = Vec::with_capacity(points.len() + others.len());
    let (mut i, mut j) = (0, 0);
    while i < points.len() || j < others.len() {
        let point_first = j == others.len()
            || (i < points.len() && (points[i].y, points[i].x) < (others[j].y, others[j].x));
        let k = if point_first {
            i += 1;
            radii[i - 1]
        } else {
            j += 1;
            others[j - 1].k
        };
        merged.push(u32::try_from(k?).ok()?);
    }
    Some(merged)
}

/// `f` applied to every item, in parallel over chunks, in order.
fn chunked_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync + Send) -> Vec<R> {
    const CHUNK: usize = 2048;
    parallel::map(items.chunks(CHUNK).collect(), |chunk| {
        chunk.iter().map(&f).collect::<Vec<_>>()
    })
    .into_iter()
    .flatten()
    .collect()
}

// ---------------------------------------------------------------------------------------------
// Step 1: spur pruning

/// The pruned skeleton `S_p` and the pixels of `S` it lacks.
pub(crate) struct Pruned {
    pub skeleton: BinaryImage,
    /// Padded indices of `S and not S_p`: the spurs, then what re-thinning deleted.
    pub removed: Vec<u32>,
}

/// The spur limit of step 1: a piece is short enough with at most `length` pixels plus
/// `width` % of the branch width at the junction pixels it touches.
pub(crate) struct SpurLimit<'a> {
    pub length: u32,
    pub width: u32,
    /// The vertical distances of `M_clean` (for `k` at the junction pixels).
    pub distances: &'a ColumnDistances,
}

/// `S_p` (None when no spur was found, meaning `S_p = S`) and the number of spurs pruned.
///
/// A spur is a component of `S and not J` (the `pieces`) holding an end point (a skeleton pixel
/// with exactly one skeleton neighbour), 8-adjacent to a junction pixel, and of at most
/// `limit.length + widening(K, limit.width)` pixels, where `K` is the largest `k` of the junction
/// pixels it is adjacent to ([`widening`]).
pub(crate) fn prune_spurs(
    skeleton: &BinaryImage,
    junction: &BinaryImage,
    pieces: &Components,
    limit: &SpurLimit<'_>,
) -> (Option<Pruned>, u64) {
    if limit.length == 0 && limit.width == 0 {
        return (None, 0);
    }
    let max_len = u64::from(limit.length);
    // Without widening, only pieces of at most `length` pixels can be spurs: the others are
    // skipped unread.
    let candidate = |label: usize| limit.width > 0 || pieces.sizes[label] <= max_len;
    let (mut has_end, mut touches_junction) =
        (vec![false; pieces.count()], vec![false; pieces.count()]);
    // K of each piece: the largest k of the junction pixels it touches (None: +inf).
    let mut widest = vec![Some(0u64); pieces.count()];
    let stride = skeleton.stride;
    let pixels =
        |run: Run| (run.start..run.end).map(move |x| skeleton.index(run.row as usize, x as usize));
    for (run, &label) in pieces.runs.iter().zip(&pieces.labels) {
        let label = label as usize;
        if !candidate(label) {
            continue;
        }
        for p in pixels(*run) {
            has_end[label] |= neighbourhood(&skeleton.data, p, stride).count_ones() == 1;
            let near = neighbourhood(&junction.data, p, stride);
            touches_junction[label] |= near != 0;
            if limit.width > 0 && near != 0 {
                for q in neighbours(p, stride)
                    .into_iter()
                    .filter(|&q| junction.data[q] != 0)
                {
                    let (y, x) = (q / stride - 1, q % stride - 1);
                    let k = limit.distances.squared(y, x);
                    widest[label] = widest[label].zip(k).map(|(a, b)| a.max(b));
                }
            }
        }
    }
    let short = |label: usize| match widening(widest[label], limit.width) {
        Some(extra) => pieces.sizes[label] <= max_len.saturating_add(extra),
        None => true,
    };
    let spur = |label: usize| {
        candidate(label) && has_end[label] && touches_junction[label] && short(label)
    };
    let count = (0..pieces.count()).filter(|&l| spur(l)).count() as u64;
    if count == 0 {
        return (None, 0);
    }
    let mut pruned = skeleton.clone();
    let mut removed = Vec::new();
    for (run, &label) in pieces.runs.iter().zip(&pieces.labels) {
        if spur(label as usize) {
            for p in pixels(*run) {
                pruned.data[p] = 0;
                removed.push(p as u32);
            }
        }
    }
    // One pass of stage 3's thinning removes the knot a spur leaves at its junction; S was
    // thinned to a fixed point, so it starts from the spurs' neighbours.
    let rethinned = rethin(&mut pruned, Method::Zhang, &removed);
    removed.extend(rethinned);
    let pruned = Pruned {
        skeleton: pruned,
        removed,
    };
    (Some(pruned), count)
}

// ---------------------------------------------------------------------------------------------
// Step 3: exact squared distance to the background

/// Vertical distance `g(y, x)` from each pixel to the nearest background pixel of its column
/// (`FAR` when the column has none; pixels outside the image are not background).
///
/// Stored in stripes of `STRIPE` columns, each stripe row-major, so that every stripe is swept
/// top-down and bottom-up by one thread over contiguous memory; in 16 bits when the image is
/// less than 65535 rows tall (half the memory traffic, and SSE2 has 16-bit saturating adds).
pub(crate) enum ColumnDistances {
    Short(Stripes<u16>),
    Long(Stripes<u32>),
}

const STRIPE: usize = 64;

/// An unsigned distance type of [`Stripes`].
pub(crate) trait Distance: Copy + Ord + Send + Sync + Default {
    const FAR: Self;
    /// `r + 1` over foreground (saturating: `FAR` stays `FAR`), 0 over background.
    fn step(self, foreground: u8) -> Self;
    /// `min(self, other)` as `self - (self -sat other)`: SSE2 has saturating subtraction but
    /// no unsigned minimum, and this form vectorizes.
    fn min_sat(self, other: Self) -> Self;
    fn squared(self) -> u64;
}

/// Implements [`Distance`] for an unsigned integer type.
macro_rules! distance {
    ($t:ty) => {
        impl Distance for $t {
            const FAR: Self = <$t>::MAX;
            #[inline(always)]
            fn step(self, foreground: u8) -> Self {
                // Branch-free, so that the sweeps vectorize.
                self.saturating_add(1) & (0 as $t).wrapping_sub(<$t>::from(foreground != 0))
            }
            #[inline(always)]
            fn min_sat(self, other: Self) -> Self {
                self - self.saturating_sub(other)
            }
            #[inline(always)]
            fn squared(self) -> u64 {
                u64::from(self) * u64::from(self)
            }
        }
    };
}

distance!(u16);
distance!(u32);

/// `g` of one image in one distance type.
pub(crate) struct Stripes<T> {
    rows: usize,
    cols: usize,
    data: Vec<T>,
}

/// One row of a sweep: runs grow over foreground; `g` takes the run (first sweep) or the
/// smaller of both (second). Full-width stripes go through fixed-size arrays, which vectorize.
#[inline(always)]
fn sweep_row<T: Distance>(target: &mut [T], run: &mut [T], source: &[u8], second: bool) {
    #[inline(always)]
    fn kernel<T: Distance, const SECOND: bool>(target: &mut [T], run: &mut [T], source: &[u8]) {
        // Two simple loops rather than one: LLVM vectorizes these, not the fused form.
        for (r, &m) in run.iter_mut().zip(source) {
            *r = r.step(m);
        }
        for (g, &r) in target.iter_mut().zip(run.iter()) {
            *g = if SECOND { g.min_sat(r) } else { r };
        }
    }
    if let (Ok(t), Ok(r), Ok(s)) = (
        <&mut [T; STRIPE]>::try_from(&mut *target),
        <&mut [T; STRIPE]>::try_from(&mut *run),
        <&[u8; STRIPE]>::try_from(source),
    ) {
        if second {
            kernel::<T, true>(t, r, s);
        } else {
            kernel::<T, false>(t, r, s);
        }
        return;
    }
    if second {
        kernel::<T, true>(target, run, source);
    } else {
        kernel::<T, false>(target, run, source);
    }
}

impl<T: Distance> Stripes<T> {
    fn new(mask: &BinaryImage) -> Self {
        let (rows, cols) = (mask.rows, mask.cols);
        let mut data = vec![T::default(); cols.div_ceil(STRIPE) * rows * STRIPE];
        let stripes: Vec<_> = data.chunks_mut(rows * STRIPE).enumerate().collect();
        parallel::map(stripes, |(s, stripe)| {
            let x0 = s * STRIPE;
            let width = STRIPE.min(cols - x0);
            let row = |y: usize| &mask.row(y)[x0..x0 + width];
            let mut run = [T::FAR; STRIPE];
            for y in 0..rows {
                let target = &mut stripe[y * STRIPE..y * STRIPE + width];
                sweep_row(target, &mut run[..width], row(y), false);
            }
            run = [T::FAR; STRIPE];
            for y in (0..rows).rev() {
                let target = &mut stripe[y * STRIPE..y * STRIPE + width];
                sweep_row(target, &mut run[..width], row(y), true);
            }
        });
        Self { rows, cols, data }
    }

    #[inline]
    fn get(&self, y: usize, x: usize) -> T {
        self.data[((x / STRIPE) * self.rows + y) * STRIPE + x % STRIPE]
    }

    /// See [`ColumnDistances::squared`].
    fn squared(&self, y: usize, x: usize) -> Option<u64> {
        let square = |g: T| if g == T::FAR { u64::MAX } else { g.squared() };
        let mut best = square(self.get(y, x));
        let mut dx = 1;
        loop {
            let dx2 = (dx as u64) * (dx as u64);
            let (left, right) = (x >= dx, x + dx < self.cols);
            if dx2 >= best || !(left || right) {
                break;
            }
            if left {
                best = best.min(dx2.saturating_add(square(self.get(y, x - dx))));
            }
            if right {
                best = best.min(dx2.saturating_add(square(self.get(y, x + dx))));
            }
            dx += 1;
        }
        (best != u64::MAX).then_some(best)
    }
}

impl ColumnDistances {
    pub fn new(mask: &BinaryImage) -> Self {
        // A run can be at most `rows` long, which must stay below FAR.
        if mask.rows < usize::from(u16::MAX) {
            Self::Short(Stripes::new(mask))
        } else {
            Self::Long(Stripes::new(mask))
        }
    }

    /// `k(y, x)`: the exact squared Euclidean distance to the nearest background pixel of the
    /// image, None (`+inf`) when the image has no background pixel.
    ///
    /// `k = min over x' of (x - x')^2 + g(y, x')^2`; columns with `(x - x')^2` at or above the best
    /// value so far cannot lower it, so the search stops there.
    pub fn squared(&self, y: usize, x: usize) -> Option<u64> {
        match self {
            Self::Short(g) => g.squared(y, x),
            Self::Long(g) => g.squared(y, x),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Step 4: the conflict test

/// The conflict inequality of `docs/clearance.md`, literally: is a pixel at squared distance `d2`
/// from `q` within `D + sqrt(k(q))` of it? `k = None` is `+inf` (always a conflict). Exact in
/// 128-bit integers.
#[cfg(test)]
pub(crate) fn in_conflict(d2: u64, clearance: u32, k: Option<u64>) -> bool {
    let Some(k) = k else { return true };
    let dd = i128::from(clearance) * i128::from(clearance);
    let m = i128::from(d2) - dd - i128::from(k);
    m <= 0 || m * m <= 4 * dd * i128::from(k)
}

/// The largest squared distance in conflict with a pixel of radius `k`: `D^2 + k + isqrt(4 D^2 k)`
/// (`u64::MAX` for `k = +inf`).
///
/// `m <= 0 or m^2 <= N` is, for an integer `m` and `N >= 0`, the same as `m <= isqrt(N)`; with
/// `m = d2 - D^2 - k` that is `d2 <= D^2 + k + isqrt(4 D^2 k)`. So the pair test becomes one
/// comparison with a per-pixel threshold; a unit test checks it against [`in_conflict`].
pub(crate) fn reach(clearance: u32, k: Option<u64>) -> u64 {
    let Some(k) = k else { return u64::MAX };
    let dd = u64::from(clearance) * u64::from(clearance);
    // 4 D^2 k < 2^34 * 2^62: no overflow in 128 bits; the root is below 2^48.
    let root = isqrt(4 * u128::from(dd) * u128::from(k));
    dd.saturating_add(k).saturating_add(root)
}

/// `K*`, the squared radius `k` of a pixel widened by `percent` % of its width `2 sqrt(k)`:
/// `floor((100 + 2 percent)^2 k / 10000)`, so that `sqrt(K*)` is `(1 + 2 percent / 100) sqrt(k)`
/// rounded down to the next root of an integer. `percent = 0` is `k` itself; None (`+inf`)
/// stays None; beyond `u64::MAX` it saturates, where every squared distance is within reach.
pub(crate) fn widened(k: Option<u64>, percent: u32) -> Option<u64> {
    if percent == 0 {
        return k;
    }
    let factor = u128::from(100 + 2 * percent).pow(2);
    k.map(|k| u64::try_from(factor * u128::from(k) / 10_000).unwrap_or(u64::MAX))
}

/// `floor(percent / 100 * 2 sqrt(K))`, `percent` % of the width of a pixel whose squared radius
/// is `K`, as `isqrt(floor(percent^2 K / 2500))`; None (unbounded) for `K = +inf`, except that
/// `percent = 0` is always 0.
pub(crate) fn widening(k: Option<u64>, percent: u32) -> Option<u64> {
    if percent == 0 {
        return Some(0);
    }
    k.map(|k| isqrt(u128::from(percent).pow(2) * u128::from(k) / 2500))
}

/// Stage 6 with width-adaptive boxes: each pixel `(y, x)` of `junction` marks rows
/// `y - (b - 1 - b/2) - e ..= y + b/2 + e` and the same offsets in columns (clipped), where
/// `b = junction_box` and `e = widening(k(y, x), percent)`; an unbounded `e` marks the image.
/// With `e = 0` everywhere this is [`crate::morphology::dilate_box`].
pub(crate) fn width_boxes(
    junction: &BinaryImage,
    distances: &ColumnDistances,
    junction_box: u32,
    percent: u32,
) -> BinaryImage {
    let mut out = junction.zeros_like();
    let b = junction_box as u64;
    let (before, after) = (b - 1 - b / 2, b / 2);
    let (rows, cols) = (junction.rows as u64, junction.cols as u64);
    for y in 0..junction.rows {
        let mut xs = Vec::new();
        for_each_run(junction.row(y), |start, end| xs.extend(start..end));
        for x in xs {
            let Some(e) = widening(distances.squared(y, x), percent) else {
                for r in 0..junction.rows {
                    out.row_mut(r).fill(1);
                }
                return out;
            };
            let (y, x) = (y as u64, x as u64);
            let span = |at: u64, size: u64| {
                let lo = at.saturating_sub(before.saturating_add(e));
                let hi = at.saturating_add(after).saturating_add(e).min(size - 1);
                (lo as usize, hi as usize)
            };
            let ((y0, y1), (x0, x1)) = (span(y, rows), span(x, cols));
            for r in y0..=y1 {
                out.row_mut(r)[x0..=x1].fill(1);
            }
        }
    }
    out
}

/// Junction merging (`docs/clearance.md`): `junction` with the bridges that join its clusters.
///
/// A bridge is a component of `skeleton and not junction` 8-adjacent to pixels of two or more
/// components of `junction` and of at most `widening(K, percent)` pixels, `K` the largest `k` of
/// the junction pixels adjacent to it (no limit for `K = +inf`). `percent = 0` merges nothing.
pub(crate) fn merge_junctions(
    skeleton: &BinaryImage,
    junction: &BinaryImage,
    distances: &ColumnDistances,
    percent: u32,
) -> BinaryImage {
    let mut out = junction.clone();
    if percent == 0 {
        return out;
    }
    const NONE: u32 = u32::MAX;
    let clusters = label8(junction);
    let mut cluster_of = vec![NONE; junction.data.len()];
    for (run, &label) in clusters.runs.iter().zip(&clusters.labels) {
        let row = junction.index(run.row as usize, 0);
        cluster_of[row + run.start as usize..row + run.end as usize].fill(label);
    }
    let pieces = label8_excluding(skeleton, junction);
    let stride = skeleton.stride;
    // Per piece: the first cluster it touches, whether it touches another, and K (None: +inf).
    let mut first = vec![NONE; pieces.count()];
    let mut joins = vec![false; pieces.count()];
    let mut widest = vec![Some(0u64); pieces.count()];
    for (run, &label) in pieces.runs.iter().zip(&pieces.labels) {
        let label = label as usize;
        for x in run.start..run.end {
            let p = skeleton.index(run.row as usize, x as usize);
            for q in neighbours(p, stride) {
                let cluster = cluster_of[q];
                if cluster == NONE {
                    continue;
                }
                if first[label] == NONE {
                    first[label] = cluster;
                }
                joins[label] |= first[label] != cluster;
                let k = distances.squared(q / stride - 1, q % stride - 1);
                widest[label] = widest[label].zip(k).map(|(a, b)| a.max(b));
            }
        }
    }
    let bridge = |label: usize| {
        joins[label]
            && widening(widest[label], percent).is_none_or(|limit| pieces.sizes[label] <= limit)
    };
    for (run, &label) in pieces.runs.iter().zip(&pieces.labels) {
        if bridge(label as usize) {
            let row = out.index(run.row as usize, 0);
            out.data[row + run.start as usize..row + run.end as usize].fill(1);
        }
    }
    out
}

/// A segment pixel: position, segment label and [`reach`] of its radius, at `D` and at the
/// relieved `D - relief` ([`Relief`]); `relieved` pixels are tested against the others'
/// `relaxed` reach.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Point {
    pub y: u32,
    pub x: u32,
    pub segment: u32,
    pub reach: u64,
    pub relaxed: u64,
    pub relieved: bool,
}

/// Side of the grid cells of the pair search.
const CELL: usize = 16;
/// Segment label of a cell holding more than one segment.
const MIXED: u32 = u32::MAX;

fn square_gap(a: u64, b: u64) -> u64 {
    a.abs_diff(b).pow(2)
}

/// For each point, whether a point of another segment is within that point's reach of it (its
/// `relaxed` reach when the first point is `relieved`; `relaxed <= reach`).
///
/// Points are bucketed in `CELL` x `CELL` cells. Each cell keeps the largest reach of its points
/// and its segment (or `MIXED`); a cell `B` is a candidate for cell `A` when their boxes come
/// within `B`'s largest reach and they do not hold one and the same segment. Each point then
/// searches its cell's candidates, nearest first, and stops at the first conflict.
pub(crate) fn conflicts(points: &[Point], rows: usize, cols: usize) -> Vec<bool> {
    let (grid_w, grid_h) = (cols.div_ceil(CELL), rows.div_ceil(CELL));
    let cell_of = |p: &Point| (p.y as usize / CELL) * grid_w + p.x as usize / CELL;
    // Counting sort of the points by cell.
    let mut start = vec![0u32; grid_w * grid_h + 1];
    for p in points {
        start[cell_of(p) + 1] += 1;
    }
    for c in 0..grid_w * grid_h {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; points.len()];
    for (i, p) in points.iter().enumerate() {
        let c = cell_of(p);
        order[fill[c] as usize] = i as u32;
        fill[c] += 1;
    }
    let sorted: Vec<Point> = order.iter().map(|&i| points[i as usize]).collect();
    let cell = |c: usize| &sorted[start[c] as usize..start[c + 1] as usize];
    let mut segment = vec![MIXED; grid_w * grid_h];
    let mut max_reach = vec![0u64; grid_w * grid_h];
    for c in 0..grid_w * grid_h {
        if let Some(first) = cell(c).first() {
            let uniform = cell(c).iter().all(|p| p.segment == first.segment);
            segment[c] = if uniform { first.segment } else { MIXED };
            max_reach[c] = cell(c).iter().map(|p| p.reach).max().unwrap_or(0);
        }
    }
    // Squared gap between the pixel boxes of two cells along one axis (cell indices a and b).
    let box_gap = |a: usize, b: usize| -> u64 {
        let gap = a.abs_diff(b).saturating_sub(1) * CELL + usize::from(a != b);
        (gap as u64).pow(2)
    };
    // The occupied cells, one bit each, so that a thick branch's wide reach is searched only
    // where there are points (its window can span hundreds of mostly empty cells).
    let words = grid_w.div_ceil(64);
    let mut occupied = vec![0u64; words * grid_h];
    for c in (0..grid_w * grid_h).filter(|&c| !cell(c).is_empty()) {
        occupied[(c / grid_w) * words + (c % grid_w) / 64] |= 1 << ((c % grid_w) % 64);
    }
    let mut candidates: Vec<Vec<u32>> = vec![Vec::new(); grid_w * grid_h];
    for b in (0..grid_w * grid_h).filter(|&b| !cell(b).is_empty()) {
        let (bx, by) = (b % grid_w, b / grid_w);
        let extent = (isqrt(max_reach[b].into()) as usize).min(rows + cols) / CELL + 1;
        let (x0, x1) = (bx.saturating_sub(extent), (bx + extent + 1).min(grid_w));
        for ay in by.saturating_sub(extent)..(by + extent + 1).min(grid_h) {
            for_each_bit(&occupied[ay * words..(ay + 1) * words], x0..x1, |ax| {
                let a = ay * grid_w + ax;
                let same = segment[a] != MIXED && segment[a] == segment[b];
                if !same && box_gap(ax, bx) + box_gap(ay, by) <= max_reach[b] {
                    candidates[a].push(b as u32);
                }
            });
        }
    }
    for (a, list) in candidates.iter_mut().enumerate() {
        let (ax, ay) = (a % grid_w, a / grid_w);
        list.sort_by_key(|&b| {
            let (bx, by) = (b as usize % grid_w, b as usize / grid_w);
            (ax.abs_diff(bx).max(ay.abs_diff(by)), b)
        });
    }

    let search = |p: &Point| {
        candidates[cell_of(p)].iter().any(|&b| {
            let b = b as usize;
            if segment[b] == p.segment {
                return false;
            }
            // Nearest pixel of cell b's box to p.
            let (bx, by) = ((b % grid_w) * CELL, (b / grid_w) * CELL);
            let nx = (p.x as usize).clamp(bx, bx + CELL - 1) as u64;
            let ny = (p.y as usize).clamp(by, by + CELL - 1) as u64;
            if square_gap(p.x.into(), nx) + square_gap(p.y.into(), ny) > max_reach[b] {
                return false;
            }
            cell(b).iter().any(|q| {
                let limit = if p.relieved { q.relaxed } else { q.reach };
                q.segment != p.segment
                    && square_gap(p.x.into(), q.x.into()) + square_gap(p.y.into(), q.y.into())
                        <= limit
            })
        })
    };
    let hits = chunked_map(&sorted, search);
    let mut out = vec![false; points.len()];
    for (&i, hit) in order.iter().zip(hits) {
        out[i as usize] = hit;
    }
    out
}

/// Calls `f(x)` for every set bit `x` in `range` of a bit row (bit `x % 64` of word `x / 64`).
fn for_each_bit(row: &[u64], range: std::ops::Range<usize>, mut f: impl FnMut(usize)) {
    if range.is_empty() {
        return;
    }
    let words = row.iter().enumerate().take((range.end - 1) / 64 + 1);
    for (w, &word) in words.skip(range.start / 64) {
        let (lo, hi) = ((w * 64).max(range.start), ((w + 1) * 64).min(range.end));
        // The bits lo..hi of this word.
        let span = (hi - lo) as u32;
        let mask = if span == 64 {
            !0
        } else {
            ((1u64 << span) - 1) << (lo % 64)
        };
        let mut bits = word & mask;
        while bits != 0 {
            f(w * 64 + bits.trailing_zeros() as usize);
            bits &= bits - 1;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Step 4b: folds

/// The fold test of step 4 (`docs/clearance.md`, "Folds"): the fold percentage `f` and
/// `isqrt(k(q))` of every point, unwidened (None: `+inf`).
pub(crate) struct Fold<'a> {
    pub percent: u32,
    pub roots: &'a [Option<u64>],
}

impl Fold<'_> {
    /// Whether `q`, `hops` steps from `p` (of width root `root`) along their segment, folds
    /// `p`: within `p`'s reach (as in [`conflicts`]) and `100 h > f max(c, w)`, with `c` their
    /// Chebyshev distance and `w = 2 isqrt(k(p))` the width at `p`. Neither depends on `D` nor
    /// on the widened radius, so a larger `D` or width percentage only adds folds.
    fn folds(&self, p: &Point, q: &Point, root: u64, hops: u64) -> bool {
        let limit = if p.relieved { q.relaxed } else { q.reach };
        let d2 = square_gap(p.x.into(), q.x.into()) + square_gap(p.y.into(), q.y.into());
        let chebyshev = u64::from(p.x.abs_diff(q.x).max(p.y.abs_diff(q.y)));
        d2 <= limit
            && 100 * hops
                > u64::from(self.percent).saturating_mul(chebyshev.max(2u64.saturating_mul(root)))
    }

    /// `f max(c, w) / 100` for the least `c`, 1: no pixel of width root `root` folds with a
    /// pixel this many steps away or fewer.
    fn least_steps(&self, root: u64) -> u64 {
        u64::from(self.percent).saturating_mul(2u64.saturating_mul(root).max(1)) / 100
    }
}

/// For each point, whether a point `q` of its own segment is within its reach (as in
/// [`conflicts`]) and more than `f` % of their Chebyshev distance (at least of the width at
/// `p`) steps away along the segment: a segment that turns back on itself, as two close
/// branches the mask joins at one end do, while a straight stretch is as many steps long as
/// its Chebyshev length.
///
/// Segments too short to hold such a pair are skipped; the others are searched one per task.
pub(crate) fn fold_conflicts(points: &[Point], fold: &Fold<'_>) -> Vec<bool> {
    let mut out = vec![false; points.len()];
    let Some(last) = points.iter().map(|p| p.segment as usize).max() else {
        return out;
    };
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); last + 1];
    for (i, p) in points.iter().enumerate() {
        members[p.segment as usize].push(i as u32);
    }
    // No pair of a segment of n pixels is more than n - 1 steps apart; without background
    // (`k = +inf`) no pixel folds.
    let long: Vec<&[u32]> = members
        .iter()
        .filter(|m| {
            let least = m.iter().filter_map(|&i| fold.roots[i as usize]).min();
            least.is_some_and(|r| (m.len() as u64).saturating_sub(1) > fold.least_steps(r))
        })
        .map(Vec::as_slice)
        .collect();
    for folded in parallel::map(long, |m| fold_segment(points, fold, m)) {
        for i in folded {
            out[i as usize] = true;
        }
    }
    out
}

/// Steps along one segment between its pixels: positions along the path or cycle when every
/// pixel has at most two neighbours in it (always so with junction threshold 13 or less, as a
/// third neighbour makes a junction), else breadth-first search.
enum Steps {
    Path(Vec<u32>),
    Cycle(Vec<u32>),
    Search,
}

/// The 8-neighbours of each pixel of a segment, as indices into its pixels.
pub(crate) struct Adjacency {
    start: Vec<u32>,
    list: Vec<u32>,
}

impl Adjacency {
    /// The adjacency of `pixels`, `(y, x)` in raster order.
    fn new(pixels: &[(u32, u32)]) -> Self {
        let mut start = Vec::with_capacity(pixels.len() + 1);
        let mut list = Vec::with_capacity(2 * pixels.len());
        start.push(0);
        // Where each row's pixels begin in the list, from the first row on (one past the end).
        let top = pixels.first().map_or(0, |p| p.0);
        let rows = pixels.last().map_or(0, |p| (p.0 - top) as usize + 1);
        let mut row_start = vec![0usize; rows + 2];
        for p in pixels {
            row_start[(p.0 - top) as usize + 1] += 1;
        }
        for r in 0..=rows {
            row_start[r + 1] += row_start[r];
        }
        for &(y, x) in pixels {
            let r = (y - top) as usize;
            for v in r.saturating_sub(1)..(r + 2).min(rows) {
                let row = &pixels[row_start[v]..row_start[v + 1]];
                let from = row.partition_point(|p| p.1 + 1 < x);
                let near = row[from..].iter().take_while(|p| p.1 <= x + 1);
                for (k, &p) in near.enumerate() {
                    if p != (y, x) {
                        list.push((row_start[v] + from + k) as u32);
                    }
                }
            }
            start.push(list.len() as u32);
        }
        Self { start, list }
    }

    fn of(&self, j: usize) -> &[u32] {
        &self.list[self.start[j] as usize..self.start[j + 1] as usize]
    }

    fn len(&self) -> usize {
        self.start.len() - 1
    }
}

/// The folded points of the segment whose points are `members` (indices into `points`, in
/// raster order).
///
/// Along a path or cycle, each point scans the positions outwards from the fewest steps a fold
/// needs. Ahead, the distance to the scanned point changes by at most `sqrt 2` a step and its
/// Chebyshev distance by at most 1, while the steps grow by 1: a point beyond the segment's
/// largest reach, or farther than `100 h / f`, lets the scan skip the steps that cannot come
/// back, so a stretch that does not turn back costs a few steps a point. Otherwise (a pixel
/// with three neighbours) every pair is tested, with breadth-first steps.
fn fold_segment(points: &[Point], fold: &Fold<'_>, members: &[u32]) -> Vec<u32> {
    let n = members.len();
    let at = |j: usize| &points[members[j] as usize];
    // Without background (`k = +inf` everywhere) nothing gets here.
    let root = |j: usize| fold.roots[members[j] as usize].unwrap_or(u64::MAX);
    let folds = |j: usize, k: usize, hops: u64| fold.folds(at(j), at(k), root(j), hops);
    let pixels: Vec<(u32, u32)> = (0..n).map(|j| (at(j).y, at(j).x)).collect();
    let adjacency = Adjacency::new(&pixels);
    let widest = (0..n).map(|j| at(j).reach).max().unwrap_or(0);
    let (pos, cycle) = match path_positions(&adjacency) {
        Steps::Path(pos) => (pos, false),
        Steps::Cycle(pos) => (pos, true),
        Steps::Search => {
            // Beyond `cap` steps every pair within reach folds: `c <= isqrt(widest)` there.
            let folded = (0..n).filter(|&j| {
                let chebyshev = isqrt(widest.into()).max(2u64.saturating_mul(root(j)));
                let cap = u64::from(fold.percent).saturating_mul(chebyshev) / 100 + 1;
                let steps = bounded_search(&adjacency, j, cap);
                (0..n).any(|k| folds(j, k, u64::from(steps[k])))
            });
            return folded.map(|j| members[j]).collect();
        }
    };
    let mut order = vec![0usize; n];
    for (j, &i) in pos.iter().enumerate() {
        order[i as usize] = j;
    }
    let reach = (widest as f64).sqrt();
    let per_step = 100.0 / f64::from(fold.percent);
    // Along a straight run `c = h`, so for f >= 100 no pair within one folds.
    let runs = (!cycle && fold.percent >= 100)
        .then(|| StraightRuns::new(&order.iter().map(|&j| pixels[j]).collect::<Vec<_>>()));
    let mut folded = Vec::new();
    for (i, &j) in order.iter().enumerate() {
        let (py, px) = pixels[j];
        let lead = fold.least_steps(root(j)) as usize + 1;
        // Outwards from i by `lead` steps (or past i's straight runs): both ways along a path,
        // once round a cycle.
        let ways: [(usize, bool, usize); 2] = match &runs {
            _ if cycle => [(n.saturating_sub(lead), true, lead), (0, true, lead)],
            Some(runs) => [
                (n - 1 - i, true, lead.max(runs.ahead[i] + 1)),
                (i, false, lead.max(runs.behind[i] + 1)),
            ],
            None => [(n - 1 - i, true, lead), (i, false, lead)],
        };
        let found = ways.iter().any(|&(last, forward, first)| {
            let mut step = first;
            while step <= last {
                let at_pos = if forward { (i + step) % n } else { i - step };
                let hops = if cycle { step.min(n - step) } else { step };
                let k = order[at_pos];
                if folds(j, k, hops as u64) {
                    return true;
                }
                let (qy, qx) = pixels[k];
                let d2 = square_gap(py.into(), qy.into()) + square_gap(px.into(), qx.into());
                let chebyshev = f64::from(py.abs_diff(qy).max(px.abs_diff(qx)));
                // No pixel `t` steps ahead folds p while the distance, down by at most
                // `1.5 t`, stays beyond the widest reach, nor while the Chebyshev distance,
                // down by at most `t`, stays at least `100 (step + t) / f` (`h <= step + t`).
                // 1 px margins cover the rounding.
                let beyond = ((d2 as f64).sqrt() - reach - 1.0) / 1.5;
                let outruns = (chebyshev - per_step * step as f64 - 1.0) / (1.0 + per_step);
                let ahead = beyond.max(outruns);
                step += if ahead >= 2.0 { ahead as usize } else { 1 };
            }
            false
        });
        if found {
            folded.push(members[j]);
        }
    }
    folded
}

/// For each position of a path, how many steps ahead of it and behind it stay on one straight
/// run: steps that all share one nonzero `dx`, or one nonzero `dy`. Between two pixels of a
/// run the Chebyshev distance equals the steps along it.
struct StraightRuns {
    ahead: Vec<usize>,
    behind: Vec<usize>,
}

impl StraightRuns {
    fn new(path: &[(u32, u32)]) -> Self {
        let n = path.len();
        let delta = |a: u32, b: u32| i64::from(b) - i64::from(a);
        let steps: Vec<(i64, i64)> = path
            .windows(2)
            .map(|w| (delta(w[0].0, w[1].0), delta(w[0].1, w[1].1)))
            .collect();
        // Per component, the runs of equal nonzero values ending at each step, read forwards
        // (behind the position after it) and backwards (ahead of the position before it).
        let mut ahead = vec![0usize; n];
        let mut behind = vec![0usize; n];
        for c in [0, 1] {
            let part = |s: &(i64, i64)| if c == 0 { s.0 } else { s.1 };
            for (t, run) in run_lengths(steps.iter().map(part)).into_iter().enumerate() {
                behind[t + 1] = behind[t + 1].max(run);
            }
            for (t, run) in run_lengths(steps.iter().rev().map(part))
                .into_iter()
                .enumerate()
            {
                let at = steps.len() - 1 - t;
                ahead[at] = ahead[at].max(run);
            }
        }
        Self { ahead, behind }
    }
}

/// For each value, how many values up to it in a row equal it, 0 for a 0.
fn run_lengths(values: impl Iterator<Item = i64>) -> Vec<usize> {
    let mut last = (0, 0);
    values
        .map(|v| {
            let run = match v {
                0 => 0,
                _ if v == last.0 => last.1 + 1,
                _ => 1,
            };
            last = (v, run);
            run
        })
        .collect()
}

/// Positions along the segment when it is a path or a cycle (every pixel with at most two
/// neighbours), else [`Steps::Search`].
fn path_positions(adjacency: &Adjacency) -> Steps {
    let n = adjacency.len();
    if (0..n).any(|j| adjacency.of(j).len() > 2) {
        return Steps::Search;
    }
    // A path starts at an end; a cycle (no end) anywhere.
    let end = (0..n).find(|&j| adjacency.of(j).len() < 2);
    let mut pos = vec![u32::MAX; n];
    let (mut previous, mut current) = (usize::MAX, end.unwrap_or(0));
    for step in 0..n {
        pos[current] = step as u32;
        let next = adjacency
            .of(current)
            .iter()
            .map(|&k| k as usize)
            .find(|&k| k != previous && pos[k] == u32::MAX);
        match next {
            Some(k) => (previous, current) = (current, k),
            None => break,
        }
    }
    debug_assert!(pos.iter().all(|&p| p != u32::MAX), "a segment is connected");
    if end.is_some() {
        Steps::Path(pos)
    } else {
        Steps::Cycle(pos)
    }
}

/// Steps from `source` to every pixel within `cap` steps (`u32::MAX` beyond).
fn bounded_search(adjacency: &Adjacency, source: usize, cap: u64) -> Vec<u32> {
    let mut dist = vec![u32::MAX; adjacency.len()];
    dist[source] = 0;
    let mut queue = std::collections::VecDeque::from([source]);
    while let Some(j) = queue.pop_front() {
        if u64::from(dist[j]) >= cap {
            continue;
        }
        for &k in adjacency.of(j) {
            if dist[k as usize] == u32::MAX {
                dist[k as usize] = dist[j] + 1;
                queue.push_back(k as usize);
            }
        }
    }
    dist
}

// ---------------------------------------------------------------------------------------------
// Step 6: the inscribed disks

/// A buffer pixel and its `k` (None: `+inf`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Disk {
    pub y: u32,
    pub x: u32,
    pub k: Option<u64>,
}

/// Rows per band of the disk painting.
const DISK_BAND: usize = 48;

/// The union of the disks `{q : |q - c|^2 < k(c)}` of `centres` (sorted by row), clipped to the
/// image. Each disk lies inside the mask, as `k` is the squared distance to its background.
///
/// The disks of neighbouring skeleton pixels overlap almost entirely, so painting each one
/// would write most pixels many times over. Instead each disk row only records its span in
/// `end_of[start] = max(end)`, and one running maximum per row paints the union of the spans.
/// Half-widths shrink monotonically away from the centre row, so each disk finds them
/// incrementally from `isqrt(k - 1)` at its centre row.
pub(crate) fn inscribed_disks(like: &BinaryImage, centres: &[Disk]) -> BinaryImage {
    let mut out = like.zeros_like();
    if centres.is_empty() {
        return out;
    }
    if centres.iter().any(|c| c.k.is_none()) {
        // No background at all: one disk covers the image.
        for y in 0..out.rows {
            out.row_mut(y).fill(1);
        }
        return out;
    }
    debug_assert!(centres.windows(2).all(|w| w[0].y <= w[1].y));
    // k >= 1 inside the mask; dy^2 + dx^2 < k is dy^2 + dx^2 <= k - 1.
    let inner = |c: &Disk| c.k.unwrap_or(1).saturating_sub(1);
    let reach = centres
        .iter()
        .map(|c| isqrt(inner(c).into()))
        .max()
        .unwrap_or(0) as usize;
    let (rows, cols, stride) = (out.rows, out.cols, out.stride);
    let bands: Vec<(usize, &mut [u8])> = out.data[stride..stride * (rows + 1)]
        .chunks_mut(stride * DISK_BAND)
        .enumerate()
        .map(|(i, chunk)| (i * DISK_BAND, chunk))
        .collect();
    parallel::map(bands, |(top, band)| {
        let height = band.len() / stride;
        let bottom = top + height; // exclusive
                                   // end_of[r * cols + a]: one past the furthest end of a span starting at column a. A
                                   // per-thread buffer that each row leaves zeroed again, so that no call clears it whole.
        let mut end_of = SPAN_ENDS.with(|b| std::mem::take(&mut *b.borrow_mut()));
        if end_of.len() < height * cols {
            end_of = vec![0u32; height * cols];
        }
        let (mut lo, mut hi) = (vec![cols; height], vec![0usize; height]);
        let first = centres.partition_point(|c| (c.y as usize) + reach < top);
        let last = centres.partition_point(|c| (c.y as usize) < bottom + reach);
        for c in &centres[first..last] {
            let (cy, cx, inner) = (c.y as usize, c.x as usize, inner(c));
            let half_height = isqrt(inner.into()) as usize;
            let (y0, y1) = (
                cy.saturating_sub(half_height).max(top),
                (cy + half_height + 1).min(bottom),
            );
            let mut record = |y: usize, w: usize| {
                let (a, b) = (cx.saturating_sub(w), (cx + w + 1).min(cols));
                let r = y - top;
                let slot = &mut end_of[r * cols + a];
                *slot = (*slot).max(b as u32);
                lo[r] = lo[r].min(a);
                hi[r] = hi[r].max(b);
            };
            // Rows below the centre (from the centre row on), then above it, each walked away
            // from the centre so that the half-width only shrinks.
            for (rows, outward) in [(y0.max(cy)..y1, true), (y0..y1.min(cy), false)] {
                let Some(nearest) = (if outward {
                    rows.clone().next()
                } else {
                    rows.clone().next_back()
                }) else {
                    continue;
                };
                let mut dy = cy.abs_diff(nearest) as u64;
                let mut w = isqrt((inner - dy * dy).into());
                let mut walk = |y: usize| {
                    while w * w > inner - dy * dy {
                        w -= 1;
                    }
                    record(y, w as usize);
                    dy += 1;
                };
                if outward {
                    rows.for_each(&mut walk);
                } else {
                    rows.rev().for_each(&mut walk);
                }
            }
        }
        for r in (0..height).filter(|&r| lo[r] < hi[r]) {
            let ends = &mut end_of[r * cols..(r + 1) * cols];
            let row = &mut band[r * stride + 1..r * stride + 1 + cols];
            // Each union of overlapping spans: start at the next span start, extend to the
            // furthest end of the spans starting inside, paint it in one fill.
            let mut x = lo[r];
            while x < hi[r] {
                if ends[x] == 0 {
                    // Gaps between the spans can be long: skip them a block at a time.
                    const BLOCK: usize = 16;
                    while x + BLOCK <= hi[r]
                        && ends[x..x + BLOCK].iter().fold(0, |any, &e| any | e) == 0
                    {
                        x += BLOCK;
                    }
                    while x < hi[r] && ends[x] == 0 {
                        x += 1;
                    }
                    continue;
                }
                let (start, mut end) = (x, ends[x] as usize);
                let mut scanned = x + 1;
                while scanned < end {
                    let furthest = ends[scanned..end].iter().copied().max().unwrap_or(0) as usize;
                    scanned = end;
                    end = end.max(furthest);
                }
                row[start..end].fill(1);
                x = end;
            }
            ends[lo[r]..hi[r]].fill(0);
        }
        SPAN_ENDS.with(|b| *b.borrow_mut() = end_of);
    });
    out
}

thread_local! {
    /// The span-end buffer of [`inscribed_disks`], all zeros between uses.
    static SPAN_ENDS: std::cell::RefCell<Vec<u32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// `isqrt(n)` through the floating-point root, corrected to be exact (`u64::isqrt` is a slow
/// bit-by-bit loop, and this runs for every disk row and pair threshold).
pub(crate) fn isqrt(n: u128) -> u64 {
    // Through u64 where n fits: u128 <-> f64 conversions are software routines.
    let root = match u64::try_from(n) {
        Ok(small) => (small as f64).sqrt(),
        Err(_) => (n as f64).sqrt(),
    };
    let mut r = u128::from(root as u64);
    while r * r > n {
        r -= 1;
    }
    while (r + 1) * (r + 1) <= n {
        r += 1;
    }
    r as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, render, test_rng};
    use crate::thinning::thin_in_place;
    use crate::topology::junctions;

    /// Brute force: the squared distance to every background pixel of the image.
    fn brute_force(mask: &BinaryImage, y: usize, x: usize) -> Option<u64> {
        let mut best = None;
        for by in 0..mask.rows {
            for (bx, &v) in mask.row(by).iter().enumerate() {
                if v == 0 {
                    let d = square_gap(by as u64, y as u64) + square_gap(bx as u64, x as u64);
                    best = Some(best.map_or(d, |b: u64| b.min(d)));
                }
            }
        }
        best
    }

    /// A deterministic pseudo-random mask: blobs of foreground with background specks.
    fn random_mask(rows: usize, cols: usize, seed: u64, density: u64) -> BinaryImage {
        let mut next = test_rng(seed);
        let mut image = BinaryImage::zeros(rows, cols).unwrap();
        for y in 0..rows {
            for x in 0..cols {
                let i = image.index(y, x);
                image.data[i] = u8::from(next(1000) < density);
            }
        }
        image
    }

    #[test]
    fn squared_distance_equals_brute_force() {
        for (rows, cols, density) in [
            (1, 1, 500),
            (1, 90, 990),
            (70, 1, 970),
            (23, 150, 950),
            (97, 131, 998),
            (64, 64, 300),
            (40, 200, 1000),
        ] {
            for seed in 0..3 {
                let mask = random_mask(rows, cols, seed, density);
                let g = ColumnDistances::new(&mask);
                for y in 0..rows {
                    for x in 0..cols {
                        assert_eq!(
                            g.squared(y, x),
                            brute_force(&mask, y, x),
                            "({y}, {x}) of {rows}x{cols}, seed {seed}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn squared_distance_is_the_same_at_every_thread_count() {
        // Threads meet in a pool: a deadlock fails the test instead of hanging it.
        crate::parallel::finishes_within(60, || {
            let mask = random_mask(90, 300, 5, 995);
            let serial = Stripes::<u16>::new(&mask);
            let parallel = parallel::run(3, || Stripes::<u16>::new(&mask));
            assert_eq!(serial.data, parallel.data);
            // The 32-bit variant (images of 65535 rows or more) gives the same distances.
            let long = Stripes::<u32>::new(&mask);
            assert!(serial
                .data
                .iter()
                .zip(&long.data)
                .all(|(&a, &b)| { (a == u16::MAX && b == u32::MAX) || u32::from(a) == b }));
        });
    }

    #[test]
    fn outside_the_image_is_not_background() {
        // A full image has no background: k = +inf everywhere.
        let full = parse("###\n###");
        assert_eq!(ColumnDistances::new(&full).squared(0, 0), None);
        // The only background pixel is the far corner.
        let mask = parse("####\n####\n###.");
        let g = ColumnDistances::new(&mask);
        assert_eq!(g.squared(0, 0), Some(4 + 9));
        assert_eq!(g.squared(2, 2), Some(1));
        assert_eq!(g.squared(2, 3), Some(0));
    }

    #[test]
    fn conflict_inequality_with_equality_cases() {
        // D = 3, k = 4: the reach is (3 + 2)^2 = 25; equality is a conflict.
        assert!(in_conflict(25, 3, Some(4)));
        assert!(!in_conflict(26, 3, Some(4)));
        assert_eq!(reach(3, Some(4)), 25);
        // D = 0: only d2 <= k conflicts (m <= 0); m = 0 is the equality.
        assert!(in_conflict(9, 0, Some(9)));
        assert!(!in_conflict(10, 0, Some(9)));
        assert_eq!(reach(0, Some(9)), 9);
        // k = 0 (a background pixel): |p - q| <= D.
        assert!(in_conflict(100, 10, Some(0)) && !in_conflict(101, 10, Some(0)));
        // An irrational radius: D = 1, k = 2, |p - q| <= 1 + sqrt 2 = 2.414..., d2 <= 5.828...
        assert!(in_conflict(5, 1, Some(2)) && !in_conflict(6, 1, Some(2)));
        // k = +inf always conflicts.
        assert!(in_conflict(u64::MAX, 0, None) && in_conflict(0, 65535, None));
        assert_eq!(reach(7, None), u64::MAX);
        // The largest values fit: no overflow.
        let big = 1u64 << 61;
        assert!(in_conflict(big, 65535, Some(big)));
        let r = reach(65535, Some(big));
        assert!(in_conflict(r, 65535, Some(big)) && !in_conflict(r + 1, 65535, Some(big)));
    }

    #[test]
    fn isqrt_is_exact() {
        for n in (0u128..5000).chain([u128::from(u64::MAX), 1 << 96, (1 << 96) - 1]) {
            let r = u128::from(isqrt(n));
            assert!(r * r <= n && (r + 1) * (r + 1) > n, "{n}");
        }
        for r in [1u128 << 20, (1 << 32) - 1, 1 << 40, (1 << 48) - 3] {
            assert_eq!(u128::from(isqrt(r * r)), r);
            assert_eq!(u128::from(isqrt(r * r - 1)), r - 1);
        }
    }

    #[test]
    fn reach_is_the_conflict_inequality() {
        for clearance in [0u32, 1, 2, 3, 7, 30, 65535] {
            for k in (0u64..60).chain([99, 100, 101, 1 << 20, (1 << 31) - 1]) {
                let r = reach(clearance, Some(k));
                assert!(in_conflict(r, clearance, Some(k)), "D={clearance} k={k}");
                assert!(
                    !in_conflict(r + 1, clearance, Some(k)),
                    "D={clearance} k={k}"
                );
                for d2 in [0, 1, r / 2, r.saturating_sub(1)]
                    .into_iter()
                    .filter(|&d| d <= r)
                {
                    assert!(in_conflict(d2, clearance, Some(k)));
                }
            }
        }
        // Exhaustively on small values: the conflicts are exactly d2 <= reach.
        for clearance in 0..12 {
            for k in 0..80 {
                let r = reach(clearance, Some(k));
                for d2 in 0..r + 40 {
                    assert_eq!(in_conflict(d2, clearance, Some(k)), d2 <= r);
                }
            }
        }
    }

    fn point(y: u32, x: u32, segment: u32, clearance: u32, k: u64) -> Point {
        Point {
            y,
            x,
            segment,
            reach: reach(clearance, Some(k)),
            relaxed: reach(clearance, Some(k)),
            relieved: false,
        }
    }

    #[test]
    fn set_bits_in_a_range_are_visited_in_order() {
        let row = [0b1011u64 | 1 << 63, 1 | 1 << 5, 1 << 2];
        let visit = |range: std::ops::Range<usize>| {
            let mut out = Vec::new();
            for_each_bit(&row, range, |x| out.push(x));
            out
        };
        assert_eq!(visit(0..192), [0, 1, 3, 63, 64, 69, 130]);
        assert_eq!(visit(1..64), [1, 3, 63]);
        assert_eq!(visit(63..70), [63, 64, 69]);
        assert_eq!(visit(4..63), Vec::<usize>::new());
        assert_eq!(visit(5..5), Vec::<usize>::new());
        assert_eq!(visit(128..131), [130]);
    }

    #[test]
    fn grid_search_equals_all_pairs() {
        // Threads meet in a pool: a deadlock fails the test instead of hanging it.
        crate::parallel::finishes_within(60, || {
            let mut next = test_rng(7);
            for _ in 0..20 {
                let (rows, cols) = (1 + next(150) as usize, 1 + next(150) as usize);
                let clearance = next(40) as u32;
                let points: Vec<Point> = (0..next(200))
                    .map(|_| {
                        let (y, x) = (next(rows as u64) as u32, next(cols as u64) as u32);
                        point(y, x, next(5) as u32, clearance, next(300))
                    })
                    .collect();
                let expected: Vec<bool> = points
                    .iter()
                    .map(|p| {
                        points.iter().any(|q| {
                            let d2 = square_gap(p.y.into(), q.y.into())
                                + square_gap(p.x.into(), q.x.into());
                            q.segment != p.segment && d2 <= q.reach
                        })
                    })
                    .collect();
                assert_eq!(conflicts(&points, rows, cols), expected);
                assert_eq!(
                    parallel::run(2, || conflicts(&points, rows, cols)),
                    expected
                );
            }
        });
    }

    #[test]
    fn conflict_uses_the_radius_of_the_other_pixel() {
        // A thin pixel (k = 1) 10 px from a thick one (k = 25). The thin one conflicts once
        // 10 <= D + 5 (the thick branch's body is within D of it); the thick one only once
        // 10 <= D + 1.
        let at = |clearance| {
            let pts = [point(0, 0, 0, clearance, 1), point(0, 10, 1, clearance, 25)];
            conflicts(&pts, 1, 11)
        };
        assert_eq!(at(4), [false, false]);
        assert_eq!(at(5), [true, false]);
        assert_eq!(at(9), [true, true]);
    }

    fn prune(
        skeleton: &BinaryImage,
        junction: &BinaryImage,
        max_len: u32,
    ) -> (Option<Pruned>, u64) {
        prune_in(skeleton, skeleton, junction, max_len, 0)
    }

    /// [`prune_spurs`] with `k` from `mask`, checking that `removed` is `S and not S_p`.
    fn prune_in(
        mask: &BinaryImage,
        skeleton: &BinaryImage,
        junction: &BinaryImage,
        length: u32,
        width: u32,
    ) -> (Option<Pruned>, u64) {
        let distances = ColumnDistances::new(mask);
        let limit = SpurLimit {
            length,
            width,
            distances: &distances,
        };
        let (pruned, count) = prune_spurs(
            skeleton,
            junction,
            &label8_excluding(skeleton, junction),
            &limit,
        );
        if let Some(p) = &pruned {
            let mut removed = p.removed.clone();
            removed.sort_unstable();
            let lost = skeleton.and_not(&p.skeleton);
            let expected: Vec<u32> = (0..lost.data.len() as u32)
                .filter(|&i| lost.data[i as usize] != 0)
                .collect();
            assert_eq!(removed, expected, "removed is S and not S_p");
        }
        (pruned, count)
    }

    /// A line with a 2-pixel spur at a junction; the line's end pieces are long.
    const SPUR_AT_A_JUNCTION: &str = "
            .............
            .....#.......
            .....#.......
            #############
            .............";

    #[test]
    fn spurs_are_pruned_and_the_knot_rethinned() {
        let skeleton = parse(SPUR_AT_A_JUNCTION);
        // The spur's foot and its three neighbours on the line have 3 or more neighbours.
        let junction = junctions(&skeleton, 13);
        assert_eq!(junction.count(), 4);
        let (pruned, count) = prune(&skeleton, &junction, 2);
        assert_eq!(count, 1);
        assert_eq!(
            render(&pruned.unwrap().skeleton),
            ".............\n".repeat(3) + "#############\n............."
        );
        // "At most" the limit: the line's 4-pixel left end and 6-pixel right end are spurs too
        // once the limit reaches them; 0 prunes nothing.
        assert_eq!(prune(&skeleton, &junction, 1).1, 1);
        assert_eq!(prune(&skeleton, &junction, 4).1, 2);
        assert_eq!(prune(&skeleton, &junction, 5).1, 2);
        assert_eq!(prune(&skeleton, &junction, 6).1, 3);
        assert_eq!(prune(&skeleton, &junction, 0).1, 0);
        // No end point or not at a junction: not a spur.
        let no_junction = skeleton.zeros_like();
        assert_eq!(prune(&skeleton, &no_junction, 50).1, 0);
        let ring = parse(".###.\n#...#\n#...#\n.###.");
        assert_eq!(prune(&ring, &junctions(&ring, 13), 50).1, 0);
    }

    #[test]
    fn the_spur_limit_grows_with_the_width_at_the_junction() {
        let skeleton = parse(SPUR_AT_A_JUNCTION);
        let junction = junctions(&skeleton, 13);
        // The spur is the one pixel (1, 5); its junction (2, 5) is 2 px above the background
        // row, k = 4 and width 4: 25 % of it is 1 px, 24 % rounds down to 0.
        let mask = parse(&("#############\n".repeat(4) + "............."));
        assert_eq!(prune_in(&mask, &skeleton, &junction, 0, 25).1, 1);
        assert_eq!(prune_in(&mask, &skeleton, &junction, 0, 24).1, 0);
        // The line's ends (4 and 6 px) touch junctions with k = 1: 100 % adds 2 px only.
        assert_eq!(prune_in(&mask, &skeleton, &junction, 0, 100).1, 1);
        assert_eq!(prune_in(&mask, &skeleton, &junction, 2, 100).1, 2);
        // No background: k = +inf, every end piece at a junction is a spur.
        let full = parse(&"#############\n".repeat(5));
        assert_eq!(prune_in(&full, &skeleton, &junction, 0, 1).1, 3);
        assert_eq!(prune_in(&full, &skeleton, &junction, 0, 0).1, 0);
    }

    #[test]
    fn junctions_a_short_bridge_apart_merge() {
        // Two forks joined by a 3-pixel piece (the bridge), the other pieces long.
        let skeleton = parse(
            "
            #...........#
            .#.........#.
            ..#.......#..
            ...#.....#...
            ....#####....
            ...#.....#...
            ..#.......#..
            .#.........#.
            #...........#",
        );
        let junction = junctions(&skeleton, 13);
        assert_eq!(label8(&junction).count(), 2);
        // The background is the last row: the junctions (row 4) have k = 16, width 8.
        let mask = parse(&("#############\n".repeat(8) + "............."));
        let distances = ColumnDistances::new(&mask);
        let merged = |percent| merge_junctions(&skeleton, &junction, &distances, percent);
        // The bridge is 3 px: 38 % of the width is 3.04 px, 37 % 2.96.
        let joined = merged(38);
        assert_eq!(label8(&joined).count(), 1);
        assert_eq!(joined.count(), junction.count() + 3);
        assert_eq!(merged(37), junction);
        assert_eq!(merged(0), junction);
        // Without background k = +inf: every bridge merges, the end pieces never do.
        let full = ColumnDistances::new(&parse(&"#############\n".repeat(9)));
        assert_eq!(
            merge_junctions(&skeleton, &junction, &full, 1).count(),
            junction.count() + 3
        );
    }

    #[test]
    fn widened_radii_and_widths_round_down_exactly() {
        for percent in [0u32, 1, 7, 25, 50, 99, 100, 333, 1000] {
            let factor = u128::from(100 + 2 * percent).pow(2);
            for k in (0u64..3000).chain([1 << 40, (1 << 62) + 7]) {
                let wide = u128::from(widened(Some(k), percent).unwrap());
                // K* = floor(factor k / 10000), or saturated.
                if wide < u128::from(u64::MAX) {
                    assert!(wide * 10_000 <= factor * u128::from(k));
                    assert!(factor * u128::from(k) < (wide + 1) * 10_000);
                } else {
                    assert!(factor * u128::from(k) / 10_000 >= wide);
                }
                // e = floor(percent sqrt(k) / 50): (50 e)^2 <= percent^2 k < (50 (e + 1))^2.
                let e = u128::from(widening(Some(k), percent).unwrap());
                let target = u128::from(percent).pow(2) * u128::from(k);
                assert!((50 * e).pow(2) <= target && target < (50 * (e + 1)).pow(2));
            }
            assert_eq!(widened(None, percent), None);
        }
        assert_eq!(widened(Some(u64::MAX), 1000), Some(u64::MAX));
        assert_eq!(widening(None, 0), Some(0));
        assert_eq!(widening(None, 1), None);
        // 100 % of the width 2 sqrt(9) = 6.
        assert_eq!(widening(Some(9), 100), Some(6));
    }

    #[test]
    fn width_boxes_are_the_fixed_boxes_grown_by_the_width() {
        let mut next = test_rng(11);
        for _ in 0..30 {
            let (rows, cols) = (1 + next(40) as usize, 1 + next(40) as usize);
            let mask = random_mask(rows, cols, next(1000), 900);
            let junction = random_mask(rows, cols, next(1000), 30).and_not(&mask.zeros_like());
            let distances = ColumnDistances::new(&mask);
            let b = 1 + next(12) as u32;
            // Without widening: the fixed box of stage 6.
            assert_eq!(
                render(&width_boxes(&junction, &distances, b, 0)),
                render(&crate::morphology::dilate_box(&junction, b))
            );
            let percent = next(200) as u32;
            let boxes = width_boxes(&junction, &distances, b, percent);
            let b = b as i64;
            for y in 0..rows {
                for x in 0..cols {
                    let inside = (0..rows).any(|jy| {
                        (0..cols).any(|jx| {
                            if junction.data[junction.index(jy, jx)] == 0 {
                                return false;
                            }
                            let Some(e) = widening(distances.squared(jy, jx), percent) else {
                                return true;
                            };
                            let e = e as i64;
                            let reach = |d: i64| -(b - 1 - b / 2) - e <= d && d <= b / 2 + e;
                            reach(y as i64 - jy as i64) && reach(x as i64 - jx as i64)
                        })
                    });
                    assert_eq!(boxes.data[boxes.index(y, x)] != 0, inside, "({y}, {x})");
                }
            }
        }
    }

    #[test]
    fn a_spur_between_two_junctions_is_kept() {
        // The middle piece touches junctions at both ends but has no end point.
        let skeleton = parse(
            "
            #.......#
            .#.....#.
            ..#####..
            .#.....#.
            #.......#",
        );
        let junction = junctions(&skeleton, 13);
        let (_, count) = prune(&skeleton, &junction, 3);
        // The four arms have 2 pixels, an end point and a junction neighbour: spurs.
        assert_eq!(count, 4);
        let (pruned, _) = prune(&skeleton, &junction, 3);
        assert_eq!(
            render(&pruned.unwrap().skeleton),
            ".........\n.........\n..#####..\n.........\n........."
        );
    }

    #[test]
    fn disks_are_inscribed_and_clipped() {
        let mask = parse("#######\n#######\n#######\n#######\n#######\n.......");
        let g = ColumnDistances::new(&mask);
        let centre = |y: u32, x: u32| Disk {
            y,
            x,
            k: g.squared(y as usize, x as usize),
        };
        // k(2, 3) = 9 (the background row is 3 below): dy^2 + dx^2 < 9 is a 5 x 5 square.
        let disks = inscribed_disks(&mask, &[centre(2, 3)]);
        assert_eq!(render(&disks), ".#####.\n".repeat(5) + ".......");
        // k(0, 0) = 25 reaches past the top and left edges: clipped.
        let corner = inscribed_disks(&mask, &[centre(0, 0)]);
        assert_eq!(
            render(&corner),
            "#####..\n#####..\n#####..\n####...\n###....\n......."
        );
        assert!(!disks.and_not(&mask).data.contains(&1));
        // No background: the disk is the whole image.
        let full = parse("###\n###");
        let all = inscribed_disks(
            &full,
            &[Disk {
                y: 0,
                x: 0,
                k: None,
            }],
        );
        assert_eq!(render(&all), "###\n###");
    }

    #[test]
    fn skeleton_squared_is_k_of_every_skeleton_pixel_in_raster_order() {
        let mut pruned = 0;
        for seed in 0..6 {
            let scene = crate::synth::branch_scene(60, 80, 3, 0.25, seed);
            let mask = BinaryImage::from_view(scene.view()).unwrap();
            let (skeleton, junction) = thinned(&mask);
            let rule = Rule {
                threshold: 13,
                clearance: 10,
                spur_length: 20,
                clearance_width: 0,
                spur_width: 0,
                fold: 0,
                skeleton_squared: true,
            };
            let (out, _) = medial_clearance(&mask, &skeleton, &junction, &rule);
            pruned += out.pruned_spurs;
            let mut expected = Vec::new();
            for y in 0..skeleton.rows {
                for (x, &v) in skeleton.row(y).iter().enumerate() {
                    if v != 0 {
                        expected.push(brute_force(&mask, y, x).unwrap() as u32);
                    }
                }
            }
            assert_eq!(out.skeleton_squared, Some(expected), "seed {seed}");
            let unasked = Rule {
                skeleton_squared: false,
                ..rule
            };
            let (out, _) = medial_clearance(&mask, &skeleton, &junction, &unasked);
            assert_eq!(out.skeleton_squared, None);
        }
        assert!(pruned > 0, "no scene had a spur to prune");
        // Without background k is +inf: nothing to hand back.
        let full = parse("###\n###\n###");
        let rule = Rule {
            threshold: 13,
            clearance: 1,
            spur_length: 0,
            clearance_width: 0,
            spur_width: 0,
            fold: 0,
            skeleton_squared: true,
        };
        let (out, _) = medial_clearance(
            &full,
            &parse("...\n.#.\n..."),
            &parse("...\n...\n..."),
            &rule,
        );
        assert_eq!(out.skeleton_squared, None);
    }

    /// The Zhang-Suen skeleton of `mask` and its junctions at threshold 13.
    fn thinned(mask: &BinaryImage) -> (BinaryImage, BinaryImage) {
        let mut skeleton = mask.clone();
        thin_in_place(&mut skeleton, Method::Zhang, None);
        let junction = junctions(&skeleton, 13);
        (skeleton, junction)
    }

    /// Two bars 50 px long and 5 thick, their centre lines (rows 7 and 17) 10 apart, as rows
    /// of art.
    fn two_bars() -> Vec<String> {
        let mut art = vec![".".repeat(60); 30];
        for y in [5usize, 6, 7, 8, 9, 15, 16, 17, 18, 19] {
            art[y] = format!("{}{}{}", ".".repeat(5), "#".repeat(50), ".".repeat(5));
        }
        art
    }

    #[test]
    fn relieved_pixels_pass_at_the_lower_clearance() {
        let art = two_bars();
        let mask = parse(&art.join("\n"));
        let top = parse(
            &(0..30)
                .map(|y| if y < 12 { "#" } else { "." }.repeat(60))
                .collect::<Vec<_>>()
                .join("\n"),
        );
        let (skeleton, junction) = thinned(&mask);
        // Centre lines 10 apart, radius 3: D = 7 is a conflict (10 <= 7 + 3), D = 6 is not.
        let rule = Rule {
            threshold: 13,
            clearance: 7,
            spur_length: 20,
            clearance_width: 0,
            spur_width: 0,
            fold: 0,
            skeleton_squared: false,
        };
        let in_row = |c: &Clearance, y: usize| {
            let row = mask.index(y, 0)..mask.index(y, mask.cols);
            c.buffer.iter().filter(|p| row.contains(p)).count() as u64
        };
        let row = |y: usize| skeleton.row(y).iter().filter(|&&v| v != 0).count() as u64;
        let relieve = |relief| {
            let hint = Relief {
                pixels: &top,
                relief,
            };
            relieved_clearance(&mask, &skeleton, &junction, &rule, Some(&hint))
        };
        let (plain, plain_disks) = medial_clearance(&mask, &skeleton, &junction, &rule);
        assert!(row(7) > 40 && in_row(&plain, 7) == row(7) && in_row(&plain, 17) == row(17));
        // Relief 0 changes nothing; relief 1 frees the top bar's centre line only.
        let (same, same_disks) = relieve(0);
        assert_eq!(same.buffer, plain.buffer);
        assert_eq!(render(&same_disks), render(&plain_disks));
        let (relieved, _) = relieve(1);
        assert_eq!(in_row(&relieved, 7), 0);
        assert_eq!(in_row(&relieved, 17), row(17));
        // A relief beyond D saturates at D = 0: the radius alone (3 < 10) is no conflict.
        assert_eq!(in_row(&relieve(100).0, 7), 0);
    }

    #[test]
    fn straight_runs_reach_as_far_as_one_step_component_holds() {
        // Right, right, down-right, down, down, up-left: dy holds 1 over steps 2..4, dx 1
        // over 0..2; the last step turns back.
        let path = [(0, 0), (0, 1), (0, 2), (1, 3), (2, 3), (3, 3), (2, 2)];
        let runs = StraightRuns::new(&path);
        assert_eq!(runs.ahead, [3, 2, 3, 2, 1, 1, 0]);
        assert_eq!(runs.behind, [0, 1, 2, 3, 2, 3, 1]);
        // Within a run the Chebyshev distance is the number of steps.
        for (i, &a) in runs.ahead.iter().enumerate() {
            let (y, x) = path[i];
            let (qy, qx) = path[i + a];
            assert_eq!(y.abs_diff(qy).max(x.abs_diff(qx)) as usize, a);
        }
    }

    #[test]
    fn a_segment_that_turns_back_conflicts_with_itself_only_with_folds() {
        // Two bars 10 apart joined at the right end: one segment, a U lying on its side.
        let mut art = two_bars();
        for row in art.iter_mut().take(20).skip(5) {
            row.replace_range(50..55, "#####");
        }
        let mask = parse(&art.join("\n"));
        let (skeleton, junction) = thinned(&mask);
        let rule = |fold| Rule {
            threshold: 13,
            clearance: 7,
            spur_length: 20,
            clearance_width: 0,
            spur_width: 0,
            fold,
            skeleton_squared: false,
        };
        let conflicts = |fold| {
            medial_clearance(&mask, &skeleton, &junction, &rule(fold))
                .0
                .conflicts
        };
        assert_eq!(conflicts(0), 0, "one segment has no other to conflict with");
        // Facing pixels are 10 apart (D + r = 7 + 3); along the U, 2 (50 - x) + 10 steps, past
        // 2 max(c, w) = 2 x 10 for all but the bend.
        let folded = conflicts(200);
        assert!(folded > 60, "{folded}");
        assert!(conflicts(1000) < folded);
        // The bars alone, apart, never fold.
        let bar = parse(
            &art[..12]
                .iter()
                .map(|r| r.replace("#####.", "......"))
                .collect::<Vec<_>>()
                .join("\n"),
        );
        let (bar_skeleton, bar_junction) = thinned(&bar);
        assert_eq!(
            medial_clearance(&bar, &bar_skeleton, &bar_junction, &rule(100))
                .0
                .conflicts,
            0
        );
    }

    #[test]
    fn steps_along_a_path_are_the_breadth_first_ones() {
        let mut paths = 0;
        for seed in 0..6 {
            let scene = crate::synth::branch_scene(60, 80, 3, 0.25, seed);
            let mut skeleton = BinaryImage::from_view(scene.view()).unwrap();
            thin_in_place(&mut skeleton, Method::Zhang, None);
            let segments = label8_excluding(&skeleton, &junctions(&skeleton, 13));
            let mut pixels: Vec<Vec<(u32, u32)>> = vec![Vec::new(); segments.sizes.len() + 1];
            for (run, &label) in segments.runs.iter().zip(&segments.labels) {
                pixels[label as usize].extend((run.start..run.end).map(|x| (run.row, x)));
            }
            for mut segment in pixels.into_iter().filter(|s| s.len() > 1) {
                segment.sort_unstable();
                let adjacency = Adjacency::new(&segment);
                // The adjacency against all pairs.
                for (j, &(y, x)) in segment.iter().enumerate() {
                    let near = |&(v, u): &(u32, u32)| v.abs_diff(y).max(u.abs_diff(x)) == 1;
                    let all: Vec<u32> = (0..segment.len() as u32)
                        .filter(|&k| near(&segment[k as usize]))
                        .collect();
                    assert_eq!(adjacency.of(j), all.as_slice());
                }
                let n = segment.len();
                let along = |pos: &[u32], cycle: bool, j: usize, k: usize| {
                    let d = pos[j].abs_diff(pos[k]);
                    if cycle {
                        d.min(n as u32 - d)
                    } else {
                        d
                    }
                };
                let (pos, cycle) = match path_positions(&adjacency) {
                    Steps::Path(pos) => (pos, false),
                    Steps::Cycle(pos) => (pos, true),
                    Steps::Search => panic!("a pixel with three neighbours is a junction at 13"),
                };
                paths += 1;
                for j in 0..n {
                    let searched = bounded_search(&adjacency, j, n as u64);
                    for (k, &d) in searched.iter().enumerate() {
                        assert_eq!(d, along(&pos, cycle, j, k), "seed {seed}");
                    }
                }
            }
        }
        assert!(paths > 20, "{paths}");
    }

    #[test]
    fn two_close_bars_conflict_and_a_lone_bar_does_not() {
        // Threads meet in a pool: a deadlock fails the test instead of hanging it.
        crate::parallel::finishes_within(60, || {
            let art = two_bars();
            let mask = parse(&art.join("\n"));
            let (skeleton, junction) = thinned(&mask);
            let rule = |clearance| Rule {
                threshold: 13,
                clearance,
                spur_length: 20,
                clearance_width: 0,
                spur_width: 0,
                fold: 0,
                skeleton_squared: true,
            };
            let (near, near_disks) = medial_clearance(&mask, &skeleton, &junction, &rule(10));
            assert_eq!(near.conflicts, skeleton.count());
            assert_eq!(near_disks.count(), mask.count_and(&near_disks));
            let (far, far_disks) = medial_clearance(&mask, &skeleton, &junction, &rule(3));
            assert_eq!(far.conflicts, 0);
            assert_eq!(far_disks.count(), 0);
            // The bars' centre lines are 10 apart and their radius is 3 (k = 9): at D = 3 the
            // centre lines conflict once the radius reaches 7, K* = floor(234^2 * 9 / 10000) = 49
            // at c = 67; c = 66 gives K* = 48 (reach 9 + 48 + isqrt(4 * 9 * 48) = 98 < 100).
            let widened = |c| Rule {
                clearance_width: c,
                ..rule(3)
            };
            let centre_conflicts = |c| {
                let (out, _) = medial_clearance(&mask, &skeleton, &junction, &widened(c));
                let row = |y: usize| skeleton.row(y).iter().filter(|&&v| v != 0).count() as u64;
                (out.conflicts, row(7) + row(17))
            };
            let (wide, centre) = centre_conflicts(67);
            assert!(wide >= centre && centre > 60);
            assert!(centre_conflicts(66).0 < centre);
            let threaded = parallel::run(4, || {
                medial_clearance(&mask, &skeleton, &junction, &rule(10)).1
            });
            assert_eq!(render(&threaded), render(&near_disks));
        });
    }
}
