//! How much a second thread adds on this machine, independent of branchfilter: the same
//! compute-bound job run once alone, then twice at once on two threads.
//!
//! On two real cores both copies finish in the time of one (ratio 1.0); on two hardware threads
//! of one core, or on virtual CPUs that share one, they take up to twice as long (ratio 2.0).
//! The thinning kernels' 1 -> 2 thread speed-up can be no better than `2 / ratio` here.
//!
//! It also times what a rayon worker that has gone to sleep costs: a 12-way parallel map of
//! 10 us items, right after another and after pauses of serial work. Where waking a worker takes
//! longer than such a step, the filter's short parallel steps gain nothing from a second thread;
//! that is why a `branchfilter` call keeps its workers spinning (`rust/src/parallel.rs`).
//!
//! `cargo bench --bench cores`

use std::hint::black_box;
use std::time::Instant;

use rayon::prelude::*;

/// Eight independent xorshift chains: high instruction-level parallelism, no memory traffic.
fn job(seed: u64) -> u64 {
    let mut s: [u64; 8] = std::array::from_fn(|i| seed ^ (i as u64 + 1));
    for _ in 0..20_000_000u32 {
        for v in s.iter_mut() {
            *v ^= *v << 13;
            *v ^= *v >> 7;
            *v ^= *v << 17;
        }
    }
    s.iter().fold(0, |a, b| a ^ b)
}

/// Busy for `us` microseconds.
fn spin(us: f64) {
    let start = Instant::now();
    while start.elapsed().as_secs_f64() * 1e6 < us {
        std::hint::spin_loop();
    }
}

/// Median microseconds of a 12-way map of 10 us items on a 2-thread pool, each map after `gap`
/// microseconds of serial work on the calling thread.
fn parallel_step(pool: &rayon::ThreadPool, gap: f64) -> f64 {
    pool.install(|| {
        let mut times: Vec<f64> = (0..200)
            .map(|_| {
                spin(gap);
                let start = Instant::now();
                let out: Vec<u32> = (0..12u32)
                    .into_par_iter()
                    .map(|i| {
                        spin(10.0);
                        i
                    })
                    .collect();
                black_box(out);
                start.elapsed().as_secs_f64() * 1e6
            })
            .collect();
        times.sort_by(f64::total_cmp);
        times[times.len() / 2]
    })
}

fn seconds(f: impl FnOnce()) -> f64 {
    let start = Instant::now();
    f();
    start.elapsed().as_secs_f64()
}

fn main() {
    // Best of five of each, so that a moment of load elsewhere does not decide the answer.
    let alone = (0..5)
        .map(|i| {
            seconds(|| {
                black_box(job(i));
            })
        })
        .fold(f64::INFINITY, f64::min);
    let together = (0..5)
        .map(|i| {
            seconds(|| {
                std::thread::scope(|s| {
                    let a = s.spawn(move || black_box(job(2 * i)));
                    let b = s.spawn(move || black_box(job(2 * i + 1)));
                    a.join().expect("job a");
                    b.join().expect("job b");
                })
            })
        })
        .fold(f64::INFINITY, f64::min);
    let ratio = together / alone;
    println!(
        "one job alone: {:.1} ms; two at once on two threads: {:.1} ms; ratio {ratio:.2} \
         (1.00: two real cores; 2.00: one core); a second thread adds {:.2}x throughput",
        alone * 1e3,
        together * 1e3,
        2.0 / ratio
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("a 2-thread pool");
    let steps: Vec<String> = [0.0, 100.0, 500.0, 2000.0]
        .iter()
        .map(|&gap| format!("{:.0} us after {gap:.0} us", parallel_step(&pool, gap)))
        .collect();
    println!(
        "a 12-way map of 10 us items on 2 rayon threads (120 us serially): {}",
        steps.join(", ")
    );
}
