//! Every use of rayon goes through this module: one dedicated pool of helpers per thread count,
//! a serial mode for `threads = 1`, and fork safety (a forked child, such as a PyTorch
//! data-loader worker, has no pool threads, so it computes serially instead of waiting forever on
//! them).
//!
//! The kernels are synchronous (each pass reads a snapshot), so their results do not depend on the
//! thread count; only the speed does.
//!
//! A `run` call works on the calling thread, holds a pool of helpers exclusively (a call that
//! finds the pool held by another caller runs serially instead of waiting) and keeps them
//! spinning, ready, for its whole duration (a [`Crew`]). While the calls in flight claim more
//! threads than there are cores, a crew's steps run serially and its idle helpers nap instead
//! of spinning: two callers then each keep one core busy rather than three threads fighting over
//! two. the filter is a chain of parallel steps
//! of tens to hundreds of microseconds with serial work between them, and a rayon worker that
//! has gone to sleep takes tens of microseconds to wake on the project's 2-core VM (`cargo bench
//! --bench cores`: a 12-way map of 10 us items takes 62 us right after another, 133 us after 2 ms
//! of serial work, against 120 us serially). The parallel helpers below hand their work to the
//! crew, which takes items from a shared counter; a helper that is not awake yet misses the
//! step rather than holding it up.
//!
//! Thinning runs hundreds of short sub-iterations, too short to schedule even so. It runs as one
//! `spmd` region instead: every crew member works on its own band of rows, and they meet at a
//! `SpinBarrier` every few iterations.

use std::any::Any;
use std::cell::Cell;
use std::collections::HashMap;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Once, OnceLock, TryLockError};

use rayon::prelude::*;
use rayon::{ThreadPool, ThreadPoolBuilder};

/// Environment variable that sets the default number of threads.
pub const THREADS_ENV: &str = "BRANCHFILTER_NUM_THREADS";

static FORKED: AtomicBool = AtomicBool::new(false);
/// Threads claimed by the `run` calls in flight in this process (a serial call claims one).
static CLAIMED: AtomicUsize = AtomicUsize::new(0);
static REGISTER_FORK_HANDLER: Once = Once::new();

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
    /// On the pool thread that runs a `run` call: that call's crew, while no crew task runs.
    static CREW: Cell<Option<&'static Crew>> = const { Cell::new(None) };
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

/// Runs `f` with `threads` worker threads: the calling thread and `threads - 1` pool threads
/// (serially on the calling thread for 1 or after a fork).
///
/// The caller works as the crew's first member rather than handing `f` to the pool and sleeping
/// until it returns: that put two thread wake-ups on every call's critical path (up to about
/// 170 us when the vCPUs had idled), and the helpers' wake-up now overlaps with the caller's own
/// share of the first parallel step.
pub fn run<R>(threads: usize, f: impl FnOnce() -> R) -> R {
    if threads <= 1 || forked() {
        let _claim = Claim::new(1);
        let _serial = Flag::set(&SERIAL);
        return f();
    }
    let helpers = pool(threads - 1);
    let (pool, exclusive) = &*helpers;
    // A pool serves one call at a time. Another caller's call works serially rather than wait
    // for it: the result is the same, and two callers then keep both cores busy.
    let _exclusive_use = match exclusive.try_lock() {
        Ok(guard) => guard,
        Err(TryLockError::Poisoned(poisoned)) => poisoned.into_inner(),
        Err(TryLockError::WouldBlock) => {
            let _claim = Claim::new(1);
            let _serial = Flag::set(&SERIAL);
            return f();
        }
    };
    let _claim = Claim::new(threads);
    let crew = Arc::new(Crew::new(threads));
    for member in 1..threads {
        let crew = Arc::clone(&crew);
        // A helper that starts after the call has ended finds the crew dismissed and leaves.
        pool.spawn(move || crew.serve(member));
    }
    // Members stop serving however the call ends.
    let _dismiss = Dismiss(&crew);
    // SAFETY: the reference is removed again before `crew` goes out of scope: the guard,
    // declared after `crew`, restores the previous value when `f` returns or unwinds.
    let crew: &'static Crew = unsafe { &*Arc::as_ptr(&crew) };
    let _on_crew = Restore(CREW.with(|c| c.replace(Some(crew))));
    f()
}

