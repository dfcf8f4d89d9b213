//! Independent jobs on a few threads, results in job order: deterministic output whatever
//! the scheduling.

use std::sync::atomic::{AtomicUsize, Ordering};

/// `requested` threads, 0 meaning one per core.
pub fn workers(requested: usize) -> usize {
    if requested > 0 {
        return requested;
    }
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `f(i)` for i in 0..n on `threads` threads (each with its own scratch `S`), in index order.
/// Jobs are taken in index order, so put the longest first.
pub fn parallel_map<R: Send, S: Default>(
    n: usize,
    threads: usize,
    f: impl Fn(usize, &mut S) -> R + Sync,
) -> Vec<R> {
    let threads = threads.min(n);
    if threads <= 1 {
        let mut s = S::default();
        return (0..n).map(|i| f(i, &mut s)).collect();
    }
    let next = AtomicUsize::new(0);
    let work = || {
        let mut s = S::default();
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                return done;
            }
            done.push((i, f(i, &mut s)));
        }
    };
    let mut results: Vec<(usize, R)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads).map(|_| scope.spawn(work)).collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    results.sort_unstable_by_key(|r| r.0);
    results.into_iter().map(|r| r.1).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_in_job_order_on_any_number_of_threads() {
        for threads in [1, 2, 5] {
            let squares = parallel_map(20, threads, |i, calls: &mut usize| {
                *calls += 1;
                (i * i, *calls)
            });
            let values: Vec<usize> = squares.iter().map(|r| r.0).collect();
            assert_eq!(values, (0..20).map(|i| i * i).collect::<Vec<_>>());
            // Each thread's scratch persists across its jobs.
            assert!(squares.iter().map(|r| r.1).max().unwrap() >= 20 / threads);
        }
    }
}
