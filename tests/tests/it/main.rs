//! The integration tests of `deocclude-tests`, one module per subject, built as one test binary
//! (one link instead of one per file). `cargo test -p deocclude-tests --test it <module>::`
//! runs one module.

mod bad_input;
mod common;
mod compress_out;
mod compressed;
mod crash;
mod determinism;
mod generator;
mod geotiff;
mod implicit;
mod make;
mod pipeline;
mod ply_colors;
mod quality;
mod regions;
mod samples_walk;
mod shadows;
mod tiles;
mod viewer;
