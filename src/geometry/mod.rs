//! Epipolar and trifocal geometry, in `f64`.
//!
//! Conventions (binding for the whole crate):
//! - Points are pixels in the crate's pixel-centre convention (the centre of pixel `(i, j)` is
//!   `(i + 0.5, j + 0.5)`) and become homogeneous as `(x, y, 1)`. A [`Match`] is `(x1, x2)`: the
//!   same scene point in image 1 and image 2.
//! - Matrices are glam [`DMat3`](glam::DMat3) values, which store *columns*; the documentation
//!   writes `M[r][c]` for row `r`, column `c`. Decompositions use the one-sided Jacobi SVD of
//!   the private `linalg` module (see there why not nalgebra's).
//! - The fundamental matrix satisfies `x2^T F x1 = 0`; `F x1` is the epipolar line in image 2.
//!   Estimates are returned with unit Frobenius norm and their largest entry positive.
//! - Relative poses follow [`crate::camera::Pose`]: `X2 = R X1 + t`, with `|t| = 1` when they
//!   come from an essential matrix. `E = K2^T F K1`.
//! - Projective cameras are `(M, m4)` pairs for `[M | m4]`. The trifocal tensor uses Hartley &
//!   Zisserman's indices with `P1 = [I | 0]` (see [`trifocal`]); for calibrated cameras that is
//!   `x1 ~ K1 X1`, i.e. `A = K2 R K1^-1`, `a4 = K2 t`, and the projective depth of a pixel is
//!   `1 / Z1`.
//!
//! Every estimator validates its input and returns [`IbrError`](crate::error::IbrError):
//! `NonFinite` for NaN/inf, `Degenerate` for too few, collinear or coplanar data and coincident
//! cameras, `Invalid` for bad parameters.

pub mod epipolar;
pub mod essential;
pub mod focal;
pub mod fundamental;
mod linalg;
pub(crate) mod normalize;
pub mod trifocal;

pub use epipolar::{
    epipolar_line, epipolar_line_left, epipoles, fundamental_from_cameras,
    fundamental_from_relative_pose,
};
pub use essential::{decompose_essential, essential_from_fundamental, relative_pose, triangulate};
pub use focal::{FocalFit, bougnoux, kruppa_equal_focal, refine_focal};
pub use fundamental::{
    RansacFit, RansacOptions, fundamental_8point, fundamental_ransac, sampson_distance,
};
pub(crate) use normalize::{apply_normalization, hartley_normalization};
pub use trifocal::{Trifocal, Triplet, perpendicular_line, projective_depth};

/// A point match: pixel coordinates in image 1 and image 2.
pub type Match = (glam::DVec2, glam::DVec2);
