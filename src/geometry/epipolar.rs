//! Epipoles, epipolar lines, and the fundamental matrix of two known cameras.

use glam::{DMat3, DVec2, DVec3};

use super::fundamental::normalize_f;
use super::linalg::{is_finite_mat, skew, svd3};
use crate::camera::{Camera, Pose};
use crate::error::{IbrError, Result};

/// The epipoles of `F` (`x2^T F x1 = 0`): `e1` in image 1 (`F e1 = 0`, the image of camera 2's
/// centre) and `e2` in image 2 (`F^T e2 = 0`). Both are homogeneous unit vectors with a
/// non-negative last coordinate; a last coordinate of 0 is an epipole at infinity (camera motion
/// parallel to the image plane).
///
/// For an `F` of full rank (noisy, not rank-enforced) these are the least singular vectors.
/// Fails with [`IbrError::NonFinite`] or, if `F` has rank below 2, [`IbrError::Degenerate`].
pub fn epipoles(f: &DMat3) -> Result<(DVec3, DVec3)> {
    if !is_finite_mat(f) {
        return Err(IbrError::NonFinite("fundamental matrix".into()));
    }
    let (u, s, v) =
        svd3(f).ok_or_else(|| IbrError::Degenerate("SVD of F did not converge".into()))?;
    if !(s.y > 1e-12 * s.x) {
        return Err(IbrError::Degenerate(format!(
            "F has rank below 2 (singular values {}, {}, {})",
            s.x, s.y, s.z
        )));
    }
    let canon = |e: DVec3| if e.z < 0.0 { -e } else { e };
    Ok((canon(v.z_axis), canon(u.z_axis)))
}

/// Scales a line so that its normal `(a, b)` has unit length (when it has one), making
/// `l . (x, y, 1)` a signed distance in pixels.
fn unit_line(l: DVec3) -> DVec3 {
    let n = (l.x * l.x + l.y * l.y).sqrt();
    if n > 0.0 && n.is_finite() { l / n } else { l }
}

/// The epipolar line in image 2 of the point `x1` of image 1, `F x1`, scaled so that
/// `l . (x2, y2, 1)` is the signed distance of `x2` from it in pixels. It is the zero vector when
/// `x1` is the epipole.
pub fn epipolar_line(f: &DMat3, x1: DVec2) -> DVec3 {
    unit_line(*f * x1.extend(1.0))
}

/// The epipolar line in image 1 of the point `x2` of image 2, `F^T x2`, scaled like
/// [`epipolar_line`].
pub fn epipolar_line_left(f: &DMat3, x2: DVec2) -> DVec3 {
    unit_line(f.transpose() * x2.extend(1.0))
}

/// The fundamental matrix of two calibrated cameras, `F = K2^-T [t]_x R K1^-1` with `(R, t)` the
/// pose of camera 2 relative to camera 1 (unit Frobenius norm, largest entry positive).
///
/// Fails on invalid cameras and with [`IbrError::Degenerate`] when the centres coincide (zero
/// baseline: image 2 is then a homography of image 1 and no epipolar geometry exists).
pub fn fundamental_from_cameras(c1: &Camera, c2: &Camera) -> Result<DMat3> {
    c1.validate()?;
    c2.validate()?;
    let (a, b) = (c1.center(), c2.center());
    let scale = a.length().max(b.length()).max(1.0);
    if (a - b).length() <= 1e-12 * scale {
        return Err(IbrError::Degenerate(format!(
            "coincident camera centres at ({}, {}, {}): no epipolar geometry",
            a.x, a.y, a.z
        )));
    }
    fundamental_from_relative_pose(
        &c1.intrinsics.matrix(),
        &c2.intrinsics.matrix(),
        &c1.relative_pose(c2),
    )
}