/// Threads claimed in [`CLAIMED`] for the life of the guard.
struct Claim(usize);

impl Claim {
    fn new(threads: usize) -> Self {
        CLAIMED.fetch_add(threads, Ordering::AcqRel);
        Self(threads)
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        CLAIMED.fetch_sub(self.0, Ordering::AcqRel);
    }
}

/// The cores this process may use.
fn cores() -> usize {
    static CORES: OnceLock<usize> = OnceLock::new();
    *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, usize::from))
}

/// Whether the calls in flight claim more threads than the cores and than a crew of `members`
/// asked for itself: another caller is competing for the cores.
fn crowded(members: usize) -> bool {
    CLAIMED.load(Ordering::Acquire) > members.max(cores())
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

/// Puts the previous crew of this thread back.
struct Restore(Option<&'static Crew>);

impl Drop for Restore {
    fn drop(&mut self) {
        CREW.with(|c| c.set(self.0));
    }
}

/// Tells the crew's members to stop serving when dropped.
struct Dismiss<'a>(&'a Crew);

impl Drop for Dismiss<'_> {
    fn drop(&mut self) {
        self.0.dismissed.store(true, Ordering::Release);
    }
}

/// A lifetime-erased task of a crew: `f(member)`.
#[derive(Clone, Copy)]
struct Task(*const (dyn Fn(usize) + Sync));

// SAFETY: the closure behind the pointer is `Sync`, and `Crew::run` keeps it alive until every
// member that entered the task has finished with it.
unsafe impl Send for Task {}

/// [`Crew::state`]: the posted task's number above this bit, ...
const GENERATION_SHIFT: u32 = 32;
/// ... whether it is closed to helpers that have not entered it yet, ...
const CLOSED: u64 = 1 << 31;
/// ... and how many helpers have entered it.
const ENTERED: u64 = CLOSED - 1;

/// The calling thread and the pool threads of a `run` call, spinning while the call lasts and
/// running each task the caller posts.
struct Crew {
    members: usize,
    /// The current task's generation, `CLOSED` flag and entered count, in one word so that a
    /// helper enters exactly the task it saw posted, or none.
    state: AtomicU64,
    task: Mutex<Option<Task>>,
    /// Helpers that have finished the current task.
    finished: AtomicUsize,
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    dismissed: AtomicBool,
}

impl Crew {
    fn new(members: usize) -> Self {
        Self {
            members,
            state: AtomicU64::new(0),
            task: Mutex::new(None),
            finished: AtomicUsize::new(0),
            panic: Mutex::new(None),
            dismissed: AtomicBool::new(false),
        }
    }

    /// A helper's loop: enter every task posted and still open until the call is over.
    fn serve(&self, member: usize) {
        // Parallel helpers called inside a task run serially.
        let _serial = Flag::set(&SERIAL);
        let mut seen = 0;
        loop {
            let mut spins = 0u32;
            let state = loop {
                if self.dismissed.load(Ordering::Acquire) {
                    return;
                }
                let state = self.state.load(Ordering::Acquire);
                let generation = state >> GENERATION_SHIFT;
                if generation != seen {
                    if state & CLOSED == 0 {
                        break state;
                    }
                    seen = generation;
                }
                if spins >= 1 << 14 && crowded(self.members) {
                    // Another caller needs the core more than an idle helper does.
                    std::thread::sleep(NAP);
                    continue;
                }
                pause(&mut spins);
            };
            if self
                .state
                .compare_exchange(state, state + 1, Ordering::AcqRel, Ordering::Acquire)
                .is_err()
            {
                continue;
            }
            seen = state >> GENERATION_SHIFT;
            // The caller waits for this helper's `finished` before it clears the slot. (The
            // guard must go at once: the other members read the slot too.)
            let task = *lock(&self.task);
            if let Some(task) = task {
                // SAFETY: the caller keeps the closure alive until this helper has finished.
                let outcome = catch_unwind(AssertUnwindSafe(|| unsafe { (*task.0)(member) }));
                if let Err(payload) = outcome {
                    *lock(&self.panic) = Some(payload);
                }
            }
            self.finished.fetch_add(1, Ordering::AcqRel);
        }
    }

