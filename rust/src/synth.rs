//! Deterministic synthetic masks for benchmarks and demos: tree-like branch scenes at a chosen
//! foreground density (the paper's Table 5 setting), retinal-vessel-like and text-like masks.
//!
//! Table 5 of the paper times its filter on 720x1280 masks at 10, 20, 30, 50 and 80 % foreground
//! with 10, 8, 6, 4 and 2 branches: many thin, forking distant branches at low density, a few
//! thick close ones at high density. [`branch_scene`] draws such scenes; the stroke width is
//! scaled by bisection until the foreground share matches the target.

use ndarray::Array2;

/// `(foreground share, branches)` of the paper's Table 5 rows.
pub const TABLE5: [(f64, usize); 5] = [(0.10, 10), (0.20, 8), (0.30, 6), (0.50, 4), (0.80, 2)];

/// The foreground shares the paper's Table 5 actually reports for those rows (its pixel counts
/// over 720 x 1280), which differ from the nominal densities.
pub const TABLE5_REPORTED: [f64; 5] = [0.104, 0.204, 0.302, 0.221, 0.100];

/// A small xorshift generator: deterministic across platforms and free of dependencies.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1)
    }

    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
}

/// A capsule: the points within `radius` of the segment `a`-`b` (coordinates `(x, y)`).
#[derive(Clone, Copy)]
struct Stroke {
    a: (f64, f64),
    b: (f64, f64),
    radius: f64,
}

fn paint(mask: &mut Array2<u8>, strokes: &[Stroke], scale: f64) {
    mask.fill(0);
    let (rows, cols) = mask.dim();
    for s in strokes {
        let r = (s.radius * scale).max(0.5);
        let (x0, x1) = (s.a.0.min(s.b.0) - r, s.a.0.max(s.b.0) + r);
        let (y0, y1) = (s.a.1.min(s.b.1) - r, s.a.1.max(s.b.1) + r);
        let (dx, dy) = (s.b.0 - s.a.0, s.b.1 - s.a.1);
        let len2 = (dx * dx + dy * dy).max(1e-12);
        if y1 < 0.0 || x1 < 0.0 || y0 > (rows - 1) as f64 || x0 > (cols - 1) as f64 {
            continue;
        }
        let (y_lo, y_hi) = (
            y0.floor().max(0.0) as usize,
            y1.ceil().min((rows - 1) as f64) as usize,
        );
        let (x_lo, x_hi) = (
            x0.floor().max(0.0) as usize,
            x1.ceil().min((cols - 1) as f64) as usize,
        );
        for y in y_lo..=y_hi {
            for x in x_lo..=x_hi {
                let (px, py) = (x as f64 - s.a.0, y as f64 - s.a.1);
                let t = ((px * dx + py * dy) / len2).clamp(0.0, 1.0);
                let (ex, ey) = (px - t * dx, py - t * dy);
                if ex * ex + ey * ey <= r * r {
                    mask[(y, x)] = 1;
                }
            }
        }
    }
}

