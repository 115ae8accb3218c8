//! From dense matches to the pair's geometry: samples of confident matches, a robust `F`
//! (RANSAC around the normalized 8-point algorithm), the checks that refuse geometry the matches
//! do not determine (no parallax, a single homography, too few or inconsistent matches), the
//! focal length (Kruppa start, reprojection-error refinement, or a clear "not recoverable"), the
//! relative pose and the `<1, 2, 2>` trilinear tensor.

use glam::{DMat3, DVec2, DVec3};
use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

use super::flow::FlowField;
use crate::camera::{Intrinsics, Pose};
use crate::error::{IbrError, Result};
use crate::geometry::{
    Match, RansacOptions, Trifocal, apply_normalization, bougnoux, epipoles,
    essential_from_fundamental, fundamental_8point, fundamental_ransac, hartley_normalization,
    kruppa_equal_focal, refine_focal, relative_pose, sampson_distance,
};

/// Parameters of the geometry recovered from the matches.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeometrySettings {
    /// Matches are sampled on a grid with this step, pixels.
    pub sample_stride: usize,
    /// Only matches at least this confident are sampled (0..1).
    pub sample_confidence: f32,
    /// At most this many samples (the grid is thinned evenly beyond).
    pub max_samples: usize,
    /// RANSAC inlier threshold (Sampson distance), pixels.
    pub ransac_threshold_px: f64,
    /// RANSAC samples at most.
    pub ransac_iterations: usize,
    /// Seed of the RANSAC sampler.
    pub seed: u64,
    /// Fewer reliable samples than this is an error.
    pub min_matches: usize,
    /// A share of RANSAC inliers below this is an error (the flow does not fit one rigid
    /// motion).
    pub min_inlier_ratio: f64,
    /// Largest split-half disagreement ([`PairGeometry::split_half_px`]) accepted, pixels.
    pub max_split_half_px: f64,
    /// When this share of the inliers also fits a single homography within the RANSAC
    /// threshold, `F` is not determined (a plane, a pure rotation, identical images): an error.
    pub homography_ratio: f64,
    /// Known calibration of both cameras; `None` recovers the focal length (principal points at
    /// the image centres, square pixels, no skew).
    pub intrinsics: Option<[Intrinsics; 2]>,
    /// Horizontal field of view (degrees) assumed when the focal length can be neither
    /// recovered nor was given; the result says so.
    pub fallback_fov_deg: f64,
    /// Run the pass constrained to the epipolar lines once `F` is known.
    pub epipolar_pass: bool,
    /// How many of the finest pyramid levels the constrained pass runs on.
    pub epipolar_levels: usize,
    /// Discrete search of the constrained pass at full resolution: each control point tries the
    /// line positions its neighbours within this many control points take (0: no search).
    pub search_radius: usize,
}

impl Default for GeometrySettings {
    fn default() -> Self {
        GeometrySettings {
            sample_stride: 4,
            sample_confidence: 0.3,
            max_samples: 6000,
            ransac_threshold_px: 1.0,
            ransac_iterations: 2000,
            seed: 0,
            min_matches: 100,
            min_inlier_ratio: 0.9,
            max_split_half_px: 0.25,
            homography_ratio: 0.95,
            intrinsics: None,
            fallback_fov_deg: 50.0,
            epipolar_pass: true,
            epipolar_levels: 3,
            search_radius: 6,
        }
    }
}