    /// Runs `f(member)` on the caller (member 0) and on the helpers, and returns when all that
    /// took part have finished; a panic in any of them is resumed here. With `everyone`, every
    /// helper must take part (and the caller waits for those not yet awake); otherwise the task
    /// closes when the caller's own part is done, and helpers still asleep skip it.
    fn run(&self, f: &(dyn Fn(usize) + Sync), everyone: bool) {
        // SAFETY (lifetime erasure): this function does not return before every member that
        // entered the task has finished it, and the slot is cleared before it returns.
        let erased: *const (dyn Fn(usize) + Sync) = unsafe { std::mem::transmute(f) };
        *lock(&self.task) = Some(Task(erased));
        self.finished.store(0, Ordering::Relaxed);
        let generation = (self.state.load(Ordering::Relaxed) >> GENERATION_SHIFT) + 1;
        self.state
            .store(generation << GENERATION_SHIFT, Ordering::Release);
        let mine = {
            let _serial = Flag::set(&SERIAL);
            catch_unwind(AssertUnwindSafe(|| f(0)))
        };
        let helpers = if everyone {
            self.members - 1
        } else {
            (self.state.fetch_or(CLOSED, Ordering::AcqRel) & ENTERED) as usize
        };
        let mut spins = 0u32;
        while self.finished.load(Ordering::Acquire) < helpers {
            pause(&mut spins);
        }
        *lock(&self.task) = None;
        if let Err(payload) = mine {
            resume_unwind(payload);
        }
        if let Some(payload) = lock(&self.panic).take() {
            resume_unwind(payload);
        }
    }
}

/// How long an idle helper sleeps between looks for work while the cores are crowded: short
/// beside a step of the filter, long beside the core time a spinning helper takes.
const NAP: std::time::Duration = std::time::Duration::from_micros(50);

/// One step of a wait: spin a while, then give the core away each time.
fn pause(spins: &mut u32) {
    if *spins < 1 << 14 {
        *spins += 1;
        std::hint::spin_loop();
    } else {
        std::thread::yield_now();
    }
}

/// Runs `f` with this thread's crew, if it has one and no crew task is running; tasks posted
/// from inside a task (or off the caller's thread) find none and run serially.
fn with_crew<R>(f: impl FnOnce(Option<&Crew>) -> R) -> R {
    match CREW.with(|c| c.take()) {
        Some(crew) => {
            let _restore = Restore(Some(crew));
            f(Some(crew))
        }
        None => f(None),
    }
}

/// The number of threads the current call may use.
pub(crate) fn current_threads() -> usize {
    if SERIAL.with(Cell::get) || forked() {
        1
    } else {
        match CREW.with(Cell::get) {
            None => rayon::current_num_threads(),
            Some(crew) if crowded(crew.members) => 1,
            Some(crew) => crew.members,
        }
    }
}

/// Threads a `spmd` region may use here: the crew's size inside `run` (1 while the cores are
/// crowded), else 1.
pub(crate) fn spmd_threads() -> usize {
    match CREW.with(Cell::get) {
        Some(crew) if !forked() && !crowded(crew.members) => crew.members,
        _ => 1,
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
        with_crew(|crew| {
            let crew = crew.expect("spmd_threads > 1 means a crew");
            // (Not `spmd_threads()`, which may have dropped to 1 since the caller asked.)
            assert!(
                workers <= crew.members,
                "spmd needs a crew of {workers} threads"
            );
            crew.run(
                &|member| {
                    if member < workers {
                        work(member);
                    }
                },
                true,
            )
        });
    }
}