/// Paints `strokes` with their radii scaled so that about `foreground` of the frame is set.
fn fit_density(rows: usize, cols: usize, strokes: &[Stroke], foreground: f64) -> Array2<u8> {
    let mut mask = Array2::zeros((rows, cols));
    if mask.is_empty() {
        return mask;
    }
    let share =
        |m: &Array2<u8>| m.iter().filter(|&&v| v != 0).count() as f64 / (rows * cols) as f64;
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    paint(&mut mask, strokes, hi);
    while share(&mask) < foreground && hi < 1e4 {
        lo = hi;
        hi *= 2.0;
        paint(&mut mask, strokes, hi);
    }
    for _ in 0..18 {
        let mid = 0.5 * (lo + hi);
        paint(&mut mask, strokes, mid);
        if share(&mask) < foreground {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    paint(&mut mask, strokes, hi);
    mask
}

/// Grows one branch upward from `(x, y)`: a wavy polyline that tapers and forks `forks` times.
#[allow(clippy::too_many_arguments)]
fn grow(
    rng: &mut Rng,
    strokes: &mut Vec<Stroke>,
    x: f64,
    y: f64,
    heading: f64,
    radius: f64,
    length: f64,
    forks: u32,
) {
    let steps = 12;
    let step = length / steps as f64;
    let (mut x, mut y, mut heading, mut radius) = (x, y, heading, radius);
    let fork_at = if forks > 0 {
        (rng.range(0.3, 0.7) * steps as f64) as usize
    } else {
        usize::MAX
    };
    for i in 0..steps {
        heading += rng.range(-0.18, 0.18);
        let (nx, ny) = (x + step * heading.sin(), y - step * heading.cos());
        strokes.push(Stroke {
            a: (x, y),
            b: (nx, ny),
            radius,
        });
        (x, y) = (nx, ny);
        radius *= 0.96;
        if i == fork_at {
            let side = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            let remaining = length * (1.0 - i as f64 / steps as f64);
            let turn = side * rng.range(0.4, 0.9);
            grow(
                rng,
                strokes,
                x,
                y,
                heading + turn,
                radius * 0.7,
                remaining * 0.8,
                forks - 1,
            );
        }
    }
}

/// A tree-branch scene: `branches` branches rising from below the frame, each forking a few
/// times (more forks when there are many thin branches), drawn at `foreground` density.
pub fn branch_scene(
    rows: usize,
    cols: usize,
    branches: usize,
    foreground: f64,
    seed: u64,
) -> Array2<u8> {
    let mut rng = Rng::new(seed ^ (branches as u64) << 32);
    let mut strokes = Vec::new();
    let forks = (branches as u32 / 3).clamp(1, 4);
    for b in 0..branches.max(1) {
        let x = (b as f64 + rng.range(0.2, 0.8)) * cols as f64 / branches.max(1) as f64;
        let heading = rng.range(-0.35, 0.35);
        let length = rows as f64 * rng.range(0.8, 1.3);
        grow(
            &mut rng,
            &mut strokes,
            x,
            rows as f64 + 5.0,
            heading,
            1.0,
            length,
            forks,
        );
    }
    fit_density(rows, cols, &strokes, foreground)
}

/// A retinal-vessel-like mask: a tree of thin vessels branching from a disc, about 8 % foreground.
pub fn vessel_scene(rows: usize, cols: usize, seed: u64) -> Array2<u8> {
    let mut rng = Rng::new(seed ^ 0x7e55e1);
    let mut strokes = Vec::new();
    let (cx, cy) = (cols as f64 * 0.4, rows as f64 * 0.5);
    let reach = rows.min(cols) as f64 * 0.6;
    for k in 0..8 {
        let heading = k as f64 * std::f64::consts::TAU / 8.0 + rng.range(-0.2, 0.2);
        grow(&mut rng, &mut strokes, cx, cy, heading, 0.6, reach, 4);
    }
    fit_density(rows, cols, &strokes, 0.08)
}

/// A text-like mask: lines of short strokes shaped like letters, about 15 % foreground.
pub fn text_scene(rows: usize, cols: usize, seed: u64) -> Array2<u8> {
    let mut rng = Rng::new(seed ^ 0x7e47);
    let mut strokes = Vec::new();
    let line_height = (rows as f64 / 12.0).max(8.0);
    let glyph = line_height * 0.6;
    let mut y = line_height;
    while y < rows as f64 {
        let mut x = glyph * 0.5;
        while x < cols as f64 - glyph {
            for _ in 0..3 {
                let a = (x + rng.range(0.0, glyph), y - rng.range(0.0, glyph));
                let b = (x + rng.range(0.0, glyph), y - rng.range(0.0, glyph));
                strokes.push(Stroke { a, b, radius: 1.0 });
            }
            x += glyph * rng.range(0.9, 1.4);
        }
        y += line_height;
    }
    fit_density(rows, cols, &strokes, 0.15)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn share(m: &Array2<u8>) -> f64 {
        m.iter().filter(|&&v| v != 0).count() as f64 / m.len() as f64
    }

    #[test]
    fn branch_scenes_hit_their_density() {
        for (density, branches) in TABLE5 {
            let m = branch_scene(180, 320, branches, density, 1);
            assert!(
                (share(&m) - density).abs() < 0.01,
                "{density}: {}",
                share(&m)
            );
        }
    }

    #[test]
    fn scenes_are_deterministic() {
        assert_eq!(
            branch_scene(90, 160, 6, 0.3, 7),
            branch_scene(90, 160, 6, 0.3, 7)
        );
        assert_ne!(
            branch_scene(90, 160, 6, 0.3, 7),
            branch_scene(90, 160, 6, 0.3, 8)
        );
        assert!((share(&vessel_scene(200, 200, 1)) - 0.08).abs() < 0.01);
        assert!((share(&text_scene(200, 300, 1)) - 0.15).abs() < 0.01);
    }
}
