//! Where the tests find the reference data: `GLASSBOX_DATA` when it is set, else the copies that
//! ship in the repository's `data/` (so that a fresh clone's `cargo test --workspace` runs them).

use std::path::{Path, PathBuf};

/// The data folder (with `ethz/` and `reference/`), or `None` with a note that the test is skipped.
pub fn data_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("GLASSBOX_DATA") {
        return Some(PathBuf::from(d));
    }
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data");
    if shipped.join("ethz").is_dir() {
        return Some(shipped);
    }
    eprintln!("skipped: no reference data (GLASSBOX_DATA is not set and data/ is missing)");
    None
}