impl GeometrySettings {
    /// Fails with [`IbrError::Invalid`] naming the first parameter out of range.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: f64| {
            Err(IbrError::Invalid(format!(
                "registration geometry setting {what} = {v} is out of range"
            )))
        };
        if self.sample_stride == 0 {
            return bad("sample_stride", 0.0);
        }
        if !(0.0..=1.0).contains(&self.sample_confidence) {
            return bad("sample_confidence", self.sample_confidence as f64);
        }
        if self.max_samples < 8 {
            return bad("max_samples", self.max_samples as f64);
        }
        if !(self.ransac_threshold_px.is_finite() && self.ransac_threshold_px > 0.0) {
            return bad("ransac_threshold_px", self.ransac_threshold_px);
        }
        if self.ransac_iterations == 0 {
            return bad("ransac_iterations", 0.0);
        }
        if self.min_matches < 16 {
            return bad("min_matches", self.min_matches as f64);
        }
        if !(self.max_split_half_px > 0.0) {
            return bad("max_split_half_px", self.max_split_half_px);
        }
        if !(0.0..=1.0).contains(&self.min_inlier_ratio) {
            return bad("min_inlier_ratio", self.min_inlier_ratio);
        }
        if !(self.homography_ratio > 0.0 && self.homography_ratio <= 1.0) {
            return bad("homography_ratio", self.homography_ratio);
        }
        if !(self.fallback_fov_deg > 1.0 && self.fallback_fov_deg < 179.0) {
            return bad("fallback_fov_deg", self.fallback_fov_deg);
        }
        if let Some(k) = &self.intrinsics {
            k[0].validate()?;
            k[1].validate()?;
        }
        Ok(())
    }
}

/// How the focal length was obtained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum FocalEstimate {
    /// Given by the caller ([`GeometrySettings::intrinsics`]).
    Known {
        /// Focal length of camera 1, pixels.
        focal: f64,
    },
    /// Recovered from the matches: Kruppa's equal-focal solution (or Bougnoux's) refined by
    /// minimising the reprojection error.
    Recovered {
        /// Focal length shared by both cameras, pixels.
        focal: f64,
        /// Its estimated standard deviation, pixels.
        uncertainty: f64,
        /// RMS reprojection error of the matches at that focal length, pixels.
        reprojection_rms: f64,
        /// The closed-form start (Kruppa, else Bougnoux's geometric mean), if one existed.
        closed_form: Option<f64>,
    },
    /// The matches do not determine the focal length (rectified or near-parallel cameras, pure
    /// forward motion...); `assumed` (from [`GeometrySettings::fallback_fov_deg`]) is used for
    /// the cameras, so depths are right only up to an unknown projective distortion along the
    /// optical axis, and views are right for motions along the baseline.
    NotRecoverable {
        /// Why.
        reason: String,
        /// The focal length used instead, pixels.
        assumed: f64,
    },
}

impl FocalEstimate {
    /// The focal length the cameras use (recovered, known or assumed).
    pub fn used(&self) -> f64 {
        match self {
            FocalEstimate::Known { focal } | FocalEstimate::Recovered { focal, .. } => *focal,
            FocalEstimate::NotRecoverable { assumed, .. } => *assumed,
        }
    }

    /// The recovered focal length, if it was recovered.
    pub fn recovered(&self) -> Option<f64> {
        match self {
            FocalEstimate::Recovered { focal, .. } => Some(*focal),
            _ => None,
        }
    }
}

/// The epipolar geometry of the pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairGeometry {
    /// `x2^T F x1 = 0` as RANSAC + 8-point estimate it from the free-motion samples (unit
    /// Frobenius norm).
    pub fundamental: DMat3,
    /// The `F` of the recovered cameras, `K2^-T [t]_x R K1^-1`: the nearest `F` that a
    /// Euclidean pair with these calibrations has. The epipolar pass uses it, so the matches
    /// agree with the cameras exactly.
    pub camera_fundamental: DMat3,
    /// Samples `F` was estimated from.
    pub samples: usize,
    /// Of those, RANSAC inliers.
    pub inliers: usize,
    /// RMS Sampson distance of the inliers, pixels.
    pub sampson_rms: f64,
    /// Share of the inliers one homography explains (1 would be degenerate).
    pub homography_share: f64,
    /// Split-half stability: `F` refitted on each half of the inliers (alternate samples), the
    /// RMS distance, at the inliers, between the epipolar lines the two halves give, pixels.
    /// Noise alone keeps it near the match noise divided by the square root of the sample
    /// count; matches that do not pin one `F` down make it large.
    pub split_half_px: f64,
    /// What the sparse stage found, when it ran and found a geometry (its matches then seeded
    /// the dense registration).
    #[serde(default)]
    pub sparse: Option<super::sparse::SparseStats>,
    /// Where `F` came from.
    #[serde(default)]
    pub fundamental_source: FundamentalSource,
    /// Epipole in image 1 (homogeneous, unit length).
    pub epipole1: DVec3,
    /// Epipole in image 2.
    pub epipole2: DVec3,
    /// The focal length.
    pub focal: FocalEstimate,
    /// Camera 1's calibration as used.
    pub intrinsics1: Intrinsics,
    /// Camera 2's calibration as used.
    pub intrinsics2: Intrinsics,
    /// Camera 2 relative to camera 1 (`X2 = R X1 + t`, `|t| = 1`: the baseline is the unit).
    pub pose: Pose,
}

