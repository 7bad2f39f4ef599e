//! Every use of rayon goes through this module: one dedicated pool per thread count, a serial mode
//! for `threads = 1`, and fork safety (a forked child, such as a PyTorch data-loader worker, has no
//! pool threads, so it computes serially instead of waiting forever on them).
//!
//! The kernels are synchronous (each pass reads a snapshot), so their results do not depend on the
//! thread count; only the speed does.

use std::cell::Cell;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Once, OnceLock};

use rayon::prelude::*;
use rayon::{ThreadPool, ThreadPoolBuilder};

/// Environment variable that sets the default number of threads.
pub const THREADS_ENV: &str = "BRANCHFILTER_NUM_THREADS";

static FORKED: AtomicBool = AtomicBool::new(false);
static REGISTER_FORK_HANDLER: Once = Once::new();

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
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
        let was = SERIAL.with(|s| s.replace(true));
        let _restore = Restore(was);
        f()
    } else {
        pool(threads).install(f)
    }
}

struct Restore(bool);

impl Drop for Restore {
    fn drop(&mut self) {
        SERIAL.with(|s| s.set(self.0));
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

fn pool(threads: usize) -> Arc<ThreadPool> {
    REGISTER_FORK_HANDLER.call_once(register_fork_handler);
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<ThreadPool>>>> = OnceLock::new();
    let mut pools = POOLS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    pools
        .entry(threads)
        .or_insert_with(|| {
            Arc::new(
                ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(|i| format!("branchfilter-{i}"))
                    .build()
                    .expect("spawning rayon worker threads"),
            )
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

/// Applies `f(index, item)` to every item, in parallel when `parallel` is set and the current
/// call is not serial.
pub(crate) fn for_each_mut<T: Send>(
    parallel: bool,
    items: &mut [T],
    f: impl Fn(usize, &mut T) + Sync + Send,
) {
    if !parallel || current_threads() == 1 || items.len() <= 1 {
        items.iter_mut().enumerate().for_each(|(i, t)| f(i, t));
    } else {
        items.par_iter_mut().enumerate().for_each(|(i, t)| f(i, t));
    }
}

/// Applies `f(y, row)` to the `rows` inner rows of a padded buffer (border columns excluded).
pub(crate) fn for_each_row(
    data: &mut [u8],
    stride: usize,
    rows: usize,
    f: impl Fn(usize, &mut [u8]) + Sync + Send,
) {
    let inner = &mut data[stride..stride * (rows + 1)];
    let cols = stride - 2;
    if current_threads() == 1 {
        for (y, row) in inner.chunks_mut(stride).enumerate() {
            f(y, &mut row[1..=cols]);
        }
    } else {
        inner
            .par_chunks_mut(stride)
            .with_min_len(8)
            .enumerate()
            .for_each(|(y, row)| f(y, &mut row[1..=cols]));
    }
}

/// Splits the rows `0..rows` into at most `parts` contiguous, non-empty bands of near-equal size.
pub(crate) fn bands(rows: usize, parts: usize) -> Vec<std::ops::Range<usize>> {
    let parts = parts.clamp(1, rows.max(1));
    (0..parts)
        .map(|i| rows * i / parts..rows * (i + 1) / parts)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_cover_every_row_once() {
        for rows in [1, 2, 7, 100] {
            for parts in [1, 3, 8, 200] {
                let b = bands(rows, parts);
                assert_eq!(b.first().unwrap().start, 0);
                assert_eq!(b.last().unwrap().end, rows);
                assert!(b.windows(2).all(|w| w[0].end == w[1].start));
                assert!(b.iter().all(|r| !r.is_empty()));
            }
        }
    }

    #[test]
    fn serial_run_reports_one_thread() {
        assert_eq!(run(1, current_threads), 1);
        assert_eq!(run(3, current_threads), 3);
    }
}
