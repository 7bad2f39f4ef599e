//! Criterion benchmarks of the thinning kernels and the whole filter on generated branch masks
//! (720 x 1280, Table-5-like densities), at 1 and 2 threads, throughput in pixels.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use ndarray::Array2;

use branchfilter::{filter_mask, parallel, skeletonize, thin, FilterParams};

/// A deterministic tree-like mask: `branches` thick strokes with forks, sized so that roughly
/// `density` of the frame is foreground (thinner strokes when there are many, as in the paper's
/// distant views; few thick ones at high density).
fn branch_mask(rows: usize, cols: usize, branches: usize, density: f64) -> Array2<u8> {
    let mut mask = Array2::<u8>::zeros((rows, cols));
    let mut seed = 0x9e37_79b9_7f4a_7c15u64 ^ (branches as u64);
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    // Each branch is a vertical-ish stroke with a side fork; its half-width sets the density.
    let half_width = (density * cols as f64 / (branches as f64 * 2.6)).max(1.0);
    for b in 0..branches {
        let x0 = (b as f64 + 0.5) * cols as f64 / branches as f64;
        let sway = next() * 0.3 + 0.05;
        let fork_at = rows as f64 * (0.3 + 0.4 * next());
        let fork_dir = if next() < 0.5 { -1.0 } else { 1.0 };
        for y in 0..rows {
            let t = y as f64 / rows as f64;
            let centre = x0 + sway * cols as f64 / branches as f64 * (t * 6.0).sin();
            let taper = half_width * (1.2 - 0.5 * t);
            let mut paint = |c: f64, w: f64| {
                let (lo, hi) = ((c - w).max(0.0) as usize, ((c + w) as usize).min(cols - 1));
                for x in lo..=hi {
                    mask[(y, x)] = 1;
                }
            };
            paint(centre, taper);
            if (y as f64) < fork_at {
                let arm = centre + fork_dir * (fork_at - y as f64) * 0.6;
                if (0.0..cols as f64).contains(&arm) {
                    paint(arm, taper * 0.6);
                }
            }
        }
    }
    mask
}

fn kernels(c: &mut Criterion) {
    let (rows, cols) = (720, 1280);
    let mut group = c.benchmark_group("720x1280");
    group.sample_size(20);
    group.throughput(Throughput::Elements((rows * cols) as u64));
    for (density, branches) in [(0.10, 10), (0.30, 6), (0.80, 2)] {
        let mask = branch_mask(rows, cols, branches, density);
        let fg = mask.iter().filter(|&&v| v != 0).count() as f64 / (rows * cols) as f64;
        for threads in [1, 2] {
            let id = format!("{:.0}%fg/{threads}t", fg * 100.0);
            group.bench_with_input(BenchmarkId::new("skeletonize", &id), &mask, |b, m| {
                b.iter(|| parallel::run(threads, || skeletonize(m.view()).unwrap()))
            });
            group.bench_with_input(BenchmarkId::new("thin", &id), &mask, |b, m| {
                b.iter(|| parallel::run(threads, || thin(m.view(), None).unwrap()))
            });
            group.bench_with_input(BenchmarkId::new("filter_mask", &id), &mask, |b, m| {
                let params = FilterParams::default();
                b.iter(|| parallel::run(threads, || filter_mask(m.view(), &params).unwrap()))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, kernels);
criterion_main!(benches);
