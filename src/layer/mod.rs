//! Layer kinds and the reference views they produce.

pub mod cutout;