/// The fundamental matrix `K2^-T [t]_x R K1^-1` for calibration matrices `k1`, `k2` and the pose
/// `(R, t)` of camera 2 relative to camera 1 (`X2 = R X1 + t`).
///
/// Fails with [`IbrError::Degenerate`] for `t = 0` or singular calibration matrices and
/// [`IbrError::NonFinite`] for NaN/inf input.
pub fn fundamental_from_relative_pose(k1: &DMat3, k2: &DMat3, pose: &Pose) -> Result<DMat3> {
    if !is_finite_mat(k1)
        || !is_finite_mat(k2)
        || !is_finite_mat(&pose.rotation)
        || !pose.translation.is_finite()
    {
        return Err(IbrError::NonFinite(
            "cameras of a fundamental matrix".into(),
        ));
    }
    if pose.translation.length() == 0.0 {
        return Err(IbrError::Degenerate(
            "zero baseline: no epipolar geometry".into(),
        ));
    }
    let (d1, d2) = (k1.determinant(), k2.determinant());
    if d1 == 0.0 || d2 == 0.0 {
        return Err(IbrError::Degenerate("singular calibration matrix".into()));
    }
    let e = skew(pose.translation) * pose.rotation;
    let f = k2.inverse().transpose() * e * k1.inverse();
    normalize_f(f).ok_or_else(|| IbrError::Degenerate("fundamental matrix vanishes".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, rotation};

    fn pair() -> (Camera, Camera) {
        let k = Intrinsics::new(500.0, DVec2::new(320.0, 240.0));
        let c1 = Camera::new(k, Pose::IDENTITY);
        let c2 = Camera::new(
            k,
            Pose::new(rotation(DVec3::Y, -0.2), DVec3::new(-1.0, 0.1, 0.3)),
        );
        (c1, c2)
    }

    #[test]
    fn epipoles_are_the_projected_centres_and_lie_on_all_lines() {
        let (c1, c2) = pair();
        let f = fundamental_from_cameras(&c1, &c2).unwrap();
        let (e1, e2) = epipoles(&f).unwrap();
        let want1 = c1.project_homogeneous(c2.center()).normalize();
        let want2 = c2.project_homogeneous(c1.center()).normalize();
        assert!(e1.cross(want1).length() < 1e-12, "{e1} vs {want1}");
        assert!(e2.cross(want2).length() < 1e-12, "{e2} vs {want2}");
        let x = DVec3::new(0.3, -0.4, 5.0);
        let (p1, p2) = (c1.project(x).unwrap(), c2.project(x).unwrap());
        let l2 = epipolar_line(&f, p1);
        let l1 = epipolar_line_left(&f, p2);
        assert!(l2.dot(p2.extend(1.0)).abs() < 1e-9 && l2.dot(e2).abs() < 1e-12);
        assert!(l1.dot(p1.extend(1.0)).abs() < 1e-9 && l1.dot(e1).abs() < 1e-12);
    }

    #[test]
    fn epipolar_line_measures_pixels() {
        let (c1, c2) = pair();
        let f = fundamental_from_cameras(&c1, &c2).unwrap();
        let x = DVec3::new(0.3, -0.4, 5.0);
        let (p1, p2) = (c1.project(x).unwrap(), c2.project(x).unwrap());
        let l2 = epipolar_line(&f, p1);
        let normal = DVec2::new(l2.x, l2.y);
        assert!((normal.length() - 1.0).abs() < 1e-12);
        let off = p2 + 3.0 * normal;
        assert!((l2.dot(off.extend(1.0)) - 3.0).abs() < 1e-9);
    }

    #[test]
    fn coincident_centres_and_rank_one_are_degenerate() {
        let (c1, _) = pair();
        let c2 = Camera::new(
            c1.intrinsics,
            Pose::new(rotation(DVec3::Y, 0.3), DVec3::ZERO),
        );
        assert!(matches!(
            fundamental_from_cameras(&c1, &c2),
            Err(IbrError::Degenerate(_))
        ));
        let rank1 = DMat3::from_cols(DVec3::X, DVec3::X, DVec3::X);
        assert!(matches!(epipoles(&rank1), Err(IbrError::Degenerate(_))));
        let mut nan = DMat3::IDENTITY;
        nan.x_axis.x = f64::NAN;
        assert!(matches!(epipoles(&nan), Err(IbrError::NonFinite(_))));
    }
}
