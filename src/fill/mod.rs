//! Filling the holes a transfer leaves, by kind (paper: "Hole filling").
//!
//! - [`crack`]: magnification cracks one or two pixels wide, closed across the crack;
//! - [`ewa`]: the other intralayer holes, by Elliptical Weighted Average interpolation of the
//!   layer around them;
//! - [`interlayer`]: disocclusions between layers, from the original layers' hidden pixels by
//!   forward or inverse mapping;
//! - [`layer_inverse`]: the same holes by inverse mapping into the layers' own views (their
//!   images and depth), not their drawings into the composite;
//! - [`completion`]: whatever is still empty (beyond the references, out of the EWA's reach,
//!   unseen by every layer), from the farther side of the hole.
//!
//! No fill mixes two layers in one pixel.

pub mod completion;
pub mod crack;
pub mod ewa;
pub mod interlayer;
pub mod layer_inverse;