/// Locks `mutex`, whether or not a thread panicked while holding it: what the crate's mutexes
/// guard stays consistent, and the panic itself is re-raised once the parallel work is done.
pub(crate) fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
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

/// The pool of `helpers` threads, shared by the calls of one thread count (`helpers + 1`).
fn pool(helpers: usize) -> Arc<Pool> {
    REGISTER_FORK_HANDLER.call_once(register_fork_handler);
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<Pool>>>> = OnceLock::new();
    let mut pools = lock(POOLS.get_or_init(Default::default));
    pools
        .entry(helpers)
        .or_insert_with(|| {
            let pool = ThreadPoolBuilder::new()
                .num_threads(helpers)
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
        return items.into_iter().map(f).collect();
    }
    with_crew(|crew| match crew {
        None => items.into_par_iter().map(f).collect(),
        Some(crew) => {
            let slots: Vec<Mutex<(Option<T>, Option<R>)>> = items
                .into_iter()
                .map(|t| Mutex::new((Some(t), None)))
                .collect();
            let next = AtomicUsize::new(0);
            // Items go to whoever asks first; a helper still waking up may find none left.
            let take_items = |_| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(slot) = slots.get(i) else { break };
                let mut slot = lock(slot);
                if let Some(item) = slot.0.take() {
                    slot.1 = Some(f(item));
                }
            };
            crew.run(&take_items, false);
            slots
                .into_iter()
                .map(|s| {
                    let (_, result) = s.into_inner().unwrap_or_else(|e| e.into_inner());
                    result.expect("every item was mapped")
                })
                .collect()
        }
    })
}

/// Rows handed out at a time by [`for_each_row`].
const ROWS_PER_ITEM: usize = 8;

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
    let bands: Vec<_> = inner
        .chunks_mut(stride * ROWS_PER_ITEM)
        .enumerate()
        .collect();
    map(bands, |(i, band)| {
        for (k, row) in band.chunks_mut(stride).enumerate() {
            f(i * ROWS_PER_ITEM + k, &mut row[1..=cols]);
        }
    });
}

/// Rows per band of the passes that share an image's rows among the workers.
pub(crate) const BAND_ROWS: usize = 64;

/// `0..rows` in bands of [`BAND_ROWS`] rows, the work items of those passes.
pub(crate) fn row_bands(rows: usize) -> Vec<std::ops::Range<usize>> {
    (0..rows)
        .step_by(BAND_ROWS)
        .map(|y| y..(y + BAND_ROWS).min(rows))
        .collect()
}

/// Splits `0..weights.len()` into `parts` contiguous bands of at least `min_len` items and
/// near-equal total weight (fewer bands if there are too few items).
pub(crate) fn balanced_bands(
    weights: &[u64],
    parts: usize,
    min_len: usize,
) -> Vec<std::ops::Range<usize>> {
    let min_len = min_len.max(1);
    let parts = parts.clamp(1, (weights.len() / min_len).max(1));
    let total: u64 = weights.iter().sum();
    let mut bands = Vec::with_capacity(parts);
    // `before`: the weight of the items before item `i`.
    let (mut start, mut before) = (0, 0u64);
    for (i, &w) in weights.iter().enumerate() {
        // Bands to start after the current one.
        let later = parts - bands.len() - 1;
        if later > 0 && i - start >= min_len {
            // The band ends at its share of the weight, on whichever side of item `i` is nearer
            // (a heavy item must not always fall to the band before it), keeping enough items
            // for the bands still to come.
            let share = total * (bands.len() as u64 + 1) / parts as u64;
            let after = before + w;
            let nearer_before = after > share && after - share > share.saturating_sub(before);
            if nearer_before || weights.len() - i == later * min_len {
                bands.push(start..i);
                start = i;
            }
        }
        before += w;
    }
    bands.push(start..weights.len());
    bands
}