impl PairGeometry {
    /// `P2 = [A | a4]` with `P1 = K1 [I | 0]`: `A = K2 R K1^-1`, `a4 = K2 t`.
    pub fn projection(&self) -> (DMat3, DVec3) {
        let k2 = self.intrinsics2.matrix();
        (
            k2 * self.pose.rotation * self.intrinsics1.inverse_matrix(),
            k2 * self.pose.translation,
        )
    }

    /// The `<1, 2, 2>` seed tensor of the pair (the paper's trilinear tensor, updated for
    /// novel views by [`Trifocal::avidan_shashua`]).
    pub fn tensor(&self) -> Trifocal {
        let (a, a4) = self.projection();
        Trifocal::seed(a, a4)
    }
}

/// Confident matches of `flow` on a grid, in pixel-centre coordinates.
pub(crate) fn sample_matches(flow: &FlowField, s: &GeometrySettings) -> Vec<Match> {
    let mut out = Vec::new();
    let (w, h) = (flow.width, flow.height);
    let mut stride = s.sample_stride.max(1);
    loop {
        out.clear();
        for y in (stride / 2..h).step_by(stride) {
            for x in (stride / 2..w).step_by(stride) {
                let i = y * w + x;
                if flow.valid[i] && flow.confidence[i] >= s.sample_confidence {
                    let p = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
                    let u = flow.flow[i];
                    out.push((p, p + DVec2::new(u[0] as f64, u[1] as f64)));
                }
            }
        }
        if out.len() <= s.max_samples {
            return out;
        }
        stride += 1;
    }
}

/// Least-squares homography `x2 ~ H x1` (normalized DLT), or `None` if degenerate.
fn homography(m: &[Match]) -> Option<DMat3> {
    if m.len() < 4 {
        return None;
    }
    let x1: Vec<DVec2> = m.iter().map(|p| p.0).collect();
    let x2: Vec<DVec2> = m.iter().map(|p| p.1).collect();
    let t1 = hartley_normalization(&x1).ok()?;
    let t2 = hartley_normalization(&x2).ok()?;
    let mut ata = DMatrix::<f64>::zeros(9, 9);
    for (a, b) in m {
        let p = apply_normalization(&t1, *a);
        let q = apply_normalization(&t2, *b);
        let rows = [
            [-p.x, -p.y, -1.0, 0.0, 0.0, 0.0, q.x * p.x, q.x * p.y, q.x],
            [0.0, 0.0, 0.0, -p.x, -p.y, -1.0, q.y * p.x, q.y * p.y, q.y],
        ];
        for r in rows {
            for i in 0..9 {
                for j in 0..9 {
                    ata[(i, j)] += r[i] * r[j];
                }
            }
        }
    }
    let eig = SymmetricEigen::new(ata);
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(k);
    let hn = DMat3::from_cols(
        DVec3::new(v[0], v[3], v[6]),
        DVec3::new(v[1], v[4], v[7]),
        DVec3::new(v[2], v[5], v[8]),
    );
    let h = t2.inverse() * hn * t1;
    h.is_finite().then_some(h)
}

/// Share of the matches that `h` maps within `tol` pixels of their partner.
fn homography_share(h: &DMat3, m: &[Match], tol: f64) -> f64 {
    let ok = m
        .iter()
        .filter(|(a, b)| {
            let p = *h * a.extend(1.0);
            p.z.abs() > 1e-12 && (DVec2::new(p.x / p.z, p.y / p.z) - *b).length() <= tol
        })
        .count();
    ok as f64 / m.len().max(1) as f64
}

