//! A one-line progress bar on stderr (redrawn at every 5% and at most twice a second between).

use std::cell::Cell;
use std::io::Write;
use std::time::Instant;

pub struct Bar {
    label: String,
    total: usize,
    last_pct: Cell<usize>,
    last_draw: Cell<Option<Instant>>,
}

impl Bar {
    pub fn new(label: &str, total: usize) -> Self {
        Bar {
            label: label.into(),
            total: total.max(1),
            last_pct: Cell::new(usize::MAX),
            last_draw: Cell::new(None),
        }
    }

    /// Shows `done` of the total, with `detail` after the bar.
    pub fn set_with(&self, done: usize, detail: &str) {
        let pct = 100 * done.min(self.total) / self.total;
        let stale = self.last_draw.get().is_none_or(|t| t.elapsed().as_secs_f64() >= 0.5);
        if (pct != self.last_pct.get() && pct.is_multiple_of(5)) || stale {
            self.last_pct.set(pct);
            self.last_draw.set(Some(Instant::now()));
            eprint!("\r{} [{:<20}] {pct:>3}% {detail}   ", self.label, "#".repeat(pct / 5));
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
