//! Rendering novel views: forward transfer ([`transfer`]), hole classification ([`holes`]),
//! intralayer hole filling (magnification cracks across the crack, [`cracks`], and the rest by
//! EWA, [`ewa`]) and the per-view pipeline that ties them together
//! ([`view`]).

pub(crate) mod cpu;
pub mod cracks;
pub mod ewa;
pub mod frame;
pub mod holes;
pub mod transfer;
pub mod view;
