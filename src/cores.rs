//! Work split over the machine's cores, results in order: the same output
//! as one core, sooner.
//!
//! The work runs on a pool of threads started once per process, not on
//! threads spawned per split. On the 2-core virtual machines this project
//! is measured on, a thread spawned while the spawner keeps working waits
//! in the spawner's run queue until the scheduler's load balancing moves it
//! to the idle core: 0.9 ms median, 4.9 ms at the 90th percentile, while
//! waking a pooled thread that sleeps on a channel takes 10 µs (both
//! measured here, same minute). A short split (Benchy's sort digits:
//! 1 ms) then ran its two halves one after the other. Under a real-time
//! policy (`chrt -f 50`) the kernel pushes a new thread to the idle core at
//! once, which is why the figures differed with and without it.

use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, sync_channel, Receiver, Sender};
use std::sync::{Mutex, OnceLock};

/// A job for a pooled thread, its borrows erased (see [`join`]).
type Job = Box<dyn FnOnce() + Send + 'static>;

/// One pooled thread: free to take a job when `idle`.
struct Worker {
    idle: AtomicBool,
    jobs: Sender<Job>,
}

/// The pool: one thread per core beyond the caller's.
fn pool() -> &'static [Worker] {
    static POOL: OnceLock<Vec<Worker>> = OnceLock::new();
    POOL.get_or_init(|| {
        let extra = std::thread::available_parallelism().map_or(1, |n| n.get()) - 1;
        let workers: Vec<Worker> = (0..extra)
            .filter_map(|k| {
                let (tx, rx) = channel::<Job>();
                let home = current_cpu();
                std::thread::Builder::new()
                    .name(format!("varilayer-core-{}", k + 1))
                    .spawn(move || {
                        leave(home);
                        serve(rx)
                    })
                    .ok()?;
                Some(Worker {
                    idle: AtomicBool::new(true),
                    jobs: tx,
                })
            })
            .collect();
        workers
    })
}

/// The core this thread runs on, if the system says.
fn current_cpu() -> Option<usize> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: sched_getcpu reads no memory of ours.
        let c = unsafe { libc::sched_getcpu() };
        usize::try_from(c).ok()
    }
    #[cfg(not(target_os = "linux"))]
    None
}

