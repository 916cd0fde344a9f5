//! `/metrics` in the Prometheus text format: HTTP requests by route and
//! status, a histogram of fit seconds, live previews by outcome and those
//! being fitted, and (read at scrape time) jobs by state.

use super::db::jobs::JobStatus;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

const FIT_BUCKETS: [f64; 10] = [0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0, 900.0, 3600.0];

#[derive(Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, String, u16), u64>>,
    fits: Mutex<Histogram>,
    previews: Mutex<BTreeMap<&'static str, u64>>,
    previews_running: AtomicU64,
}

/// A live preview being fitted, counted in `fauna_previews_running` until
/// dropped.
pub struct RunningPreview<'a>(&'a Metrics);

impl Drop for RunningPreview<'_> {
    fn drop(&mut self) {
        self.0.previews_running.fetch_sub(1, Ordering::Relaxed);
    }
}

#[derive(Default)]
struct Histogram {
    counts: [u64; FIT_BUCKETS.len()],
    count: u64,
    sum: f64,
}

impl Metrics {
    pub fn request(&self, method: &str, route: &str, status: u16) {
        if let Ok(mut map) = self.requests.lock() {
            *map.entry((method.to_string(), route.to_string(), status))
                .or_default() += 1;
        }
    }

    pub fn fit_seconds(&self, seconds: f64) {
        if let Ok(mut h) = self.fits.lock() {
            for (count, bound) in h.counts.iter_mut().zip(FIT_BUCKETS) {
                if seconds <= bound {
                    *count += 1;
                }
            }
            h.count += 1;
            h.sum += seconds;
        }
    }

    /// A live preview starts its fit.
    pub fn preview_running(&self) -> RunningPreview<'_> {
        self.previews_running.fetch_add(1, Ordering::Relaxed);
        RunningPreview(self)
    }

    /// A live preview ended: `answered`, `refused` (its input) or
    /// `cancelled` (its client went away).
    pub fn preview(&self, outcome: &'static str) {
        if let Ok(mut map) = self.previews.lock() {
            *map.entry(outcome).or_default() += 1;
        }
    }

    /// The metrics, with `jobs` counted by state.
    pub fn render(&self, jobs: &[(JobStatus, i64)]) -> String {
        let mut out = String::new();
        out.push_str("# HELP fauna_jobs Jobs by state.\n# TYPE fauna_jobs gauge\n");
        for state in JobStatus::ALL {
            let n = jobs.iter().find(|(s, _)| *s == state).map_or(0, |j| j.1);
            let _ = writeln!(out, "fauna_jobs{{state=\"{state}\"}} {n}");
        }
        out.push_str("# HELP fauna_fit_seconds Wall time of finished fit attempts.\n# TYPE fauna_fit_seconds histogram\n");
        if let Ok(h) = self.fits.lock() {
            for (count, bound) in h.counts.iter().zip(FIT_BUCKETS) {
                let _ = writeln!(out, "fauna_fit_seconds_bucket{{le=\"{bound}\"}} {count}");
            }
            let _ = writeln!(out, "fauna_fit_seconds_bucket{{le=\"+Inf\"}} {}", h.count);
            let _ = writeln!(out, "fauna_fit_seconds_sum {}", h.sum);
            let _ = writeln!(out, "fauna_fit_seconds_count {}", h.count);
        }
        out.push_str("# HELP fauna_previews_total Live previews by outcome.\n# TYPE fauna_previews_total counter\n");
        if let Ok(map) = self.previews.lock() {
            for (outcome, n) in map.iter() {
                let _ = writeln!(out, "fauna_previews_total{{outcome=\"{outcome}\"}} {n}");
            }
        }
        let _ = writeln!(
            out,
            "# HELP fauna_previews_running Live previews being fitted now.\n# TYPE fauna_previews_running gauge\nfauna_previews_running {}",
            self.previews_running.load(Ordering::Relaxed)
        );
        out.push_str("# HELP fauna_http_requests_total HTTP requests by route and status.\n# TYPE fauna_http_requests_total counter\n");
        if let Ok(map) = self.requests.lock() {
            for ((method, route, status), n) in map.iter() {
                let _ = writeln!(
                    out,
                    "fauna_http_requests_total{{method=\"{method}\",route=\"{route}\",status=\"{status}\"}} {n}"
                );
            }
        }
        out
    }
}
