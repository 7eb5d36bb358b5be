//! Shared by the targets: runs one input through a reader.
//!
//! libfuzzer-sys's panic hook aborts on any panic, but a reader (`vat`) wraps a third-party
//! decoder in `catch_unwind` and turns its panics into errors on purpose. So the
//! hook is replaced by one that only remembers the message, and the input counts as a crash
//! (abort, with the message) only when a panic escapes the reader. `FUZZ_STRICT=1` also
//! aborts on panics that a reader caught.
use std::cell::RefCell;
use std::panic::{self, AssertUnwindSafe};
use std::sync::{Once, OnceLock};

thread_local! {
    static LAST: RefCell<Option<String>> = const { RefCell::new(None) };
}

pub fn check(reader: impl FnOnce()) {
    static INIT: Once = Once::new();
    static STRICT: OnceLock<bool> = OnceLock::new();
    INIT.call_once(|| {
        panic::set_hook(Box::new(|info| {
            LAST.with(|l| *l.borrow_mut() = Some(info.to_string()));
        }));
    });
    LAST.with(|l| *l.borrow_mut() = None);
    let escaped = panic::catch_unwind(AssertUnwindSafe(reader)).is_err();
    let message = LAST.with(|l| l.borrow_mut().take());
    let strict = *STRICT.get_or_init(|| std::env::var_os("FUZZ_STRICT").is_some_and(|v| v == "1"));
    if escaped || (strict && message.is_some()) {
        let what = if escaped { "escaped the reader" } else { "was caught by the reader" };
        eprintln!("panic {what}: {}", message.unwrap_or_default());
        std::process::abort();
    }
}
