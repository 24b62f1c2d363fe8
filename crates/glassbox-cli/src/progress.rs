//! Progress bars on stderr (`indicatif`): drawn only when stderr is a terminal, so redirected
//! output holds no `\r` frames; `--quiet` hides them everywhere. Every bar belongs to one
//! `MultiProgress`, so bars of work running in parallel (`library build --jobs`) stack instead of
//! overwriting each other, and [`message`] prints a line above them.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

static QUIET: AtomicBool = AtomicBool::new(false);

/// The process's bars.
fn bars() -> &'static MultiProgress {
    static BARS: OnceLock<MultiProgress> = OnceLock::new();
    BARS.get_or_init(MultiProgress::new)
}

/// A line on stderr, printed above the bars being drawn (an `eprintln!` would tear them).
pub fn message(line: &str) {
    bars().suspend(|| eprintln!("{line}"));
}

/// Hides every progress bar from now on (`--quiet`).
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// A progress bar with a label, a count and an ETA.
pub struct Bar(ProgressBar);

impl Bar {
    pub fn new(label: &str, total: usize) -> Self {
        let target = if QUIET.load(Ordering::Relaxed) {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        };
        let pb = ProgressBar::with_draw_target(Some(total as u64), target);
        // (a hidden bar stays out of the group: the group would draw it)
        let pb = if QUIET.load(Ordering::Relaxed) { pb } else { bars().add(pb) };
        pb.set_style(
            ProgressStyle::with_template("{prefix} [{bar:24}] {percent:>3}% {msg} (ETA {eta})")
                .expect("a valid template")
                .progress_chars("#> "),
        );
        pb.set_prefix(label.to_string());
        Bar(pb)
    }

    /// Shows `done` of the total, with `detail` after the bar.
    pub fn set_with(&self, done: usize, detail: &str) {
        self.0.set_position(done as u64);
        self.0.set_message(detail.to_string());
    }

    pub fn set(&self, done: usize) {
        self.0.set_position(done as u64);
    }

    /// One more done.
    pub fn inc(&self) {
        self.0.inc(1);
    }

    pub fn finish(&self) {
        self.0.finish_and_clear();
    }
}