/// The split-half disagreement of the matches' `F` (see [`PairGeometry::split_half_px`]);
/// infinity when either half does not determine an `F`.
fn split_half(inliers: &[Match]) -> f64 {
    let a: Vec<Match> = inliers.iter().step_by(2).copied().collect();
    let b: Vec<Match> = inliers.iter().skip(1).step_by(2).copied().collect();
    let (Ok(fa), Ok(fb)) = (fundamental_8point(&a), fundamental_8point(&b)) else {
        return f64::INFINITY;
    };
    let mut sum = 0.0;
    for (x1, x2) in inliers {
        // The point of F_b's line nearest x2, and its distance to F_a's line.
        let lb = fb * x1.extend(1.0);
        let la = fa * x1.extend(1.0);
        let nb = (lb.x * lb.x + lb.y * lb.y).sqrt();
        let na = (la.x * la.x + la.y * la.y).sqrt();
        if !(nb > 0.0 && na > 0.0) {
            return f64::INFINITY;
        }
        let p = *x2 - DVec2::new(lb.x, lb.y) * (lb.dot(x2.extend(1.0)) / (nb * nb));
        let d = la.dot(p.extend(1.0)) / na;
        sum += d * d;
    }
    (sum / inliers.len().max(1) as f64).sqrt()
}

/// The fundamental matrix from dense matches, with the checks that refuse undetermined
/// geometry. Returns `F`, the inlier matches and the statistics.
pub(crate) fn fundamental_from_flow(
    flow: &FlowField,
    s: &GeometrySettings,
) -> Result<(DMat3, Vec<Match>, [f64; 5])> {
    checked_fundamental(&sample_matches(flow, s), s)
}

/// Where the pair's `F` came from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum FundamentalSource {
    /// The dense flow's samples (RANSAC on them), confirmed by the sparse matches where the
    /// sparse stage ran.
    #[default]
    Dense,
    /// The dense flow's samples disagreed with the sparse stage's `F` (or failed its checks):
    /// `F` was fitted to the sparse inliers together with the flow samples that lie on the
    /// sparse `F`'s epipolar lines.
    SparseGuided,
}

/// The pair's `F` from the dense flow and, when the sparse stage found one, its matches: the
/// dense estimate when it passes [`fundamental_from_flow`]'s checks and the sparse inliers
/// agree with it (median Sampson distance within the RANSAC threshold); otherwise `F` fitted to
/// the sparse inliers plus the flow samples within the threshold of the sparse `F` (flow that
/// slid along the epipolar lines, as on a repetitive pattern, still lies on them and helps), with
/// the same checks. Errors as [`fundamental_from_flow`] (the dense error when both fail).
pub(crate) fn fundamental_from_flow_and_sparse(
    flow: &FlowField,
    sparse: Option<&super::sparse::SparseMatches>,
    s: &GeometrySettings,
) -> Result<(DMat3, Vec<Match>, [f64; 5], FundamentalSource)> {
    let dense = fundamental_from_flow(flow, s);
    let Some(sp) = sparse else {
        return dense.map(|(f, i, st)| (f, i, st, FundamentalSource::Dense));
    };
    if let Ok((f, _, _)) = &dense {
        let mut d: Vec<f64> = sp.inliers.iter().map(|m| sampson_distance(f, m)).collect();
        d.sort_by(f64::total_cmp);
        if d.get(d.len() / 2)
            .is_some_and(|m| *m <= s.ransac_threshold_px)
        {
            return dense.map(|(f, i, st)| (f, i, st, FundamentalSource::Dense));
        }
    }
    let mut gated: Vec<Match> = sample_matches(flow, s)
        .into_iter()
        .filter(|m| sampson_distance(&sp.fundamental, m) <= s.ransac_threshold_px)
        .collect();
    gated.extend_from_slice(&sp.inliers);
    match checked_fundamental(&gated, s) {
        Ok((f, i, st)) => Ok((f, i, st, FundamentalSource::SparseGuided)),
        Err(e) => match dense {
            Ok(_) => Err(e),
            Err(d) => Err(d),
        },
    }
}

