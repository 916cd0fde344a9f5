//! The threads fits run on: a rayon pool whose threads have the lowest
//! scheduling priority, so that the API's threads run first whenever they
//! have work. Fits are CPU-bound for minutes; a request must be answered in
//! milliseconds while they run (issue 5). The live previews have a pool of
//! their own at the default priority (issue 21).
//!
//! On Linux a fit thread is SCHED_IDLE as well as nice 19: a thread of
//! another policy that wakes takes its core at once, where a nice-19 thread
//! kept it for the rest of its slice. Measured with `fauna bench preview
//! --set CAT` (2 training fits beside the previews), preview p50 300–316 ms
//! against 336–346 ms at nice 19 alone, runs alternated.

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

/// On Linux the policy and the nice value belong to a thread, not to the
/// process; elsewhere the fit threads keep the default priority.
fn lower_this_threads_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: sched_setscheduler reads the parameter it is given, setpriority
    // no memory; pid or who = 0 is the calling thread.
    unsafe {
        let idle = libc::sched_param { sched_priority: 0 };
        if libc::sched_setscheduler(0, libc::SCHED_IDLE, &idle) != 0 {
            tracing::warn!(
                "could not make a fit thread SCHED_IDLE: {}",
                std::io::Error::last_os_error()
            );
        }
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
        // SAFETY: reads the calling thread's policy
        let policies: Vec<i32> = pool.broadcast(|_| unsafe { libc::sched_getscheduler(0) });
        assert_eq!(policies, vec![libc::SCHED_IDLE; pool.current_num_threads()]);
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
        assert_eq!(pool.install(niceness), FIT_NICENESS);
        assert_eq!(niceness(), before);
    }
}
