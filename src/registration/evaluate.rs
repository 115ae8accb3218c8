//! Measuring a registration against ground truth: disparity errors against a Middlebury map,
//! `F` against a reference `F`, pose against a reference pose, and the reference calibration
//! files bundled with the OpenCV samples (`assets/opencv/*.ron`).

use std::path::Path;

use glam::{DMat3, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use super::flow::FlowField;
use super::undistort::Distortion;
use crate::camera::{Intrinsics, Pose};
use crate::error::{IbrError, Result};
use crate::io::ScalarMap;

/// Disparity errors on the pixels with ground truth.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DisparityErrors {
    /// Pixels compared.
    pub pixels: usize,
    /// Mean absolute error, pixels.
    pub mean_abs: f64,
    /// Share of compared pixels off by more than 1 px.
    pub bad1: f64,
    /// Share off by more than 2 px.
    pub bad2: f64,
    /// Share of the ground-truth pixels compared (the rest were not valid matches).
    pub coverage: f64,
}

/// The horizontal disparity errors of a flow field (`d = -dx`, Middlebury's `x2 = x1 - d`)
/// against `truth`, on every pixel with ground truth (`only_valid = false`) or on those the
/// registration marked valid; `mask` (if any) restricts the pixels further.
pub fn disparity_errors(
    flow: &FlowField,
    truth: &ScalarMap,
    only_valid: bool,
    mask: Option<&[bool]>,
) -> Result<DisparityErrors> {
    if (truth.width as usize, truth.height as usize) != (flow.width, flow.height) {
        return Err(IbrError::SizeMismatch {
            what: "ground-truth disparity".into(),
            got_w: truth.width,
            got_h: truth.height,
            want_w: flow.width as u32,
            want_h: flow.height as u32,
        });
    }
    let (mut n, mut all, mut sum, mut b1, mut b2) = (0usize, 0usize, 0.0f64, 0usize, 0usize);
    for (i, d) in truth.values.iter().enumerate() {
        if !d.is_finite() || mask.is_some_and(|m| !m.get(i).copied().unwrap_or(false)) {
            continue;
        }
        all += 1;
        if only_valid && !flow.valid[i] {
            continue;
        }
        let e = (-flow.flow[i][0] - d).abs() as f64;
        n += 1;
        sum += e;
        b1 += (e > 1.0) as usize;
        b2 += (e > 2.0) as usize;
    }
    let share = |k: usize| k as f64 / n.max(1) as f64;
    Ok(DisparityErrors {
        pixels: n,
        mean_abs: sum / n.max(1) as f64,
        bad1: share(b1),
        bad2: share(b2),
        coverage: n as f64 / all.max(1) as f64,
    })
}

/// The pixels of the left image that the right image cannot see according to a left
/// disparity map: another pixel of the row lands on the same right pixel with a larger
/// disparity (nearer). Pixels without ground truth are `false`.
pub fn occluded_from_disparity(truth: &ScalarMap) -> Vec<bool> {
    let (w, h) = (truth.width as usize, truth.height as usize);
    let mut out = vec![false; w * h];
    for y in 0..h {
        let row = &truth.values[y * w..(y + 1) * w];
        // Sweep right to left keeping the smallest landing position seen: a pixel lands
        // behind a nearer one when a pixel to its right lands left of it or within half a
        // pixel (which needs a disparity larger by at least half a pixel: nearer).
        let mut min_land = f32::INFINITY;
        for x in (0..w).rev() {
            let d = row[x];
            if !d.is_finite() {
                continue;
            }
            let land = x as f32 - d;
            if land > min_land - 0.5 {
                out[y * w + x] = true;
            }
            min_land = min_land.min(land);
        }
    }
    out
}

/// Mean symmetric epipolar distance (pixels) of `f` on point pairs that satisfy `reference`
/// exactly: points of image 1 on a grid over `width x height`, their partners spread along the
/// reference epipolar line inside image 2 (Zhang's measure of the difference of two `F`s, in
/// one direction).
pub fn fundamental_distance(f: &DMat3, reference: &DMat3, width: u32, height: u32) -> f64 {
    let (w, h) = (width as f64, height as f64);
    let mut sum = 0.0;
    let mut n = 0usize;
    let line_dist = |l: DVec3, p: DVec2| {
        let d = (l.x * l.x + l.y * l.y).sqrt();
        (l.dot(p.extend(1.0))).abs() / d
    };
    for gy in 0..10 {
        for gx in 0..10 {
            let x1 = DVec2::new((gx as f64 + 0.5) * w / 10.0, (gy as f64 + 0.5) * h / 10.0);
            let l = *reference * x1.extend(1.0);
            // Points of the line inside image 2, by x (or by y for steep lines).
            for k in 0..5 {
                let t = (k as f64 + 0.5) / 5.0;
                let x2 = if l.y.abs() > l.x.abs() {
                    let x = t * w;
                    DVec2::new(x, -(l.x * x + l.z) / l.y)
                } else {
                    let y = t * h;
                    DVec2::new(-(l.y * y + l.z) / l.x, y)
                };
                if !(x2.x >= 0.0 && x2.x <= w && x2.y >= 0.0 && x2.y <= h) {
                    continue;
                }
                let e = 0.5
                    * (line_dist(*f * x1.extend(1.0), x2)
                        + line_dist(f.transpose() * x2.extend(1.0), x1));
                if e.is_finite() {
                    sum += e;
                    n += 1;
                }
            }
        }
    }
    if n == 0 {
        f64::INFINITY
    } else {
        sum / n as f64
    }
}

