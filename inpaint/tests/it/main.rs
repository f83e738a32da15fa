//! The integration tests of `inpaint`, one module per subject, built as one test binary
//! (one link instead of one per file). `cargo test -p inpaint --test it <module>::`
//! runs one module.

mod common;
mod onnx;
mod pipeline;
mod port;
mod quality;
mod real_data;
mod regular;
mod shadows;
mod stream;
mod wide_masks;