/// Moves this thread off core `home` (the spawner's) and lets it go
/// anywhere again, so the core it last ran on is another one.
///
/// Why: a waking thread goes back to the core it last ran on unless the
/// scheduler finds another idle, and on the 2-core virtual machines this
/// project is measured on it often does not look (its scan of the shared
/// cache's cores gives up while they were busy a moment ago). A pooled
/// thread born on the spawner's core then woke behind the spawner and ran
/// its share after the spawner's, one after the other: in half of 30
/// `layers` runs on Benchy the second reader started 2–3.5 ms late.
/// Having run once elsewhere, it wakes on that idle core. `layers` on
/// Benchy: median 17.7 against 20.7 ms with the `yield_now` this replaced
/// (150 rounds in turn); keeping the thread pinned there was no faster
/// (17.4 against 16.8 ms).
fn leave(home: Option<usize>) {
    #[cfg(target_os = "linux")]
    if let Some(home) = home {
        // SAFETY: the set is a plain bit mask on this frame, read and
        // written by the two calls with its own size.
        unsafe {
            let mut all: libc::cpu_set_t = std::mem::zeroed();
            let size = std::mem::size_of::<libc::cpu_set_t>();
            if libc::sched_getaffinity(0, size, &mut all) != 0
                || home >= 8 * size
                || !libc::CPU_ISSET(home, &all)
                || libc::CPU_COUNT(&all) < 2
            {
                return;
            }
            let mut away = all;
            libc::CPU_CLR(home, &mut away);
            if libc::sched_setaffinity(0, size, &away) == 0 {
                libc::sched_setaffinity(0, size, &all);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = home;
}

/// A pooled thread's loop. It sleeps between jobs: spinning for the next
/// one (3 ms after each job, with or without yielding the core) made
/// Benchy's `layers` 1–2 ms slower, not faster (medians of 150 interleaved
/// runs: 19.0 ms sleeping, 19.8 yielding, 21.3 spinning).
fn serve(rx: Receiver<Job>) {
    for job in rx {
        job();
    }
}

/// An idle pooled thread, marked busy; `None` when every one is busy
/// (then the caller does the work itself, so nested splits never wait on
/// each other).
fn claim() -> Option<&'static Worker> {
    pool().iter().find(|w| {
        w.idle
            .compare_exchange(true, false, Ordering::Acquire, Ordering::Relaxed)
            .is_ok()
    })
}

/// `(a(), b())`, `b` on a pooled thread while `a` runs here (on one core,
/// or with every pooled thread busy, both here, `a` first, and a panic in
/// `a` skips `b`). A panic in either is resumed here once both have
/// finished.
pub(crate) fn join<RA, RB: Send>(
    a: impl FnOnce() -> RA,
    b: impl FnOnce() -> RB + Send,
) -> (RA, RB) {
    let Some(worker) = claim() else {
        let ra = a();
        return (ra, b());
    };
    // The result waits in a slot of this frame and only the signal goes
    // through a channel, whose type is then the same for every join: a
    // channel of each result type made the channel's code a quarter of
    // the library's compiled functions (4,617 of 19,099 in the test
    // build, `-Z print-mono-items`).
    let slot: Mutex<Option<std::thread::Result<RB>>> = Mutex::new(None);
    let (tx, rx) = sync_channel::<()>(1);
    let slot_ref = &slot;
    let job: Box<dyn FnOnce() + Send + '_> = Box::new(move || {
        let rb = catch_unwind(AssertUnwindSafe(b));
        *slot_ref.lock().unwrap_or_else(|e| e.into_inner()) = Some(rb);
        // Free before the result is out, so a join right after this one
        // finds the thread idle.
        worker.idle.store(true, Ordering::Release);
        let _ = tx.send(());
    });
    // SAFETY: the job borrows from this call's caller (`b`'s captures and
    // the result type's lifetimes), which the 'static bound hides from the
    // compiler. It is sound because this function returns (or unwinds)
    // only after `rx.recv()` below has returned, and that happens only once
    // the job has put its result in the slot and sent the signal, or has
    // been dropped (the sender inside it gone): after either, the job
    // touches nothing borrowed again (what is left is dropping its own
    // sender). `a`'s panic is caught so it cannot unwind past the wait.
    let job: Job = unsafe { std::mem::transmute::<Box<dyn FnOnce() + Send + '_>, Job>(job) };
    if let Err(unsent) = worker.jobs.send(job) {
        // The pooled thread is gone (it never is in practice): run the job
        // here (it frees the worker and sends its result as on the thread).
        (unsent.0)();
    }
    let ra = catch_unwind(AssertUnwindSafe(a));
    let rb = rx.recv().map(|()| {
        let rb = slot.into_inner().unwrap_or_else(|e| e.into_inner());
        rb.expect("the job fills the slot before it signals")
    });
    match (ra, rb) {
        (Ok(ra), Ok(Ok(rb))) => (ra, rb),
        (Err(p), _) | (_, Ok(Err(p))) => resume_unwind(p),
        (Ok(_), Err(_)) => panic!("a pooled thread dropped its job unrun"),
    }
}

/// Runs `work` here and, if the pooled thread starts it before this thread
/// is through with it, there too; returns once neither runs it. For work
/// that both threads take from a common store (runs of records pulled in
/// turn), where a late second thread should take less, not make the first
/// wait: a pooled thread on a 2-core virtual machine's idle core can start
/// milliseconds late (its core must be woken: 2.5–4.5 ms in 12 of 25
/// `layers` runs on Benchy, the thread's first job).
pub(crate) fn share(work: &(dyn Fn() + Sync)) {
    let Some(worker) = claim() else {
        return work();
    };
    // Who runs the pooled side: it is either taken by the pooled thread or
    // called off by this one, never both. It lives on the heap because the
    // pooled thread may come to it after this call has returned.
    struct Side {
        state: std::sync::atomic::AtomicU8,
        panic: Mutex<Option<Box<dyn std::any::Any + Send>>>,
    }
    const WAITING: u8 = 0;
    const TAKEN: u8 = 1;
    const CALLED_OFF: u8 = 2;
    let side = std::sync::Arc::new(Side {
        state: std::sync::atomic::AtomicU8::new(WAITING),
        panic: Mutex::new(None),
    });
    let (tx, rx) = sync_channel::<()>(1);
    let theirs = std::sync::Arc::clone(&side);
    // SAFETY: `work` borrows from this call's caller, which the 'static
    // bound hides. The pooled thread calls it only after taking the state
    // from WAITING to TAKEN, and this call returns only after calling it off
    // (then the pooled thread never touches `work`) or, once it was taken,
    // after the signal sent when the call has returned (or the job was
    // dropped unrun, which drops the sender).
    let work_ref: &'static (dyn Fn() + Sync) =
        unsafe { std::mem::transmute::<&(dyn Fn() + Sync), &'static (dyn Fn() + Sync)>(work) };
    let job: Job = Box::new(move || {
        let taken = theirs
            .state
            .compare_exchange(WAITING, TAKEN, Ordering::AcqRel, Ordering::Acquire)
            .is_ok();
        if taken {
            if let Err(p) = catch_unwind(AssertUnwindSafe(work_ref)) {
                *theirs.panic.lock().unwrap_or_else(|e| e.into_inner()) = Some(p);
            }
        }
        worker.idle.store(true, Ordering::Release);
        if taken {
            let _ = tx.send(());
        }
    });
    if let Err(unsent) = worker.jobs.send(job) {
        drop(unsent);
        worker.idle.store(true, Ordering::Release);
        return work();
    }
    let mine = catch_unwind(AssertUnwindSafe(work));
    let called_off = side
        .state
        .compare_exchange(WAITING, CALLED_OFF, Ordering::AcqRel, Ordering::Acquire)
        .is_ok();
    if !called_off {
        let _ = rx.recv();
    }
    if let Err(p) = mine {
        resume_unwind(p);
    }
    let theirs = side.panic.lock().unwrap_or_else(|e| e.into_inner()).take();
    if let Some(p) = theirs {
        resume_unwind(p);
    }
}

/// `f` of each item, in order: the halves of the list on two cores (and so
/// on, down to one item each) when `parallel`, else one after the other here.
pub(crate) fn each<T: Send, R: Send>(
    mut items: Vec<T>,
    parallel: bool,
    f: &(impl Fn(T) -> R + Sync),
) -> Vec<R> {
    if !parallel || items.len() <= 1 {
        return items.into_iter().map(f).collect();
    }
    let right = items.split_off(items.len() / 2);
    let (mut a, b) = join(|| each(items, true, f), || each(right, true, f));
    a.extend(b);
    a
}

/// `f(0), f(1), …, f(n − 1)`, computed in contiguous runs on every core.
pub(crate) fn in_order<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    in_order_with(n, || (), |_, i| f(i))
}

/// [`in_order`] where each run keeps scratch space made by `init` once.
pub(crate) fn in_order_with<S, T: Send>(
    n: usize,
    init: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, usize) -> T + Sync,
) -> Vec<T> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .min(n.max(1));
    let per = n.div_ceil(threads.max(1)).max(1);
    let run = |from: usize| -> Vec<T> {
        let mut state = init();
        (from..(from + per).min(n))
            .map(|i| f(&mut state, i))
            .collect()
    };
    let mut out = Vec::with_capacity(n);
    runs(&run, 0, threads, per, &mut out);
    out
}

