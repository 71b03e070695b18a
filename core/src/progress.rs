//! Progress of long runs: a bar (indicatif) on a terminal, a plain log line every few
//! seconds otherwise (CI logs, files), nothing with `--quiet`.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::time::Instant;

/// Reports progress towards `total` steps.
pub struct Progress {
    bar: Option<ProgressBar>,
    plain: bool,
    total: u64,
    start: Instant,
    last: Instant,
}

impl Progress {
    /// A reporter for `total` steps; `quiet` silences it.
    pub fn new(total: u64, quiet: bool) -> Self {
        let now = Instant::now();
        if quiet {
            return Self {
                bar: None,
                plain: false,
                total,
                start: now,
                last: now,
            };
        }
        if std::io::stderr().is_terminal() {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {msg}  ETA {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            Self {
                bar: Some(bar),
                plain: false,
                total,
                start: now,
                last: now,
            }
        } else {
            Self {
                bar: None,
                plain: true,
                total,
                start: now,
                last: now,
            }
        }
    }

    /// At step `step`: `msg` describes the state (simulated time, broken bonds, …).
    pub fn update(&mut self, step: u64, msg: impl FnOnce() -> String) {
        if let Some(b) = &self.bar {
            if self.last.elapsed().as_millis() >= 100 {
                self.last = Instant::now();
                b.set_position(step);
                b.set_message(msg());
            }
        } else if self.plain && self.last.elapsed().as_secs_f64() >= 2.0 {
            self.last = Instant::now();
            let done = step as f64 / self.total.max(1) as f64;
            let el = self.start.elapsed().as_secs_f64();
            let eta = if done > 0.0 {
                el / done * (1.0 - done)
            } else {
                f64::NAN
            };
            line(format_args!(
                "step {step}/{} ({:.0} %), {}, ETA {eta:.0} s",
                self.total,
                100.0 * done,
                msg()
            ));
        }
    }

    /// Ends the bar.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Writes one line on stderr, ignoring a closed or failing stream: a run whose terminal
/// or pipe has gone keeps computing and writing its files (the command line ignores
/// SIGPIPE during runs, so such a write returns an error instead of ending the process).
pub fn line(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{args}");
}
