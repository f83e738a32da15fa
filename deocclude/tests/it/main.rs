//! The integration tests of `deocclude`, one module per subject, built as one test binary
//! (one link instead of one per file). `cargo test -p deocclude --test it <module>::`
//! runs one module.

mod gltf_extensions;
mod mesh_io;
mod ply;
