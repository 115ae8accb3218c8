//! Rendering novel views: forward transfer ([`transfer`]), hole classification ([`holes`]),
//! intralayer hole filling ([`ewa`]) and the per-view pipeline that ties them together
//! ([`view`]).

pub mod ewa;
pub mod frame;
pub mod holes;
pub mod transfer;
pub mod view;
