//! Test support: the procedural demo port scene ([`port`]) with its ground truth, and the
//! deterministic noise it is painted with ([`noise`]).

pub mod cli;
pub mod noise;
pub mod port;
pub mod quality;
pub mod tiles;
