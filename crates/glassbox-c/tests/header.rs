//! The committed header is what cbindgen makes of the source today (regenerate it with
//! `GLASSBOX_WRITE_HEADER=1 cargo test -p glassbox-c --test header`).

use std::path::Path;

#[test]
fn the_committed_header_is_current() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let mut generated = Vec::new();
    cbindgen::Builder::new()
        .with_crate(dir)
        .with_config(config)
        .generate()
        .expect("cbindgen reads the crate")
        .write(&mut generated);
    let path = dir.join("include/glassbox.h");
    if std::env::var_os("GLASSBOX_WRITE_HEADER").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let committed = std::fs::read(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "include/glassbox.h is not what cbindgen makes of src/lib.rs: regenerate it with \
         GLASSBOX_WRITE_HEADER=1 cargo test -p glassbox-c --test header"
    );
    let text = String::from_utf8(generated).unwrap();
    for f in [
        "gb_controller_new",
        "gb_controller_step",
        "gb_controller_prepare",
        "gb_controller_free",
        "gb_last_error",
    ] {
        assert!(text.contains(f), "the header lacks {f}");
    }
}
