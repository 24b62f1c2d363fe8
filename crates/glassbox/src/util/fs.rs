//! Files written whole or not at all.

use std::path::Path;

/// Writes `contents` to `path` through a temporary file in the same folder and a rename, so a
/// reader (or a run interrupted half-way) never sees a partial file. Creates the parent folders.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<(), crate::Error> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    }
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, contents).map_err(|e| crate::Error::io(path, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        crate::Error::io(path, e)
    })
}

/// Creates the folder `dir` and checks that files can be written into it.
pub fn writable_dir(dir: &Path) -> Result<(), crate::Error> {
    std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    let probe = dir.join(".glassbox-write-test");
    std::fs::write(&probe, b"").map_err(|e| crate::Error::io(dir, e))?;
    let _ = std::fs::remove_file(probe);
    Ok(())
}
