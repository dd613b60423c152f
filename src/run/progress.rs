//! A run's progress on stderr: indicatif's bar on a terminal; anywhere else (a batch job's log)
//! a plain line at most every `LOG_EVERY` and the last one at the end, so that a run of hours
//! shows it is alive and where it stopped.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// The least time between two plain lines.
pub const LOG_EVERY: Duration = Duration::from_secs(30);

pub struct Progress {
    bar: ProgressBar,
    log: Option<Log>,
}

impl Progress {
    /// Progress through `len` steps; nothing is shown unless `show`.
    pub fn steps(len: u64, show: bool) -> Self {
        Self::new(show, Some(len))
    }

    /// Progress of an iteration of unknown length.
    pub fn iterations(show: bool) -> Self {
        Self::new(show, None)
    }

    fn new(show: bool, len: Option<u64>) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let bar = match (show && terminal, len) {
            (false, _) => ProgressBar::hidden(),
            (true, Some(n)) => {
                let bar = ProgressBar::new(n);
                bar.set_style(ProgressStyle::with_template("{bar:30} step {pos}/{len} {msg} ETA {eta}").expect("a valid template"));
                bar
            }
            (true, None) => ProgressBar::new_spinner(),
        };
        let log = (show && !terminal).then(|| Log::new(Instant::now(), len));
        Progress { bar, log }
    }

    pub fn set_position(&self, position: u64) {
        self.bar.set_position(position);
    }

    /// One more step (or iteration) done, described by `message`.
    pub fn advance(&mut self, message: String) {
        // A hidden bar keeps its position too.
        self.bar.inc(1);
        if let Some(line) = self.log.as_mut().and_then(|log| log.line(Instant::now(), self.bar.position(), &message)) {
            eprintln!("{line}");
        }
        self.bar.set_message(message);
    }

    /// Ends the display; a plain log gets the last step's line if it held it back (a steady
    /// solve's converged residual, the step a run stopped at).
    pub fn finish(&mut self) {
        if let Some(line) = self.log.as_mut().and_then(|log| log.held_back.take()) {
            eprintln!("{line}");
        }
        self.bar.finish_and_clear();
    }
}

/// When a plain line is due, and its text.
struct Log {
    start: Instant,
    last: Option<Instant>,
    len: Option<u64>,
    /// The newest line not printed, for `Progress::finish`.
    held_back: Option<String>,
}

impl Log {
    fn new(start: Instant, len: Option<u64>) -> Self {
        Log { start, last: None, len, held_back: None }
    }

    /// The line for `position` at `now` if it is due: the first one, then one per `LOG_EVERY`.
    fn line(&mut self, now: Instant, position: u64, message: &str) -> Option<String> {
        let elapsed = now.duration_since(self.start).as_secs_f64();
        let line = match self.len {
            Some(n) => format!("[{elapsed:.0} s] step {position}/{n}, {message}"),
            None => format!("[{elapsed:.0} s] {message}"),
        };
        if self.last.is_some_and(|at| now.duration_since(at) < LOG_EVERY) {
            self.held_back = Some(line);
            return None;
        }
        self.last = Some(now);
        self.held_back = None;
        Some(line)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_lines_come_first_then_at_most_every_interval_and_the_held_back_last_at_the_end() {
        let start = Instant::now();
        let at = |s: u64| start + Duration::from_secs(s);
        let mut log = Log::new(start, Some(100));
        assert_eq!(log.line(at(2), 1, "t = 1e-3 s").as_deref(), Some("[2 s] step 1/100, t = 1e-3 s"));
        assert_eq!(log.line(at(20), 2, "x"), None);
        assert_eq!(log.line(at(31), 3, "x"), None, "30 s after the last line, not after the start");
        assert_eq!(log.line(at(32), 4, "y").as_deref(), Some("[32 s] step 4/100, y"));
        assert_eq!(log.held_back, None, "a printed line is not held back");
        assert_eq!(log.line(at(33), 5, "converged"), None);
        assert_eq!(log.held_back.as_deref(), Some("[33 s] step 5/100, converged"));
        let mut steady = Log::new(start, None);
        assert_eq!(steady.line(at(5), 1, "steady iteration 0").as_deref(), Some("[5 s] steady iteration 0"));
        assert_eq!(steady.line(at(6), 2, "steady iteration 1"), None);
        assert_eq!(steady.held_back.as_deref(), Some("[6 s] steady iteration 1"));
    }
}
