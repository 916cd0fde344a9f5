//! The threads fits run on: a rayon pool whose threads have the lowest
//! scheduling priority, so that the API's threads run first whenever they
//! have work. Fits are CPU-bound for minutes; a request must be answered in
//! milliseconds while they run (issue 5). The live previews have a pool of
//! their own at the default priority (issue 21).

/// The nice value of a fit thread (Linux: 19 is the lowest priority).
pub const FIT_NICENESS: i32 = 19;

/// A pool of `threads` (`None`: one per core, or `RAYON_NUM_THREADS`) at
/// [`FIT_NICENESS`]. Whatever a closure passed to
/// [`rayon::ThreadPool::install`] runs in parallel runs on these threads too.
pub fn fit_pool(threads: Option<usize>) -> Result<rayon::ThreadPool, rayon::ThreadPoolBuildError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .thread_name(|i| format!("fauna-fit-{i}"))
        .start_handler(|_| lower_this_threads_priority())
        .build()
}

/// The live previews' threads (`threads` of them), at the default priority:
/// a preview answers a user who is clicking, so it runs before the fits.
pub fn preview_pool(threads: usize) -> Result<rayon::ThreadPool, rayon::ThreadPoolBuildError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("fauna-preview-{i}"))
        .build()
}

/// On Linux the nice value belongs to a thread, not to the process; elsewhere
/// the fit threads keep the default priority.
fn lower_this_threads_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority reads no memory; who = 0 is the calling thread.
    unsafe {
        if libc::setpriority(libc::PRIO_PROCESS, 0, FIT_NICENESS) != 0 {
            tracing::warn!(
                "could not lower a fit thread's priority: {}",
                std::io::Error::last_os_error()
            );
        }
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    fn niceness() -> i32 {
        // SAFETY: as above; getpriority may return -1 legitimately, which
        // a test on nice values ≥ 0 does not meet.
        unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
    }

    #[test]
    fn fit_threads_run_at_the_lowest_priority_and_the_caller_does_not() {
        let before = niceness();
        let pool = fit_pool(Some(3)).unwrap();
        assert_eq!(pool.current_num_threads(), 3);
        let inside: Vec<i32> = pool.broadcast(|_| niceness());
        assert_eq!(inside, vec![FIT_NICENESS; pool.current_num_threads()]);
        assert_eq!(pool.install(niceness), FIT_NICENESS);
        assert_eq!(niceness(), before);
    }
}