/// RANSAC `F` of matches with the checks that refuse undetermined geometry.
fn checked_fundamental(
    matches: &[Match],
    s: &GeometrySettings,
) -> Result<(DMat3, Vec<Match>, [f64; 5])> {
    if matches.len() < s.min_matches {
        return Err(IbrError::Degenerate(format!(
            "only {} reliable matches were found (at least {} needed): the images are \
             textureless, do not overlap, or differ too much",
            matches.len(),
            s.min_matches
        )));
    }
    // Parallax: with (nearly) no motion anywhere the pair has no baseline to speak of.
    let mut mags: Vec<f64> = matches.iter().map(|(a, b)| (*b - *a).length()).collect();
    mags.sort_by(f64::total_cmp);
    let p95 = mags[(mags.len() * 95 / 100).min(mags.len() - 1)];
    if p95 < 0.5 {
        return Err(IbrError::Degenerate(format!(
            "the images barely differ (95% of the matches move less than {p95:.2} px): \
             identical images or no camera motion, so there is no epipolar geometry"
        )));
    }
    let fit = fundamental_ransac(
        matches,
        &RansacOptions {
            threshold_px: s.ransac_threshold_px,
            confidence: 0.999,
            max_iterations: s.ransac_iterations,
            seed: s.seed,
        },
    )?;
    let ratio = fit.inlier_count as f64 / matches.len() as f64;
    if ratio < s.min_inlier_ratio {
        return Err(IbrError::Degenerate(format!(
            "only {} of {} matches ({:.0}%) agree on one epipolar geometry (at least {:.0}% \
             needed): the registration is unreliable or the scene is not rigid",
            fit.inlier_count,
            matches.len(),
            100.0 * ratio,
            100.0 * s.min_inlier_ratio
        )));
    }
    let inliers: Vec<Match> = matches
        .iter()
        .zip(&fit.inliers)
        .filter(|(_, k)| **k)
        .map(|(m, _)| *m)
        .collect();
    let share = homography(&inliers)
        .map(|h| homography_share(&h, &inliers, s.ransac_threshold_px))
        .unwrap_or(0.0);
    if share >= s.homography_ratio {
        return Err(IbrError::Degenerate(format!(
            "{:.0}% of the matches fit a single homography: the scene is a plane or the camera \
             only rotated, so the epipolar geometry is not determined",
            100.0 * share
        )));
    }
    let split = split_half(&inliers);
    if !(split <= s.max_split_half_px) {
        return Err(IbrError::Degenerate(format!(
            "the epipolar geometry is not stable: F fitted on two halves of the {} inlier \
             matches disagrees by {split:.2} px RMS (at most {:.2} px accepted); the \
             registration is unreliable (repetitive or weak texture, large occlusions) or \
             the matches nearly fit a degenerate configuration",
            inliers.len(),
            s.max_split_half_px
        )));
    }
    let rms = (inliers
        .iter()
        .map(|m| sampson_distance(&fit.f, m).powi(2))
        .sum::<f64>()
        / inliers.len().max(1) as f64)
        .sqrt();
    Ok((
        fit.f,
        inliers,
        [
            matches.len() as f64,
            fit.inlier_count as f64,
            rms,
            share,
            split,
        ],
    ))
}

/// Sampson residuals (pixels) of matches under the cameras `k1`, `k2` and `pose`.
fn pose_residuals(pose: &Pose, k1inv: &DMat3, k2inv: &DMat3, m: &[Match], out: &mut [f64]) {
    let t = pose.translation;
    let tx = DMat3::from_cols(
        DVec3::new(0.0, t.z, -t.y),
        DVec3::new(-t.z, 0.0, t.x),
        DVec3::new(t.y, -t.x, 0.0),
    );
    let f = k2inv.transpose() * tx * pose.rotation * *k1inv;
    let ft = f.transpose();
    for (r, (a, b)) in out.iter_mut().zip(m) {
        let (x1, x2) = (a.extend(1.0), b.extend(1.0));
        let (l2, l1) = (f * x1, ft * x2);
        let g = l2.x * l2.x + l2.y * l2.y + l1.x * l1.x + l1.y * l1.y;
        *r = if g > 0.0 { x2.dot(l2) / g.sqrt() } else { 0.0 };
    }
}