#[cfg(test)]
/// For tests that start threads: runs `body` on a thread of its own and returns its result, or
/// fails the calling test once `seconds` have passed without one, so that a deadlocked pool or
/// barrier fails the run instead of hanging it. A panic in `body` reaches the caller unchanged.
pub(crate) fn finishes_within<T: Send + 'static>(
    seconds: u64,
    body: impl FnOnce() -> T + Send + 'static,
) -> T {
    use std::sync::mpsc::{channel, RecvTimeoutError};
    let (send, receive) = channel();
    let worker = std::thread::spawn(move || {
        // A send fails only once the test has given up waiting; there is nothing left to do.
        let _ = send.send(body());
    });
    match receive.recv_timeout(std::time::Duration::from_secs(seconds)) {
        Ok(out) => {
            worker.join().expect("the body returned");
            out
        }
        // The sender went away without a result: `body` panicked.
        Err(RecvTimeoutError::Disconnected) => match worker.join() {
            Err(panic) => resume_unwind(panic),
            Ok(()) => unreachable!("the body neither returned nor panicked"),
        },
        Err(RecvTimeoutError::Timeout) => {
            panic!("did not finish within {seconds} s: a deadlock, or a far too slow machine")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_bands_split_the_weight_evenly() {
        assert_eq!(balanced_bands(&[1, 1, 1, 1], 2, 1), vec![0..2, 2..4]);
        assert_eq!(balanced_bands(&[1, 1, 1, 9, 1, 1], 2, 1), vec![0..3, 3..6]);
        assert_eq!(balanced_bands(&[3, 3, 1, 3], 2, 1), vec![0..2, 2..4]);
        assert_eq!(balanced_bands(&[5], 3, 1), vec![0..1]);
        assert_eq!(balanced_bands(&[9, 1, 1, 1, 1, 1], 2, 3), vec![0..3, 3..6]);
        assert_eq!(balanced_bands(&[1, 1, 1, 1, 1, 9], 2, 2), vec![0..4, 4..6]);
        assert_eq!(balanced_bands(&[1; 5], 2, 3), vec![0..5], "too few for two");
        let weights = [3, 0, 0, 7, 1, 1, 1, 8, 2, 0, 0, 6];
        for min_len in 1..4 {
            for parts in 1..=weights.len() / min_len {
                let b = balanced_bands(&weights, parts, min_len);
                assert_eq!(b.len(), parts);
                assert!(b.windows(2).all(|w| w[0].end == w[1].start) && b[0].start == 0);
                assert!(
                    b.iter().all(|r| r.len() >= min_len),
                    "{parts} bands of {min_len}"
                );
                assert_eq!(b.last().unwrap().end, weights.len());
            }
        }
    }

    /// Runs `f` until it returns true, up to 10 s: tests running beside this one claim threads
    /// too, and a crew's steps run serially while they crowd the cores.
    fn eventually(f: impl Fn() -> bool) -> bool {
        (0..1000).any(|_| {
            f() || {
                std::thread::sleep(std::time::Duration::from_millis(10));
                false
            }
        })
    }

    #[test]
    fn serial_run_reports_one_thread() {
        finishes_within(30, || {
            assert_eq!(run(1, current_threads), 1);
            assert!(eventually(|| run(3, current_threads) == 3));
            assert!(eventually(|| run(3, spmd_threads) == 3));
            assert_eq!(spmd_threads(), 1, "outside run, spmd regions are serial");
        });
    }

    #[test]
    fn crowded_cores_make_a_crew_serial() {
        finishes_within(30, || {
            // Another caller's claim, as large as the machine.
            let other = Claim::new(cores());
            assert_eq!(run(2, || (current_threads(), spmd_threads())), (1, 1));
            let squares = run(2, || map((0..16).collect(), |i: u64| i * i));
            assert_eq!(squares, (0..16).map(|i| i * i).collect::<Vec<_>>());
            drop(other);
            assert!(eventually(|| run(2, current_threads) == 2));
        });
    }

    #[test]
    fn spmd_workers_meet_at_every_barrier() {
        let rounds = finishes_within(30, || {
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
            counter.into_inner()
        });
        assert_eq!(rounds, 3 * 200);
    }

    #[test]
    fn crew_helpers_keep_order_and_use_every_member() {
        finishes_within(30, || {
            // A test running beside this one may hold the 2-thread pool, and a call that finds
            // it busy runs serially: such a call is tried again.
            let members = (0..100).find_map(|_| {
                let threads = Mutex::new(std::collections::HashSet::new());
                let out = run(2, || {
                    map((0..32).collect(), |i: u64| {
                        threads.lock().unwrap().insert(std::thread::current().id());
                        // Sleeping frees the core, and 32 x 2 ms gives the other member time to
                        // be scheduled even when other tests keep the machine busy.
                        std::thread::sleep(std::time::Duration::from_millis(2));
                        i * i
                    })
                });
                assert_eq!(out, (0..32).map(|i| i * i).collect::<Vec<_>>());
                let members = threads.into_inner().unwrap().len();
                (members == 2).then_some(members)
            });
            assert_eq!(members, Some(2));
            let (rows, stride) = (37, 7);
            let mut data = vec![0u8; (rows + 2) * stride];
            run(3, || {
                for_each_row(&mut data, stride, rows, |y, row| row.fill(y as u8 + 1))
            });
            for y in 0..rows {
                let row = &data[(y + 1) * stride..(y + 2) * stride];
                assert_eq!(row[0], 0);
                assert!(
                    row[1..stride - 1].iter().all(|&v| v == y as u8 + 1),
                    "row {y}"
                );
            }
        });
    }

    #[test]
    fn helpers_called_inside_a_task_run_serially() {
        // On the caller's thread too, which belongs to no pool: a nested parallel map there
        // must not start rayon's global pool beside the crew.
        let inner = finishes_within(30, || {
            run(2, || {
                map((0..64).collect(), |i: usize| {
                    let nested = map(vec![i, i + 1], |j| (j, std::thread::current().id()));
                    (current_threads(), spmd_threads(), nested)
                })
            })
        });
        assert_eq!(inner.len(), 64);
        for (threads, spmd, nested) in inner {
            assert_eq!((threads, spmd), (1, 1));
            assert!(nested.iter().all(|&(_, id)| id == nested[0].1));
        }
    }

    #[test]
    fn a_panic_in_a_crew_task_reaches_the_caller_and_the_pool_recovers() {
        let after = finishes_within(30, || {
            let outcome = std::panic::catch_unwind(|| {
                run(2, || {
                    map(
                        (0..8).collect(),
                        |i: u32| if i == 5 { panic!("item 5") } else { i },
                    )
                })
            });
            assert!(outcome.is_err());
            run(2, || map(vec![1, 2, 3], |i: u32| i + 1))
        });
        assert_eq!(after, vec![2, 3, 4]);
    }

    #[test]
    fn concurrent_calls_on_one_pool_do_not_deadlock() {
        // Four callers share the one pool of 2-thread crews: a call that finds the pool busy
        // runs serially (a crew of one). Each call's workers pass a barrier 100 times, and every
        // worker of every call must get through.
        let (finished, started) = finishes_within(60, || {
            let (finished, started) = (AtomicUsize::new(0), AtomicUsize::new(0));
            std::thread::scope(|s| {
                for _ in 0..4 {
                    s.spawn(|| {
                        run(2, || {
                            let workers = spmd_threads();
                            started.fetch_add(workers, Ordering::Relaxed);
                            spmd(workers, |_, b| {
                                (0..100).for_each(|_| b.wait());
                                finished.fetch_add(1, Ordering::Relaxed);
                            })
                        })
                    });
                }
            });
            (finished.into_inner(), started.into_inner())
        });
        assert!((4..=4 * 2).contains(&started));
        assert_eq!(finished, started);
    }
}