/// Angle of the rotation `a b^T` (how far apart two rotations are), degrees.
pub fn rotation_angle_deg(a: &DMat3, b: &DMat3) -> f64 {
    let r = *a * b.transpose();
    let c = ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) * 0.5).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Angle between two translation directions, degrees (scale ignored, sign kept).
pub fn translation_angle_deg(a: DVec3, b: DVec3) -> f64 {
    let c = (a.normalize_or_zero().dot(b.normalize_or_zero())).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// A reference calibration of a photo pair, as bundled in `assets/opencv/*.ron`: both cameras'
/// intrinsics (pixel-centre convention) and lens distortion, and where known the pose of
/// camera 2 relative to camera 1 (`X2 = R X1 + t`; `t` in any unit).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceCalibration {
    /// Where the numbers come from.
    pub source: String,
    /// Camera 1.
    pub intrinsics1: Intrinsics,
    /// Camera 1's lens distortion.
    #[serde(default)]
    pub distortion1: Distortion,
    /// Camera 2.
    pub intrinsics2: Intrinsics,
    /// Camera 2's lens distortion.
    #[serde(default)]
    pub distortion2: Distortion,
    /// Reference relative pose, if known.
    #[serde(default)]
    pub pose: Option<Pose>,
    /// Other reference poses worth comparing with (another calibration of the same rig),
    /// with a note each.
    #[serde(default)]
    pub other_poses: Vec<(String, Pose)>,
}

impl ReferenceCalibration {
    /// Reads a calibration RON file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| IbrError::io(path, e))?;
        let c: ReferenceCalibration =
            ron::from_str(&text).map_err(|e| IbrError::bad_file(path, e.to_string()))?;
        c.intrinsics1.validate()?;
        c.intrinsics2.validate()?;
        Ok(c)
    }

    /// The reference `F` (when the pose is known): `K2^-T [t]_x R K1^-1`.
    pub fn fundamental(&self) -> Option<DMat3> {
        let p = self.pose?;
        let t = p.translation;
        let tx = DMat3::from_cols(
            DVec3::new(0.0, t.z, -t.y),
            DVec3::new(-t.z, 0.0, t.x),
            DVec3::new(t.y, -t.x, 0.0),
        );
        Some(
            self.intrinsics2.inverse_matrix().transpose()
                * tx
                * p.rotation
                * self.intrinsics1.inverse_matrix(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occlusion_of_a_step() {
        // Background disparity 2, a foreground block of disparity 6 at x = 10..15: the 4
        // background pixels left of it land under the block in the right image.
        let w = 20;
        let mut v = vec![2.0f32; w];
        for x in 10..15 {
            v[x] = 6.0;
        }
        let m = ScalarMap::new(w as u32, 1, v).unwrap();
        let occ = occluded_from_disparity(&m);
        let got: Vec<usize> = (0..w).filter(|&x| occ[x]).collect();
        assert_eq!(got, vec![6, 7, 8, 9]);
        // A slanted surface (disparity growing by 0.3 px a pixel) hides nothing.
        let m = ScalarMap::new(20, 1, (0..20).map(|x| 2.0 + 0.3 * x as f32).collect()).unwrap();
        assert!(occluded_from_disparity(&m).iter().all(|o| !o));
    }

    #[test]
    fn identical_fundamentals_are_at_distance_zero_and_shifted_ones_are_not() {
        let f = DMat3::from_cols(
            DVec3::ZERO,
            DVec3::new(0.0, 0.0, 1.0),
            DVec3::new(0.0, -1.0, 0.0),
        );
        assert!(fundamental_distance(&f, &f, 100, 80) < 1e-9);
        // Lines y2 = y1 + 2 instead of y2 = y1: every distance is 2 px.
        let g = DMat3::from_cols(
            DVec3::ZERO,
            DVec3::new(0.0, 0.0, 1.0),
            DVec3::new(0.0, -1.0, 2.0),
        );
        assert!((fundamental_distance(&g, &f, 100, 80) - 2.0).abs() < 1e-9);
    }
}
