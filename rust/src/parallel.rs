//! Every use of rayon goes through this module: one dedicated pool per thread count, a serial mode
//! for `threads = 1`, and fork safety (a forked child, such as a PyTorch data-loader worker, has no
//! pool threads, so it computes serially instead of waiting forever on them).
//!
//! The kernels are synchronous (each pass reads a snapshot), so their results do not depend on the
//! thread count; only the speed does.
//!
//! Thinning runs hundreds of short phases (two per sub-iteration), too short to schedule as
//! separate parallel loops. It runs as one `spmd` region instead: every pool thread works on
//! its own band of rows and the phases are separated by a `SpinBarrier`. Spinning threads must
//! not wait on each other's jobs, so a call holds its pool exclusively for its duration, and only
//! then does `spmd` go parallel.

use std::cell::Cell;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, Once, OnceLock};

use rayon::prelude::*;
use rayon::{ThreadPool, ThreadPoolBuilder};

/// Environment variable that sets the default number of threads.
pub const THREADS_ENV: &str = "BRANCHFILTER_NUM_THREADS";

static FORKED: AtomicBool = AtomicBool::new(false);
static REGISTER_FORK_HANDLER: Once = Once::new();

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
    /// Set on the pool thread that runs a `run` call, which holds that pool exclusively.
    static EXCLUSIVE: Cell<bool> = const { Cell::new(false) };
}

/// Threads used when the caller does not say: `BRANCHFILTER_NUM_THREADS` if set to a positive
/// integer, otherwise the number of cores available to this process.
pub fn default_threads() -> usize {
    std::env::var(THREADS_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n >= 1)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
}

/// Whether this process is a fork of one that had already started a pool.
pub fn forked() -> bool {
    FORKED.load(Ordering::Relaxed)
}

/// Runs `f` with `threads` worker threads (serially on the calling thread for 1 or after a fork).
pub fn run<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    if threads <= 1 || forked() {
        let _serial = Flag::set(&SERIAL);
        f()
    } else {
        let (pool, lock) = &*pool(threads);
        let _exclusive_use = lock.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        pool.install(|| {
            let _exclusive = Flag::set(&EXCLUSIVE);
            f()
        })
    }
}

/// Sets a thread-local flag for the life of the guard, restoring its previous value after.
struct Flag(&'static std::thread::LocalKey<Cell<bool>>, bool);

impl Flag {
    fn set(key: &'static std::thread::LocalKey<Cell<bool>>) -> Self {
        Self(key, key.with(|k| k.replace(true)))
    }
}

impl Drop for Flag {
    fn drop(&mut self) {
        self.0.with(|k| k.set(self.1));
    }
}

/// The number of threads the current call may use.
pub(crate) fn current_threads() -> usize {
    if SERIAL.with(Cell::get) || forked() {
        1
    } else {
        rayon::current_num_threads()
    }
}

/// Threads a `spmd` region may use here: the pool's size inside `run`, else 1.
pub(crate) fn spmd_threads() -> usize {
    if EXCLUSIVE.with(Cell::get) && !forked() {
        rayon::current_num_threads()
    } else {
        1
    }
}

/// Runs `f(worker, barrier)` for `worker` in `0..workers` at the same time, one per pool thread
/// (at most `spmd_threads`); with one worker, on the calling thread.
pub(crate) fn spmd(workers: usize, f: impl Fn(usize, &SpinBarrier) + Sync) {
    let barrier = SpinBarrier::new(workers);
    let work = |worker| {
        // If a worker panics, the others must not spin at the barrier forever.
        let _poison = PoisonOnPanic(&barrier);
        f(worker, &barrier);
    };
    if workers <= 1 {
        work(0);
    } else {
        assert!(
            workers <= spmd_threads(),
            "spmd needs an exclusive pool of {workers} threads"
        );
        rayon::broadcast(|ctx| {
            if ctx.index() < workers {
                work(ctx.index());
            }
        });
    }
}

/// A barrier for threads that are known to be running: it spins, then yields the core.
pub(crate) struct SpinBarrier {
    workers: usize,
    arrived: AtomicUsize,
    generation: AtomicUsize,
    poisoned: AtomicBool,
}

impl SpinBarrier {
    fn new(workers: usize) -> Self {
        Self {
            workers,
            arrived: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            poisoned: AtomicBool::new(false),
        }
    }

    /// Returns once all workers have called `wait` (as many times as this one).
    pub fn wait(&self) {
        if self.workers <= 1 {
            return;
        }
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.workers {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.fetch_add(1, Ordering::Release);
            return;
        }
        let mut spins = 0u32;
        while self.generation.load(Ordering::Acquire) == generation {
            assert!(
                !self.poisoned.load(Ordering::Relaxed),
                "another worker panicked"
            );
            if spins < 1 << 14 {
                spins += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }
}

struct PoisonOnPanic<'a>(&'a SpinBarrier);

impl Drop for PoisonOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.poisoned.store(true, Ordering::Relaxed);
        }
    }
}

