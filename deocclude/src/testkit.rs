//! How a test that cannot run says so.
//!
//! A test whose tool (ONNX Runtime, chromium, node, a Python package) or data
//! (`../shared/data`) is missing calls [`skip`] and returns. In a user's clone that prints a
//! line and records it, so `make test` can list every skip at the end instead of counting
//! the test as passed in silence. Under `DEOCCLUDE_REQUIRE_ALL=1` (set by `.ci/run`, which
//! installs everything) a skip is a failure: CI never passes a test that did not run.

use std::io::Write;

/// The variable that turns every skip into a failure.
pub const REQUIRE_ALL: &str = "DEOCCLUDE_REQUIRE_ALL";
/// The variable naming the file each skip is appended to (`make test` sets it and prints
/// the file at the end).
pub const SKIP_LOG: &str = "DEOCCLUDE_SKIP_LOG";

/// Whether skips are failures in this run.
pub fn require_all() -> bool {
    std::env::var(REQUIRE_ALL).is_ok_and(|v| !v.is_empty() && v != "0")
}

/// Records that `test` did not run because of `why`; panics instead under
/// `DEOCCLUDE_REQUIRE_ALL=1`. The caller returns right after.
#[track_caller]
pub fn skip(test: &str, why: &str) {
    if require_all() {
        panic!("{test} cannot run ({why}) and {REQUIRE_ALL} is set");
    }
    eprintln!("skipping {test}: {why}");
    if let Some(path) = std::env::var_os(SKIP_LOG) {
        let line = format!("{test}: {why}\n");
        // A lost line only shortens the summary; the test itself still reports the skip.
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
        {
            let _ = f.write_all(line.as_bytes());
        }
    }
}

/// The running test's name (libtest runs each test on a thread named after it), for
/// helpers shared by many tests that skip on their behalf.
pub fn current_test() -> String {
    std::thread::current()
        .name()
        .unwrap_or("unnamed test")
        .to_string()
}

/// [`skip`] on behalf of the running test ([`current_test`]).
#[track_caller]
pub fn skip_current(why: &str) {
    skip(&current_test(), why);
}
