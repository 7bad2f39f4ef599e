//! Criterion benchmarks of the thinning kernels and the whole filter, at 1 and 2 threads,
//! throughput in pixels: the paper's Table 5 masks (720 x 1280 at 10 to 80 % foreground, and at
//! the foreground counts the paper reports), vessel- and text-like masks, and frame sizes from
//! 256 x 256 to 4K. The masks come from `branchfilter::synth`, as in the Python benchmark.

use criterion::measurement::WallTime;
use criterion::{
    criterion_group, criterion_main, BenchmarkGroup, BenchmarkId, Criterion, Throughput,
};
use ndarray::Array2;

use branchfilter::synth::{branch_scene, text_scene, vessel_scene, TABLE5, TABLE5_REPORTED};
use branchfilter::thinning::{thin_with, Method};
use branchfilter::{filter_mask, filter_mask_layers, parallel, FilterParams, Layers};

const THREADS: [usize; 2] = [1, 2];

fn group<'a>(c: &'a mut Criterion, name: &str, pixels: usize) -> BenchmarkGroup<'a, WallTime> {
    let mut group = c.benchmark_group(name);
    group.sample_size(10);
    group.throughput(Throughput::Elements(pixels as u64));
    group
}

/// Benchmarks `kernel(mask)` at every thread count under `name/label/Nt`.
fn at_threads(
    group: &mut BenchmarkGroup<WallTime>,
    name: &str,
    label: &str,
    mask: &Array2<u8>,
    kernel: impl Fn(&Array2<u8>) + Sync,
) {
    for threads in THREADS {
        let id = BenchmarkId::new(name, format!("{label}/{threads}t"));
        group.bench_with_input(id, mask, |b, m| {
            b.iter(|| parallel::run(threads, || kernel(m)))
        });
    }
}

fn table5(c: &mut Criterion) {
    // Table 5 times the paper's filter.
    let params = FilterParams::paper();
    let mut group = group(c, "table5_720x1280", 720 * 1280);
    for (&(density, branches), &reported) in TABLE5.iter().zip(&TABLE5_REPORTED) {
        let mask = branch_scene(720, 1280, branches, density, 0);
        let label = format!("{:.0}%_{branches}br", density * 100.0);
        at_threads(&mut group, "filter_mask", &label, &mask, |m| {
            drop(filter_mask(m.view(), &params))
        });
        at_threads(&mut group, "filter_mask_safe_only", &label, &mask, |m| {
            drop(filter_mask_layers(m.view(), &params, Layers::MASK_FILTERED))
        });
        for (name, method) in [
            ("skeletonize", Method::Zhang),
            ("thin", Method::GuoHall),
            ("opencv_zhang_suen", Method::OpenCvZhangSuen),
            ("opencv_guo_hall", Method::OpenCvGuoHall),
        ] {
            at_threads(&mut group, name, &label, &mask, |m| {
                drop(thin_with(m.view(), method, None))
            });
        }
        let paper = branch_scene(720, 1280, branches, reported, 0);
        let label = format!("paper_{:.1}%_{branches}br", reported * 100.0);
        at_threads(&mut group, "filter_mask", &label, &paper, |m| {
            drop(filter_mask(m.view(), &params))
        });
    }
    group.finish();
}

fn other_masks(c: &mut Criterion) {
    let params = FilterParams::default();
    let mut group = group(c, "masks_720x1280", 720 * 1280);
    for (label, mask) in [
        ("vessels", vessel_scene(720, 1280, 0)),
        ("text", text_scene(720, 1280, 0)),
    ] {
        at_threads(&mut group, "skeletonize", label, &mask, |m| {
            drop(thin_with(m.view(), Method::Zhang, None))
        });
        at_threads(&mut group, "filter_mask", label, &mask, |m| {
            drop(filter_mask(m.view(), &params))
        });
    }
    group.finish();
}

fn sizes(c: &mut Criterion) {
    let params = FilterParams::default();
    let mut group = group(c, "sizes_30%", 1);
    for (rows, cols) in [
        (256, 256),
        (512, 512),
        (720, 1280),
        (1080, 1920),
        (2160, 3840),
    ] {
        let mask = branch_scene(rows, cols, 6, 0.3, 0);
        group.throughput(Throughput::Elements((rows * cols) as u64));
        let label = format!("{rows}x{cols}");
        at_threads(&mut group, "skeletonize", &label, &mask, |m| {
            drop(thin_with(m.view(), Method::Zhang, None))
        });
        at_threads(&mut group, "filter_mask", &label, &mask, |m| {
            drop(filter_mask(m.view(), &params))
        });
    }
    group.finish();
}

criterion_group!(benches, table5, other_masks, sizes);
criterion_main!(benches);