/// Runs `run(k · per)` for k in `first..first + count`, halving the range
/// over [`join`], and appends the results in order.
fn runs<T: Send>(
    run: &(impl Fn(usize) -> Vec<T> + Sync),
    first: usize,
    count: usize,
    per: usize,
    out: &mut Vec<T>,
) {
    if count <= 1 {
        if count == 1 {
            out.extend(run(first * per));
        }
        return;
    }
    let half = count / 2;
    let (mut lo, hi) = join(
        || {
            let mut v = Vec::new();
            runs(run, first, half, per, &mut v);
            v
        },
        || {
            let mut v = Vec::new();
            runs(run, first + half, count - half, per, &mut v);
            v
        },
    );
    out.append(&mut lo);
    out.extend(hi);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn join_returns_both_in_place_and_nests() {
        let data: Vec<u64> = (0..10_000).collect();
        let (lo, hi) = data.split_at(5_000);
        let (a, (b, c)) = join(
            || lo.iter().sum::<u64>(),
            || {
                join(
                    || hi[..10].iter().sum::<u64>(),
                    || hi[10..].iter().sum::<u64>(),
                )
            },
        );
        assert_eq!(a + b + c, data.iter().sum::<u64>());
        // Many joins in a row: each finds the pooled thread free again or
        // runs inline; either way every result is there.
        for k in 0..1000u64 {
            assert_eq!(join(|| k, || k + 1), (k, k + 1));
        }
    }

    #[test]
    fn a_panic_on_either_side_reaches_the_caller_after_both_ran() {
        // `b` borrows `started` and `done`: the panic must not leave `join`
        // while `b` runs on the pooled thread (inline, after `a` panicked,
        // `b` never starts).
        let (started, done) = (AtomicBool::new(false), AtomicBool::new(false));
        let r = catch_unwind(AssertUnwindSafe(|| {
            join(
                || panic!("here"),
                || {
                    started.store(true, Ordering::SeqCst);
                    std::thread::sleep(std::time::Duration::from_millis(20));
                    done.store(true, Ordering::SeqCst);
                },
            )
        }));
        assert!(r.is_err());
        assert!(
            !started.load(Ordering::SeqCst) || done.load(Ordering::SeqCst),
            "b was still running when the panic left join"
        );
        let r = catch_unwind(AssertUnwindSafe(|| {
            join(|| 1, || -> u8 { panic!("there") })
        }));
        assert!(r.is_err());
        // The pool still works after both.
        assert_eq!(join(|| 2, || 3), (2, 3));
    }

    #[test]
    fn each_keeps_the_order_on_both_paths() {
        for n in [0usize, 1, 2, 5, 64] {
            let want: Vec<String> = (0..n).map(|i| format!("{i}")).collect();
            for parallel in [false, true] {
                let got = each((0..n).collect(), parallel, &|i: usize| format!("{i}"));
                assert_eq!(got, want, "n {n}, parallel {parallel}");
            }
        }
    }

    #[test]
    fn shared_work_takes_every_item_once() {
        let items: Vec<std::sync::atomic::AtomicUsize> = (0..2000)
            .map(|_| std::sync::atomic::AtomicUsize::new(0))
            .collect();
        let next = std::sync::atomic::AtomicUsize::new(0);
        for round in 1..=50 {
            next.store(0, Ordering::SeqCst);
            share(&|| loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(item) = items.get(i) else { break };
                item.fetch_add(1, Ordering::SeqCst);
            });
            // Every item taken once more this round, and nothing runs on.
            assert!(items.iter().all(|c| c.load(Ordering::SeqCst) == round));
        }
    }

    #[test]
    fn a_panic_in_shared_work_reaches_the_caller() {
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let r = catch_unwind(AssertUnwindSafe(|| {
            share(&|| {
                if calls.fetch_add(1, Ordering::SeqCst) == 0 {
                    panic!("the first call")
                }
            })
        }));
        assert!(r.is_err());
        let n = std::sync::atomic::AtomicUsize::new(0);
        share(&|| {
            n.fetch_add(1, Ordering::SeqCst);
        });
        assert!((1..=2).contains(&n.load(Ordering::SeqCst)));
    }

    #[test]
    fn in_order_equals_a_serial_map() {
        for n in [0, 1, 2, 3, 7, 100, 1001] {
            let want: Vec<usize> = (0..n).map(|i| i * i).collect();
            assert_eq!(in_order(n, |i| i * i), want, "n {n}");
        }
    }
}
