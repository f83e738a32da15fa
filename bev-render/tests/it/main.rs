//! The integration tests of `bev-render`, one module per subject, built as one test binary
//! (one link instead of one per file). `cargo test -p bev-render --test it <module>::`
//! runs one module.

mod autzen;
mod cli;
mod color;
mod common;
mod coverage;
mod heights;
mod manifest;
mod tileset;
