//! The essential matrix, its four decompositions into a relative pose, the cheirality test that
//! picks one, and linear triangulation.

use glam::{DMat3, DVec2, DVec3, DVec4};

use super::Match;
use super::linalg::{is_finite_mat, svd, svd3};
use crate::camera::Pose;
use crate::error::{IbrError, Result};

/// The essential matrix `E = K2^T F K1` of calibration matrices `k1`, `k2` (unnormalised: its
/// scale is that of `F`). It is a true essential matrix (two equal singular values, one zero)
/// only when the calibration is right.
pub fn essential_from_fundamental(f: &DMat3, k1: &DMat3, k2: &DMat3) -> DMat3 {
    k2.transpose() * *f * *k1
}

/// The four relative poses `(R, t)` (`X2 = R X1 + t`, `|t| = 1`) compatible with the essential
/// matrix `e`: with `e = U diag(s1, s2, 0) V^T` (`U`, `V` proper rotations) and
/// `W` the rotation by +90 degrees about z, `R` is `U W V^T` or `U W^T V^T` and `t = +-u3`, in the
/// order `(UWV^T, u3), (UWV^T, -u3), (UW^TV^T, u3), (UW^TV^T, -u3)`.
///
/// `e` need not have equal singular values: this is the decomposition of the nearest essential
/// matrix. A non-finite `e` gives non-finite translations (which [`Pose::validate`] rejects).
pub fn decompose_essential(e: &DMat3) -> [Pose; 4] {
    let Some((mut u, _, mut v)) = svd3(e) else {
        let bad = Pose::new(DMat3::IDENTITY, DVec3::splat(f64::NAN));
        return [bad; 4];
    };
    // E is defined up to sign, so flipping U or V keeps a decomposition of +-E.
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v.determinant() < 0.0 {
        v = -v;
    }
    let w = DMat3::from_cols(DVec3::Y, -DVec3::X, DVec3::Z);
    let r1 = u * w * v.transpose();
    let r2 = u * w.transpose() * v.transpose();
    let t = u.z_axis;
    [
        Pose::new(r1, t),
        Pose::new(r1, -t),
        Pose::new(r2, t),
        Pose::new(r2, -t),
    ]
}

/// Homogeneous linear (DLT) triangulation of `x1 ~ P1 X`, `x2 ~ P2 X` with each camera given as
/// its left 3x3 block and last column. Each equation row is scaled to unit length so pixel
/// coordinates do not swamp the last column. `None` for non-finite input or coincident rays.
pub(crate) fn triangulate_homogeneous(
    p1: &(DMat3, DVec3),
    p2: &(DMat3, DVec3),
    x1: DVec2,
    x2: DVec2,
) -> Option<DVec4> {
    let row = |p: &(DMat3, DVec3), r: usize| -> DVec4 {
        let m = p.0.transpose();
        m.col(r).extend(p.1[r])
    };
    // Column-major 4x4.
    let mut a = [0.0; 16];
    let mut put = |i: usize, v: DVec4| {
        let n = v.length();
        let v = if n > 0.0 { v / n } else { v };
        for c in 0..4 {
            a[c * 4 + i] = v[c];
        }
    };
    put(0, row(p1, 2) * x1.x - row(p1, 0));
    put(1, row(p1, 2) * x1.y - row(p1, 1));
    put(2, row(p2, 2) * x2.x - row(p2, 0));
    put(3, row(p2, 2) * x2.y - row(p2, 1));
    let d = svd(a.to_vec(), 4, 4)?;
    // Two (near) zero singular values: the rays coincide and any point on them fits.
    if d.s[2] <= 1e-12 * d.s[0] {
        return None;
    }
    let v = d.v_col(3);
    let x = DVec4::new(v[0], v[1], v[2], v[3]);
    x.is_finite().then_some(x)
}

/// The world point seen at `x1` by `p1 = (M1, p1_4)` and at `x2` by `p2`, by linear (DLT)
/// triangulation. Returns `None` for non-finite input, for points at infinity (parallel rays)
/// and where the rays coincide (the match lies on the baseline, or the cameras are the same).
pub fn triangulate(p1: (DMat3, DVec3), p2: (DMat3, DVec3), x1: DVec2, x2: DVec2) -> Option<DVec3> {
    let x = triangulate_homogeneous(&p1, &p2, x1, x2)?;
    let xyz = x.truncate();
    if x.w.abs() <= 1e-12 * xyz.length() || x.w == 0.0 {
        return None;
    }
    Some(xyz / x.w)
}

