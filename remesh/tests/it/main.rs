//! The integration tests of `remesh`, one module per subject, built as one test binary
//! (one link instead of one per file). `cargo test -p remesh --test it <module>::`
//! runs one module.

mod bad_input;
mod common;
mod port;
mod rasters;
