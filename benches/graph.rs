//! Criterion benchmarks of the branch graph (`branchfilter::graph`) at 1 thread on the skeletons
//! of the paper's Table 5 masks (720 x 1280, 10 to 80 % foreground): the graph alone; with the
//! widths of the cleaned mask and the stable fraction of the refined skeleton; the same with the
//! widths from the filter's squared distances (what `FilterResult.branches()` computes); and
//! the filter that makes those layers, for scale. Throughput is in image pixels.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use ndarray::Array2;

use branchfilter::graph::{branch_graph, WidthSource};
use branchfilter::synth::{branch_scene, TABLE5};
use branchfilter::{filter_mask, parallel, FilterParams};

fn bytes(layer: &Option<Array2<bool>>) -> Array2<u8> {
    layer.as_ref().expect("all layers").mapv(u8::from)
}

fn table5(c: &mut Criterion) {
    let params = FilterParams::default();
    let mut group = c.benchmark_group("graph_720x1280");
    group.sample_size(20);
    group.throughput(Throughput::Elements(720 * 1280));
    for &(density, branches) in &TABLE5 {
        let mask = branch_scene(720, 1280, branches, density, 0);
        let label = format!("{:.0}%_{branches}br", density * 100.0);
        let out = parallel::run(1, || filter_mask(mask.view(), &params)).expect("filter");
        let (skeleton, clean, refined) = (
            bytes(&out.skeleton),
            bytes(&out.mask_clean),
            bytes(&out.skeleton_refined),
        );
        group.bench_function(BenchmarkId::new("branch_graph", &label), |b| {
            b.iter(|| parallel::run(1, || branch_graph(skeleton.view(), None, None)))
        });
        let squared = out.skeleton_squared.as_deref().expect("medial clearance");
        let sources = [
            (
                "branch_graph_widths_stable",
                WidthSource::Mask(clean.view()),
            ),
            ("branch_graph_squared_stable", WidthSource::Squared(squared)),
        ];
        for (name, source) in sources {
            group.bench_function(BenchmarkId::new(name, &label), |b| {
                b.iter(|| {
                    parallel::run(1, || {
                        branch_graph(skeleton.view(), Some(source), Some(refined.view()))
                    })
                })
            });
        }
        group.bench_function(BenchmarkId::new("filter_mask", &label), |b| {
            b.iter(|| parallel::run(1, || filter_mask(mask.view(), &params)))
        });
    }
    group.finish();
}

criterion_group!(benches, table5);
criterion_main!(benches);
