//! How much a second thread adds on this machine, independent of branchfilter: the same
//! compute-bound job run once alone, then twice at once on two threads.
//!
//! On two real cores both copies finish in the time of one (ratio 1.0); on two hardware threads
//! of one core, or on virtual CPUs that share one, they take up to twice as long (ratio 2.0).
//! The thinning kernels' 1 -> 2 thread speed-up can be no better than `2 / ratio` here.
//!
//! `cargo bench --bench cores`

use std::hint::black_box;
use std::time::Instant;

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
}
