//! The integration tests of `segment`, one module per subject, built as one test binary
//! (one link instead of one per file). `cargo test -p segment --test it <module>::`
//! runs one module.

mod autzen;
mod autzen_truth;
mod cli;
mod common;
mod onnx;
mod port;
mod synthetic;
