//! Small utilities with no domain knowledge: a deterministic random number generator, SIMD
//! dispatch, statistics, a dot product, comma-separated records (the `csv` crate), atomic file
//! writes, `key=value` lists, the sample time of a recorded time axis.

pub mod fs;
pub(crate) mod linalg;
pub mod list;
pub mod rng;
pub mod sampling;
pub(crate) mod simd;
pub mod stats;
pub(crate) mod table;

/// The message of a panic's payload (`panic!("...")` carries a `&str` or a `String`), for the
/// boundaries that catch a panic and report it (the C interface, the Python package, the CLI's
/// broken-pipe hook); `None` for any other payload.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> Option<&str> {
    payload.downcast_ref::<&str>().copied().or_else(|| payload.downcast_ref::<String>().map(String::as_str))
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_message_of_a_str_or_a_string_panic() {
        let quiet = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let of = |f: fn()| std::panic::catch_unwind(f).unwrap_err();
        let literal = of(|| panic!("a literal"));
        let formatted = of(|| panic!("formatted {}", 3));
        let other = of(|| std::panic::panic_any(7_u8));
        std::panic::set_hook(quiet);
        assert_eq!(super::panic_message(&*literal), Some("a literal"));
        assert_eq!(super::panic_message(&*formatted), Some("formatted 3"));
        assert_eq!(super::panic_message(&*other), None);
    }
}
