//! Progress and cancellation of a long computation (a fit's starts, profile steps,
//! sampler iterations, a study's simulations), one type for all of them.
//!
//! The computation calls [`Progress::tick`] (or [`Progress::tick_every`]) from its
//! worker threads after each unit of work and stops when it answers `false`; whoever
//! started it is told the units done so far and cancels by answering `false` in turn.
//! [`Progress::none`] reports nowhere and never cancels.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// The callback a [`Progress`] reports to: units done so far → whether to go on.
pub type Report<'a> = &'a (dyn Fn(usize) -> bool + Sync);

/// Units done, whether the computation was cancelled, and where to report.
pub struct Progress<'a> {
    done: AtomicUsize,
    cancelled: AtomicBool,
    report: Option<Report<'a>>,
}

impl<'a> Progress<'a> {
    /// Progress reported to `report`.
    pub fn new(report: Report<'a>) -> Progress<'a> {
        Progress {
            done: AtomicUsize::new(0),
            cancelled: AtomicBool::new(false),
            report: Some(report),
        }
    }

    /// Progress reported nowhere, never cancelled.
    pub fn none() -> Progress<'static> {
        Progress {
            done: AtomicUsize::new(0),
            cancelled: AtomicBool::new(false),
            report: None,
        }
    }

    /// One unit done, reported; `false` once the computation is cancelled.
    pub fn tick(&self) -> bool {
        self.tick_every(1)
    }

    /// One unit done, reported when the count is a multiple of `every` (a computation
    /// of many small units reports about a hundred times, not at each one); `false`
    /// once the computation is cancelled (and from then on nothing is counted or reported).
    pub fn tick_every(&self, every: usize) -> bool {
        if self.cancelled() {
            return false;
        }
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        if let Some(report) = self.report
            && done.is_multiple_of(every.max(1))
            && !report(done)
        {
            self.cancelled.store(true, Ordering::Relaxed);
        }
        !self.cancelled()
    }

    /// Whether the computation was cancelled.
    pub fn cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }

    /// Units done so far.
    pub fn done(&self) -> usize {
        self.done.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::Progress;
    use std::sync::Mutex;

    #[test]
    fn reports_the_count_and_stops_once_cancelled() {
        let seen = Mutex::new(Vec::new());
        let report = |n: usize| {
            seen.lock().unwrap().push(n);
            n < 4
        };
        let progress = Progress::new(&report);
        assert!(progress.tick_every(2));
        assert!(progress.tick_every(2));
        assert!(progress.tick());
        assert!(!progress.tick(), "the report answered false at 4");
        assert!(progress.cancelled());
        assert!(
            !progress.tick(),
            "cancelled stays cancelled, and reports no more"
        );
        assert_eq!(*seen.lock().unwrap(), vec![2, 3, 4]);
        assert_eq!(progress.done(), 4);
        let quiet = Progress::none();
        assert!((0..10).all(|_| quiet.tick()) && !quiet.cancelled());
    }
}
