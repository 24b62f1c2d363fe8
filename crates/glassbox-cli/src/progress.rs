//! A one-line progress bar on stderr (updated every 5%).

use std::cell::Cell;
use std::io::Write;

pub struct Bar {
    label: String,
    total: usize,
    last_pct: Cell<usize>,
}

impl Bar {
    pub fn new(label: &str, total: usize) -> Self {
        Bar { label: label.into(), total: total.max(1), last_pct: Cell::new(usize::MAX) }
    }

    /// Shows `done` of the total, with `detail` after the bar.
    pub fn set_with(&self, done: usize, detail: &str) {
        let pct = 100 * done.min(self.total) / self.total;
        if pct != self.last_pct.get() && pct.is_multiple_of(5) {
            self.last_pct.set(pct);
            eprint!("\r{} [{:<20}] {pct:>3}% {detail}", self.label, "#".repeat(pct / 5));
            let _ = std::io::stderr().flush();
        }
    }

    pub fn set(&self, done: usize) {
        self.set_with(done, "");
    }

    pub fn finish(&self) {
        eprintln!();
    }
}
