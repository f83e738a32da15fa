//! The integration tests of `texture-bake`, one module per subject, built as one test binary
//! (one link instead of one per file). `cargo test -p texture-bake --test it <module>::`
//! runs one module.

mod bake;
mod cli;
mod common;
mod port;