/// Depths `(Z1, Z2)` of a homogeneous point in camera 1 (`[I|0]`) and camera 2 (`pose`), with
/// the sign of a finite point (positive in front).
fn depths(x: DVec4, pose: &Pose) -> (f64, f64) {
    let xyz = x.truncate();
    let in2 = pose.rotation * xyz + pose.translation * x.w;
    // Multiply by w rather than divide so that points near infinity keep a meaningful sign.
    (xyz.z * x.w, in2.z * x.w)
}

/// Counts the matches that triangulate in front of both cameras for a relative pose.
pub(crate) fn cheirality_count(pose: &Pose, k1: &DMat3, k2: &DMat3, matches: &[Match]) -> usize {
    let p1 = (*k1, DVec3::ZERO);
    let p2 = (*k2 * pose.rotation, *k2 * pose.translation);
    matches
        .iter()
        .filter(|(a, b)| {
            triangulate_homogeneous(&p1, &p2, *a, *b).is_some_and(|x| {
                let (z1, z2) = depths(x, pose);
                z1 > 0.0 && z2 > 0.0
            })
        })
        .count()
}

/// The relative pose `(R, t)` (`X2 = R X1 + t`, `|t| = 1`) of camera 2 from the essential matrix
/// `e` and calibration matrices `k1`, `k2`: of the four decompositions, the one that puts the
/// most matches in front of both cameras. Pass inliers: every match votes.
///
/// Errors: [`IbrError::NonFinite`] for NaN/inf input; [`IbrError::Degenerate`] when `e` has rank
/// below 2, there are no matches, or no decomposition puts any match in front of both cameras.
pub fn relative_pose(e: &DMat3, k1: &DMat3, k2: &DMat3, matches: &[Match]) -> Result<Pose> {
    if !is_finite_mat(e) || !is_finite_mat(k1) || !is_finite_mat(k2) {
        return Err(IbrError::NonFinite(
            "essential or calibration matrix".into(),
        ));
    }
    if let Some(i) = matches
        .iter()
        .position(|(a, b)| !a.is_finite() || !b.is_finite())
    {
        return Err(IbrError::NonFinite(format!("match {i}")));
    }
    if matches.is_empty() {
        return Err(IbrError::Degenerate(
            "relative pose needs at least one match".into(),
        ));
    }
    let (_, s, _) = svd3(e).ok_or_else(|| IbrError::Degenerate("SVD of E failed".into()))?;
    if !(s.y > 1e-12 * s.x) {
        return Err(IbrError::Degenerate(format!(
            "essential matrix has rank below 2 (singular values {}, {}, {})",
            s.x, s.y, s.z
        )));
    }
    let mut best: Option<(Pose, usize)> = None;
    for pose in decompose_essential(e) {
        let n = cheirality_count(&pose, k1, k2, matches);
        if best.as_ref().is_none_or(|(_, b)| n > *b) {
            best = Some((pose, n));
        }
    }
    match best {
        Some((pose, n)) if n > 0 => Ok(pose),
        _ => Err(IbrError::Degenerate(format!(
            "none of the {} matches lies in front of both cameras for any pose of E",
            matches.len()
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::rotation;
    use crate::geometry::linalg::{frobenius, skew};

    #[test]
    fn decomposition_contains_the_true_pose() {
        let r = rotation(DVec3::new(0.1, 1.0, 0.2), 0.3);
        let t = DVec3::new(0.6, -0.2, 0.3).normalize();
        let e = skew(t) * r * 3.0;
        let found = decompose_essential(&e)
            .iter()
            .any(|p| frobenius(&(p.rotation - r)) < 1e-12 && (p.translation - t).length() < 1e-12);
        assert!(found);
        for p in decompose_essential(&e) {
            assert!(p.validate().is_ok());
            assert!((p.translation.length() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn triangulation_recovers_the_point_and_rejects_infinity() {
        let k = DMat3::from_cols(
            DVec3::new(400.0, 0.0, 0.0),
            DVec3::new(0.0, 400.0, 0.0),
            DVec3::new(200.0, 150.0, 1.0),
        );
        let pose = Pose::new(rotation(DVec3::Y, -0.1), DVec3::new(-0.5, 0.0, 0.05));
        let p1 = (k, DVec3::ZERO);
        let p2 = (k * pose.rotation, k * pose.translation);
        let x = DVec3::new(0.4, -0.3, 7.0);
        let proj = |p: &(DMat3, DVec3)| {
            let h = p.0 * x + p.1;
            DVec2::new(h.x / h.z, h.y / h.z)
        };
        let got = triangulate(p1, p2, proj(&p1), proj(&p2)).unwrap();
        assert!((got - x).length() < 1e-9, "{got}");
        // A pure sideways translation and the same pixel in both: parallel rays.
        let side = (k, k * DVec3::new(-1.0, 0.0, 0.0));
        assert!(triangulate(p1, side, DVec2::new(50.0, 60.0), DVec2::new(50.0, 60.0)).is_none());
    }
}
