//! Junction points (`docs/filter.md`, "Junction points"): one point per junction, where its
//! branches meet.
//!
//! A skeleton junction lies where the medial axes meet: at a shallow fork that is up to a
//! branch width from the fork, and a crossing's skeleton forks twice. So each cluster of
//! junction pixels is placed at the least-squares meeting point of the lines through its arms,
//! the skeleton pieces in a ring one to three radii out; points that then lie within half a
//! radius of each other are one junction. The floating-point steps are one fixed
//! sequence of IEEE operations on exact integer sums, so the reference computes the same points
//! bit for bit.

use crate::clearance::{isqrt, ColumnDistances};
use crate::image::{for_each_run, BinaryImage};
use crate::label::label8;
use crate::parallel;

/// Arms of fewer pixels are not fitted.
const MIN_ARM: i128 = 3;

/// One point `[row, col]` per junction, sorted: per 8-connected cluster of `junction`, fitted to
/// the cluster's arms on `skeleton`, then the points of one knot joined ([`join_knots`]);
/// `distances` gives `k`, the squared distance to the background.
pub(crate) fn junction_points(
    skeleton: &BinaryImage,
    junction: &BinaryImage,
    distances: &ColumnDistances,
) -> Vec<[u32; 2]> {
    let clusters = label8(junction);
    let mut pixels: Vec<Vec<[i64; 2]>> = vec![Vec::new(); clusters.count()];
    for (run, &label) in clusters.runs.iter().zip(&clusters.labels) {
        for x in run.start..run.end {
            pixels[label as usize].push([i64::from(run.row), i64::from(x)]);
        }
    }
    // Clusters are independent, and a thick branch's window is large: one task each.
    let located: Vec<Located> = parallel::map(pixels, |cluster| {
        locate(&cluster, skeleton, junction, distances)
    });
    let mut points = join_knots(&located);
    points.sort_unstable();
    points
}

/// A cluster's point `[row, col]` and radius `r = isqrt(K)` (0 without a background).
type Located = ([i64; 2], i64);

/// Points closer than half the larger radius of their two clusters lie in one knot: the groups
/// that `4 d^2 <= max(r_a, r_b)^2` links (single linkage) become their rounded means.
fn join_knots(located: &[Located]) -> Vec<[u32; 2]> {
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut parent: Vec<usize> = (0..located.len()).collect();
    // By row, so that the rows bound a pair's distance and the scan can stop.
    let mut order: Vec<usize> = (0..located.len()).collect();
    order.sort_unstable_by_key(|&i| located[i].0);
    let reach = located.iter().map(|&(_, r)| r).max().unwrap_or(0);
    for (a, &i) in order.iter().enumerate() {
        let ([yi, xi], ri) = located[i];
        for &j in &order[a + 1..] {
            let ([yj, xj], rj) = located[j];
            if 2 * (yj - yi) > reach {
                break;
            }
            let limit = ri.max(rj);
            if 4 * ((yj - yi).pow(2) + (xj - xi).pow(2)) <= limit * limit {
                let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                parent[b] = a;
            }
        }
    }
    let mut groups = vec![(0i64, 0i64, 0i64); located.len()];
    for (i, &([y, x], _)) in located.iter().enumerate() {
        let g = &mut groups[root(&mut parent, i)];
        *g = (g.0 + 1, g.1 + y, g.2 + x);
    }
    groups
        .into_iter()
        .filter(|&(n, _, _)| n > 0)
        .map(|(n, sy, sx)| {
            let mean = |s: i64| round(s as f64 / n as f64) as u32;
            [mean(sy), mean(sx)]
        })
        .collect()
}

/// Integer moments of one arm, in coordinates relative to its cluster's first pixel.
#[derive(Default)]
struct Moments {
    n: i128,
    sy: i128,
    sx: i128,
    syy: i128,
    sxy: i128,
    sxx: i128,
}

impl Moments {
    fn add(&mut self, y: i64, x: i64) {
        let (y, x) = (i128::from(y), i128::from(x));
        self.n += 1;
        self.sy += y;
        self.sx += x;
        self.syy += y * y;
        self.sxy += x * y;
        self.sxx += x * x;
    }
}

/// The normal equations `A q = B` of the point nearest, in squares, to the arms' lines.
#[derive(Default)]
struct Meeting {
    a11: f64,
    a12: f64,
    a22: f64,
    b1: f64,
    b2: f64,
    arms: u32,
}

impl Meeting {
    /// Adds the principal line of `m`, as its normal projector `n n^T` through its centroid.
    fn add(&mut self, m: &Moments) {
        let a = (m.n * m.sxx - m.sx * m.sx) as f64;
        let b = (m.n * m.sxy - m.sx * m.sy) as f64;
        let c = (m.n * m.syy - m.sy * m.sy) as f64;
        let d = a - c;
        let s = (d * d + 4.0 * b * b).sqrt();
        if s == 0.0 {
            return; // no principal direction
        }
        let m11 = (s - d) / (2.0 * s);
        let m12 = -b / s;
        let m22 = (s + d) / (2.0 * s);
        let (mx, my) = (m.sx as f64 / m.n as f64, m.sy as f64 / m.n as f64);
        self.a11 += m11;
        self.a12 += m12;
        self.a22 += m22;
        self.b1 += m11 * mx + m12 * my;
        self.b2 += m12 * mx + m22 * my;
        self.arms += 1;
    }

