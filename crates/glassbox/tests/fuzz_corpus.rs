//! Replays the fuzz corpus (`fuzz/corpus/<target>/`) and the crash-regression inputs
//! (`fuzz/regressions/<target>/`) through the same entry points the fuzz targets use, on stable:
//! no input may panic. The fuzzers themselves need nightly (`cargo fuzz run`, see fuzz/README.md).

use std::path::PathBuf;

#[test]
fn the_fuzz_corpus_and_regressions_run_without_panics() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    let mut total = 0;
    for target in glassbox::fuzzing::TARGETS {
        let mut n = 0;
        for kind in ["corpus", "regressions"] {
            let dir = root.join(kind).join(target);
            let Ok(entries) = std::fs::read_dir(&dir) else { continue };
            let mut files: Vec<PathBuf> =
                entries.map(|e| e.unwrap().path()).filter(|p| p.is_file()).collect();
            files.sort();
            for f in files {
                let data = std::fs::read(&f).unwrap();
                let ok = std::panic::catch_unwind(|| glassbox::fuzzing::run(target, &data));
                assert!(matches!(ok, Ok(true)), "{target}: {} panicked", f.display());
                n += 1;
            }
        }
        assert!(n > 0, "no corpus for fuzz target {target}");
        total += n;
    }
    eprintln!("{total} inputs replayed");
}
