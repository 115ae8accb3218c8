//! Filling the holes a transfer leaves, by kind (paper: "Hole filling").
//!
//! - [`crack`]: magnification cracks one or two pixels wide, closed across the crack;
//! - [`ewa`]: the other intralayer holes, by Elliptical Weighted Average interpolation of the
//!   layer around them;
//! - [`interlayer`]: disocclusions between layers, from the original layers' hidden pixels by
//!   forward or inverse mapping;
//! - [`completion`]: whatever is still empty (beyond the references, out of the EWA's reach,
//!   unseen by every layer), from the farther side of the hole.
//!
//! No fill mixes two layers in one pixel.

pub mod completion;
pub mod crack;
pub mod ewa;
pub mod interlayer;
