//! Work split over the machine's cores in contiguous runs, results in order:
//! the same output as one core, sooner.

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
    if threads <= 1 {
        let mut state = init();
        return (0..n).map(|i| f(&mut state, i)).collect();
    }
    let per = n.div_ceil(threads);
    std::thread::scope(|s| {
        let runs: Vec<_> = (0..threads)
            .map(|t| {
                let (f, init) = (&f, &init);
                s.spawn(move || {
                    let mut state = init();
                    (t * per..((t + 1) * per).min(n))
                        .map(|i| f(&mut state, i))
                        .collect::<Vec<T>>()
                })
            })
            .collect();
        runs.into_iter()
            .flat_map(|h| h.join().expect("a worker thread panicked"))
            .collect()
    })
}
