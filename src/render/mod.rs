//! Rendering novel views: transfer, hole classification, hole filling.

pub mod frame;
pub mod transfer;
