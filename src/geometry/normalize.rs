//! Hartley's isotropic normalisation, shared by the 8-point and the trifocal estimates.
//!
//! Linear estimators solve for a null vector of a matrix whose entries are products of pixel
//! coordinates (hundreds) and ones. Without conditioning the columns differ by five orders of
//! magnitude and the least singular vector is dominated by rounding; centring the points and
//! scaling their mean distance to the origin to `sqrt(2)` makes the problem well conditioned and
//! the result independent of the choice of image origin and scale.

use glam::{DMat3, DVec2, DVec3};

use crate::error::{IbrError, Result};

/// The similarity `T` (as a 3x3 homogeneous matrix) that moves the centroid of `points` to the
/// origin and scales their mean distance from it to `sqrt(2)`.
///
/// Fails with [`IbrError::NonFinite`] on NaN/inf coordinates and [`IbrError::Degenerate`] when
/// there are no points or all of them coincide.
pub fn hartley_normalization(points: &[DVec2]) -> Result<DMat3> {
    if points.is_empty() {
        return Err(IbrError::Degenerate(
            "normalisation of an empty point set".into(),
        ));
    }
    if let Some(i) = points.iter().position(|p| !p.is_finite()) {
        return Err(IbrError::NonFinite(format!(
            "point {i} ({}, {})",
            points[i].x, points[i].y
        )));
    }
    let n = points.len() as f64;
    let centroid = points.iter().copied().sum::<DVec2>() / n;
    let mean_dist = points.iter().map(|p| (*p - centroid).length()).sum::<f64>() / n;
    // Relative to the coordinates' magnitude, so that identical points far from the origin are
    // still recognised as identical.
    let magnitude = centroid.length().max(1.0);
    if mean_dist <= 1e-12 * magnitude {
        return Err(IbrError::Degenerate(format!(
            "all {} points coincide at ({}, {})",
            points.len(),
            centroid.x,
            centroid.y
        )));
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Ok(DMat3::from_cols(
        DVec3::new(s, 0.0, 0.0),
        DVec3::new(0.0, s, 0.0),
        DVec3::new(-s * centroid.x, -s * centroid.y, 1.0),
    ))
}

/// Applies a normalising similarity (or any affine map with last row `(0, 0, 1)`) to a point.
#[inline]
pub fn apply_normalization(t: &DMat3, p: DVec2) -> DVec2 {
    let h = *t * p.extend(1.0);
    DVec2::new(h.x, h.y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalised_points_are_centred_at_mean_distance_sqrt2() {
        let pts = [
            DVec2::new(100.0, 50.0),
            DVec2::new(300.0, 80.0),
            DVec2::new(250.0, 400.0),
            DVec2::new(10.0, 200.0),
        ];
        let t = hartley_normalization(&pts).unwrap();
        let q: Vec<DVec2> = pts.iter().map(|p| apply_normalization(&t, *p)).collect();
        let c = q.iter().copied().sum::<DVec2>() / 4.0;
        let d = q.iter().map(|p| p.length()).sum::<f64>() / 4.0;
        assert!(c.length() < 1e-12);
        assert!((d - std::f64::consts::SQRT_2).abs() < 1e-12);
    }

    #[test]
    fn coincident_or_bad_points_are_rejected() {
        let same = [DVec2::new(1e4, 3.0); 5];
        assert!(matches!(
            hartley_normalization(&same),
            Err(IbrError::Degenerate(_))
        ));
        assert!(matches!(
            hartley_normalization(&[]),
            Err(IbrError::Degenerate(_))
        ));
        let nan = [DVec2::new(1.0, 2.0), DVec2::new(f64::NAN, 0.0)];
        assert!(matches!(
            hartley_normalization(&nan),
            Err(IbrError::NonFinite(_))
        ));
    }
}