type Pool = (ThreadPool, Mutex<()>);

fn pool(threads: usize) -> Arc<Pool> {
    REGISTER_FORK_HANDLER.call_once(register_fork_handler);
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<Pool>>>> = OnceLock::new();
    let mut pools = POOLS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    pools
        .entry(threads)
        .or_insert_with(|| {
            let pool = ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("branchfilter-{i}"))
                .build()
                .expect("spawning rayon worker threads");
            Arc::new((pool, Mutex::new(())))
        })
        .clone()
}

#[cfg(unix)]
fn register_fork_handler() {
    extern "C" fn in_child() {
        FORKED.store(true, Ordering::Relaxed);
    }
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::pthread_atfork(None, None, Some(in_child));
    }
}

#[cfg(not(unix))]
fn register_fork_handler() {}

/// `items.map(f)`, in parallel unless the current call is serial.
pub(crate) fn map<T: Send, R: Send>(items: Vec<T>, f: impl Fn(T) -> R + Sync + Send) -> Vec<R> {
    if current_threads() == 1 || items.len() <= 1 {
        items.into_iter().map(f).collect()
    } else {
        items.into_par_iter().map(f).collect()
    }
}

/// Applies `f(y, row)` to the `rows` inner rows of a padded buffer (border columns excluded),
/// in parallel unless the current call is serial.
pub(crate) fn for_each_row(
    data: &mut [u8],
    stride: usize,
    rows: usize,
    f: impl Fn(usize, &mut [u8]) + Sync + Send,
) {
    let cols = stride - 2;
    let inner = &mut data[stride..stride * (rows + 1)];
    let g = |(y, row): (usize, &mut [u8])| f(y, &mut row[1..=cols]);
    if current_threads() == 1 {
        inner.chunks_mut(stride).enumerate().for_each(g);
    } else {
        inner
            .par_chunks_mut(stride)
            .with_min_len(8)
            .enumerate()
            .for_each(g);
    }
}

/// Splits `0..weights.len()` into at most `parts` contiguous, non-empty bands of near-equal
/// total weight.
pub(crate) fn balanced_bands(weights: &[u64], parts: usize) -> Vec<std::ops::Range<usize>> {
    let parts = parts.clamp(1, weights.len().max(1));
    let total: u64 = weights.iter().sum();
    let mut bands = Vec::with_capacity(parts);
    let (mut start, mut sum) = (0, 0u64);
    for (i, &w) in weights.iter().enumerate() {
        sum += w;
        let done = bands.len() as u64 + 1;
        let rows_left = weights.len() - i - 1;
        let bands_left = parts - bands.len() - 1;
        // Close the band once it holds its share, keeping a row for every band still to come.
        if bands_left > 0 && (sum * parts as u64 >= total * done || rows_left == bands_left) {
            bands.push(start..i + 1);
            start = i + 1;
        }
    }
    bands.push(start..weights.len());
    bands
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_bands_split_the_weight_evenly() {
        assert_eq!(balanced_bands(&[1, 1, 1, 1], 2), vec![0..2, 2..4]);
        assert_eq!(balanced_bands(&[1, 1, 1, 9, 1, 1], 2), vec![0..4, 4..6]);
        assert_eq!(balanced_bands(&[5], 3), vec![0..1]);
        for parts in 1..6 {
            let weights = [3, 0, 0, 7, 1, 1, 1, 8, 2];
            let b = balanced_bands(&weights, parts);
            assert_eq!(b.len(), parts);
            assert!(b.windows(2).all(|w| w[0].end == w[1].start) && b[0].start == 0);
            assert!(b.iter().all(|r| !r.is_empty()) && b.last().unwrap().end == weights.len());
        }
    }

    #[test]
    fn serial_run_reports_one_thread() {
        assert_eq!(run(1, current_threads), 1);
        assert_eq!(run(3, current_threads), 3);
        assert_eq!(run(3, spmd_threads), 3);
        assert_eq!(spmd_threads(), 1, "outside run, spmd regions are serial");
    }

    #[test]
    fn spmd_workers_meet_at_every_barrier() {
        let counter = AtomicUsize::new(0);
        run(3, || {
            spmd(3, |_, barrier| {
                for round in 0..200 {
                    counter.fetch_add(1, Ordering::Relaxed);
                    barrier.wait();
                    assert_eq!(counter.load(Ordering::Relaxed), 3 * (round + 1));
                    barrier.wait();
                }
            })
        });
    }

    #[test]
    fn concurrent_calls_on_one_pool_do_not_deadlock() {
        std::thread::scope(|s| {
            for _ in 0..4 {
                s.spawn(|| run(2, || spmd(2, |_, b| (0..100).for_each(|_| b.wait()))));
            }
        });
    }
}