/// The pose moved by a rotation vector `d[0..3]` and a tangent step `d[3..5]` of the unit
/// translation.
fn moved(base: &Pose, b1: DVec3, b2: DVec3, d: &[f64; 5]) -> Pose {
    let rot = DMat3::from_quat(glam::DQuat::from_scaled_axis(DVec3::new(d[0], d[1], d[2])));
    let t = (base.translation + d[3] * b1 + d[4] * b2).normalize_or(base.translation);
    Pose::new(rot * base.rotation, t)
}

/// Levenberg–Marquardt on the pose for fixed calibrations, minimising the squared Sampson
/// error of the matches (at most 1500, evenly strided): the Euclidean pair closest to the
/// matches, whose own `F` then agrees with them.
fn refine_pose(start: Pose, k1: &Intrinsics, k2: &Intrinsics, matches: &[Match]) -> Pose {
    let stride = matches.len().div_ceil(1500).max(1);
    let m: Vec<Match> = matches.iter().step_by(stride).copied().collect();
    let (k1inv, k2inv) = (k1.inverse_matrix(), k2.inverse_matrix());
    let n = m.len();
    let (mut r, mut rp, mut rm) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut pose = start;
    pose_residuals(&pose, &k1inv, &k2inv, &m, &mut r);
    let mut cost: f64 = r.iter().map(|v| v * v).sum();
    let mut lambda = 1e-3;
    let mut jac = vec![[0.0f64; 5]; n];
    for _ in 0..30 {
        let b1 = pose.translation.any_orthonormal_vector();
        let b2 = pose.translation.cross(b1);
        let h = 1e-6;
        for p in 0..5 {
            let mut d = [0.0; 5];
            d[p] = h;
            pose_residuals(&moved(&pose, b1, b2, &d), &k1inv, &k2inv, &m, &mut rp);
            d[p] = -h;
            pose_residuals(&moved(&pose, b1, b2, &d), &k1inv, &k2inv, &m, &mut rm);
            for i in 0..n {
                jac[i][p] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
        let mut jtj = nalgebra::SMatrix::<f64, 5, 5>::zeros();
        let mut jtr = nalgebra::SVector::<f64, 5>::zeros();
        for (j, ri) in jac.iter().zip(&r) {
            for a in 0..5 {
                jtr[a] += j[a] * ri;
                for b in 0..5 {
                    jtj[(a, b)] += j[a] * j[b];
                }
            }
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj;
            for k in 0..5 {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let d = [step[0], step[1], step[2], step[3], step[4]];
            let cand = moved(&pose, b1, b2, &d);
            pose_residuals(&cand, &k1inv, &k2inv, &m, &mut rp);
            let c: f64 = rp.iter().map(|v| v * v).sum();
            if c < cost {
                improved = cost - c > 1e-10 * cost;
                pose = cand;
                cost = c;
                std::mem::swap(&mut r, &mut rp);
                lambda = (lambda * 0.1).max(1e-12);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    pose
}

/// The registration reports the focal length as [`FocalEstimate::NotRecoverable`] when either
/// principal point lies closer than this fraction of the image diagonal to the epipolar line of
/// the other's. At that
/// line the configuration is degenerate (the optical axes are coplanar with the baseline: the
/// module docs of [`crate::geometry::focal`]); the principal points are assumed at the image
/// centres, and a real one is commonly a few percent of the diagonal off, so closer than that
/// the data cannot tell the pair from a degenerate one. (The chessboard pairs of OpenCV's stereo
/// sample sit at 7 to 11 px of an 800 px diagonal, where the closed forms give 16 to 1760 px
/// for a 535 px lens; Leuven at 85 and 284 px of 938.)
pub const PRINCIPAL_MARGIN: f64 = 0.02;

/// Distances (pixels) of each principal point from the epipolar line of the other's.
fn principal_offsets(f: &DMat3, p1: DVec2, p2: DVec2) -> (f64, f64) {
    let (h1, h2) = (p1.extend(1.0), p2.extend(1.0));
    let (l2, l1) = (*f * h1, f.transpose() * h2);
    let r = h2.dot(l2).abs();
    (r / l1.truncate().length(), r / l2.truncate().length())
}

/// Kruppa's equal-focal closed form, else the geometric mean of Bougnoux's pair.
fn closed_form_focal(f: &DMat3, p1: DVec2, p2: DVec2) -> Option<f64> {
    kruppa_equal_focal(f, p1, p2)
        .ok()
        .or_else(|| bougnoux(f, p1, p2).ok().map(|(a, b)| (a * b).sqrt()))
        .filter(|v| v.is_finite() && *v > 0.0)
}

/// The focal length, calibrations and pose for `F` and its inlier matches.
pub(crate) fn calibrate(
    f: &DMat3,
    inliers: &[Match],
    size1: (u32, u32),
    size2: (u32, u32),
    s: &GeometrySettings,
) -> Result<(FocalEstimate, Intrinsics, Intrinsics, Pose)> {
    let centre = |(w, h): (u32, u32)| DVec2::new(w as f64 * 0.5, h as f64 * 0.5);
    if let Some([k1, k2]) = s.intrinsics {
        let e = essential_from_fundamental(f, &k1.matrix(), &k2.matrix());
        let pose = relative_pose(&e, &k1.matrix(), &k2.matrix(), inliers)?;
        let pose = refine_pose(pose, &k1, &k2, inliers);
        return Ok((FocalEstimate::Known { focal: k1.focal }, k1, k2, pose));
    }
    let (p1, p2) = (centre(size1), centre(size2));
    let closed = closed_form_focal(f, p1, p2);
    let diag = ((size1.0 as f64).powi(2) + (size1.1 as f64).powi(2)).sqrt();
    // A start far outside any real lens (a tenth to ten times the diagonal) is noise.
    let start = closed.filter(|v| *v > 0.1 * diag && *v < 10.0 * diag);
    let margin = PRINCIPAL_MARGIN * diag;
    let (o1, o2) = principal_offsets(f, p1, p2);
    let refined = if o1.min(o2) < margin {
        Err(IbrError::Degenerate(format!(
            "the principal points lie {o1:.1} and {o2:.1} px from each other's epipolar lines, \
             less than the {margin:.0} px by which a real principal point may miss the image \
             centre where it is assumed: the optical axes are nearly coplanar with the baseline \
             (a near-parallel or weakly verging rig), so the pair does not determine the focal \
             length"
        )))
    } else {
        refine_focal(start.unwrap_or(diag), f, inliers, p1, p2)
    };
    let (focal, pose) = match refined {
        Ok(fit) => (
            FocalEstimate::Recovered {
                focal: fit.focal,
                uncertainty: fit.uncertainty,
                reprojection_rms: fit.reprojection_rms,
                closed_form: closed,
            },
            fit.pose,
        ),
        Err(e) => {
            let assumed =
                Intrinsics::from_fov(s.fallback_fov_deg.to_radians(), size1.0, size1.1).focal;
            let mut reason = match e {
                IbrError::Degenerate(m) => m,
                other => other.to_string(),
            };
            if let Ok((e1, e2)) = epipoles(f)
                && e1.z.abs() < 1e-3 * e1.truncate().length()
                && e2.z.abs() < 1e-3 * e2.truncate().length()
            {
                reason = format!(
                    "both epipoles are at infinity: the cameras are rectified or parallel, \
                     which leaves the focal length free ({reason})"
                );
            }
            let (ka, kb) = (Intrinsics::new(assumed, p1), Intrinsics::new(assumed, p2));
            let e = essential_from_fundamental(f, &ka.matrix(), &kb.matrix());
            let pose = relative_pose(&e, &ka.matrix(), &kb.matrix(), inliers)?;
            let pose = refine_pose(pose, &ka, &kb, inliers);
            (FocalEstimate::NotRecoverable { reason, assumed }, pose)
        }
    };
    let fl = focal.used();
    Ok((
        focal,
        Intrinsics::new(fl, p1),
        Intrinsics::new(fl, p2),
        pose,
    ))
}