    /// `(x, y)`, when two or more lines meet at an angle (`40 det >= trace^2`).
    fn solve(&self) -> Option<(f64, f64)> {
        let det = self.a11 * self.a22 - self.a12 * self.a12;
        let trace = self.a11 + self.a22;
        (self.arms >= 2 && 40.0 * det >= trace * trace).then(|| {
            let x = (self.b1 * self.a22 - self.a12 * self.b2) / det;
            let y = (self.a11 * self.b2 - self.a12 * self.b1) / det;
            (x, y)
        })
    }
}

fn round(v: f64) -> i64 {
    (v + 0.5).floor() as i64
}

/// The point and radius of one cluster (pixels `[row, col]` in raster order).
fn locate(
    cluster: &[[i64; 2]],
    skeleton: &BinaryImage,
    junction: &BinaryImage,
    distances: &ColumnDistances,
) -> Located {
    let [oy, ox] = cluster[0];
    let n = cluster.len() as f64;
    let (sy, sx) = cluster
        .iter()
        .fold((0i64, 0i64), |(sy, sx), &[y, x]| (sy + y - oy, sx + x - ox));
    let centroid = [oy + round(sy as f64 / n), ox + round(sx as f64 / n)];
    let widest = cluster.iter().try_fold(0u64, |widest, &[y, x]| {
        distances
            .squared(y as usize, x as usize)
            .map(|k| widest.max(k))
    });
    let Some(k) = widest else {
        return (centroid, 0); // no background: no width
    };
    let r = isqrt(u128::from(k)) as i64;
    let inner = r + 2;
    let outer = inner + (2 * r).max(6);
    let nearest = |y: i64, x: i64| {
        cluster
            .iter()
            .map(|&[cy, cx]| (y - cy).pow(2) + (x - cx).pow(2))
            .min()
            .expect("a cluster has a pixel")
    };
    let (rows, cols) = (skeleton.rows as i64, skeleton.cols as i64);
    let y0 = (cluster.iter().map(|p| p[0]).min().unwrap() - outer).max(0);
    let y1 = (cluster.iter().map(|p| p[0]).max().unwrap() + outer).min(rows - 1);
    let x0 = (cluster.iter().map(|p| p[1]).min().unwrap() - outer).max(0);
    let x1 = (cluster.iter().map(|p| p[1]).max().unwrap() + outer).min(cols - 1);
    // The ring, in raster order: skeleton pixels off every junction, `inner^2 <= d^2 <= outer^2`
    // from the cluster.
    let mut ring: Vec<[i64; 2]> = Vec::new();
    for y in y0..=y1 {
        let row = &skeleton.row(y as usize)[x0 as usize..=x1 as usize];
        for_each_run(row, |a, b| {
            for x in x0 + a as i64..x0 + b as i64 {
                if junction.data[junction.index(y as usize, x as usize)] == 0 {
                    let d2 = nearest(y, x);
                    if inner * inner <= d2 && d2 <= outer * outer {
                        ring.push([y, x]);
                    }
                }
            }
        });
    }
    // Arms: 8-connected pieces of the ring, in raster order of their first pixel.
    let mut meeting = Meeting::default();
    let mut taken = vec![false; ring.len()];
    let mut stack = Vec::new();
    for start in 0..ring.len() {
        if taken[start] {
            continue;
        }
        taken[start] = true;
        stack.push(start);
        let mut arm = Moments::default();
        while let Some(i) = stack.pop() {
            let [y, x] = ring[i];
            arm.add(y - oy, x - ox);
            for ny in y - 1..=y + 1 {
                // The ring is sorted, so a row's three neighbours are one slice of it.
                let from = ring.partition_point(|&p| p < [ny, x - 1]);
                for j in from..ring.len() {
                    if ring[j] > [ny, x + 1] {
                        break;
                    }
                    if !taken[j] {
                        taken[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        if arm.n >= MIN_ARM {
            meeting.add(&arm);
        }
    }
    let Some((qx, qy)) = meeting.solve() else {
        return (centroid, r);
    };
    let (y, x) = (oy + round(qy), ox + round(qx));
    let inside = (0..rows).contains(&y) && (0..cols).contains(&x);
    if inside && nearest(y, x) <= outer * outer {
        ([y, x], r)
    } else {
        (centroid, r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::thinning::{thin_in_place, Method};
    use crate::topology::junctions;

    /// The junction points of the skeleton of `mask`.
    fn points_of(mask: &BinaryImage) -> Vec<[u32; 2]> {
        let mut skeleton = mask.clone();
        thin_in_place(&mut skeleton, Method::Zhang, None);
        let junction = junctions(&skeleton, 13);
        junction_points(&skeleton, &junction, &ColumnDistances::new(mask))
    }

    /// A bar of half-width `r` along the segment `a`–`b` (row, col), drawn into `mask`.
    fn bar(mask: &mut BinaryImage, a: (f64, f64), b: (f64, f64), r: f64) {
        for y in 0..mask.rows {
            for x in 0..mask.cols {
                let (py, px) = (y as f64 - a.0, x as f64 - a.1);
                let (dy, dx) = (b.0 - a.0, b.1 - a.1);
                let t = ((py * dy + px * dx) / (dy * dy + dx * dx)).clamp(0.0, 1.0);
                if (py - t * dy).hypot(px - t * dx) <= r {
                    let p = mask.index(y, x);
                    mask.data[p] = 1;
                }
            }
        }
    }

    fn near(point: [u32; 2], y: f64, x: f64, tolerance: f64) -> bool {
        (point[0] as f64 - y).hypot(point[1] as f64 - x) <= tolerance
    }

    #[test]
    fn a_shallow_crossing_is_one_point_at_the_crossing() {
        // Bars crossing at 30 degrees: the skeleton forks twice, far from the crossing; both
        // forks are placed at the crossing, and there join.
        let mut mask = BinaryImage::zeros(160, 120).unwrap();
        bar(&mut mask, (5.0, 60.0), (155.0, 60.0), 6.0);
        let (dy, dx) = (
            75.0 * 30f64.to_radians().cos(),
            75.0 * 30f64.to_radians().sin(),
        );
        bar(
            &mut mask,
            (80.0 - dy, 60.0 - dx),
            (80.0 + dy, 60.0 + dx),
            6.0,
        );
        let mut skeleton = mask.clone();
        thin_in_place(&mut skeleton, Method::Zhang, None);
        assert_eq!(label8(&junctions(&skeleton, 13)).count(), 2);
        let points = points_of(&mask);
        assert_eq!(points.len(), 1, "{points:?}");
        assert!(near(points[0], 80.0, 60.0, 3.0), "{points:?}");
    }

    #[test]
    fn points_within_half_the_larger_radius_join_at_their_rounded_mean() {
        // 0-1 and 1-2 are within 6 / 2 (single linkage); 3 is 4 from 2, beyond both halves.
        let located = [([10, 10], 6), ([10, 13], 2), ([12, 15], 6), ([16, 15], 6)];
        assert_eq!(join_knots(&located), [[11, 13], [16, 15]]);
        assert_eq!(join_knots(&[([5, 5], 0), ([5, 5], 0)]), [[5, 5]]);
        assert!(join_knots(&[]).is_empty());
    }

    #[test]
    fn a_shallow_fork_is_placed_at_the_fork() {
        // A trunk with a child leaving at 25 degrees from (80, 60): the skeleton's junction is
        // where the two bodies part, well above the fork.
        let mut mask = BinaryImage::zeros(160, 120).unwrap();
        bar(&mut mask, (150.0, 60.0), (5.0, 60.0), 7.0);
        let angle = 25f64.to_radians();
        let end = (80.0 - 70.0 * angle.cos(), 60.0 + 70.0 * angle.sin());
        bar(&mut mask, (80.0, 60.0), end, 5.0);
        let points = points_of(&mask);
        assert_eq!(points.len(), 1, "{points:?}");
        assert!(near(points[0], 80.0, 60.0, 4.0), "{points:?}");
        let mut skeleton = mask.clone();
        thin_in_place(&mut skeleton, Method::Zhang, None);
        let junction = junctions(&skeleton, 13);
        let (mut n, mut sy, mut sx) = (0.0, 0.0, 0.0);
        for y in 0..junction.rows {
            for x in 0..junction.cols {
                if junction.data[junction.index(y, x)] != 0 {
                    (n, sy, sx) = (n + 1.0, sy + y as f64, sx + x as f64);
                }
            }
        }
        assert!(!near([(sy / n) as u32, (sx / n) as u32], 80.0, 60.0, 8.0));
    }

    #[test]
    fn a_cluster_without_two_arms_stays_at_its_centroid() {
        // Junction pixels with nothing around them in the ring: the centroid, rounded.
        let skeleton = crate::image::parse(
            "......\n\
             .###..\n\
             .###..\n\
             ......",
        );
        let distances = ColumnDistances::new(&skeleton);
        assert_eq!(junction_points(&skeleton, &skeleton, &distances), [[2, 2]]);
    }

    #[test]
    fn no_junction_no_point() {
        let mut mask = BinaryImage::zeros(40, 40).unwrap();
        bar(&mut mask, (5.0, 20.0), (35.0, 20.0), 3.0);
        assert!(points_of(&mask).is_empty());
    }
}
