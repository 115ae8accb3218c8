//! Layer kinds and the reference views they produce.
//!
//! Every layer ends up as one or more [`ReferenceView`](crate::frame::ReferenceView)s: a
//! calibrated camera, the colour it saw and the metric depth of each covered pixel, tagged with
//! the layer's id. [`depth::DepthLayer`] builds them from one image with a depth or disparity
//! map, [`correspondence::CorrespondenceLayer`] from an image pair with dense correspondence, and
//! [`cutout::CutOut`] from a masked image with a depth profile (and, for a soft matte, its edge:
//! [`matte::Matte`]).

pub mod correspondence;
pub mod cutout;
pub mod depth;
pub mod matte;
pub mod model;
pub mod occlusion;
pub mod splat;
pub mod video;
