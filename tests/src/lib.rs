//! Test support: the procedural demo port scene and helpers for end-to-end tests.
