//! Focal length from the fundamental matrix, for cameras with square pixels, no skew and known
//! principal points: Bougnoux's closed form (one focal length per camera), Hartley's simplified
//! Kruppa equations (one focal length shared by both), and a refinement that minimises the
//! reprojection error of the matches (the paper's image-based metric).
//!
//! # Conditioning
//!
//! The focal lengths are not determined by `F` when the two optical axes are coplanar with the
//! baseline (they intersect or are parallel): rectified and near-parallel pairs, cameras verging
//! on one point at the height of both centres, pure forward motion. The principal point of each
//! image then lies on the epipolar line of the other's, and every focal length gives a valid
//! essential matrix. Close to such configurations the estimates are very sensitive to noise in
//! `F`: on the Leuven pair of OpenCV's samples (strong forward motion) Bougnoux's formula on a
//! good 8-point `F` gives about 680 and 400 px for a calibrated 651, the Kruppa form 639. The
//! closed forms reject the degenerate case itself ([`MIN_PRINCIPAL_OFFSET_PX`]) and impossible
//! results (`f^2 <= 0`), but cannot measure the noise; [`refine_focal`] sees the matches,
//! reports a standard deviation and returns an error when the reprojection error does not pin
//! the focal length down. That standard deviation covers matching noise only: on Leuven the
//! refinement settles at 620 +- 3 px, the rest of the gap to 651 being what a real lens
//! (distortion) and its calibration add. With synthetic matches at 0.5 px noise it is about 2 %
//! for a 45-degree field of view and 12-degree vergence, and agrees with the observed spread.

use glam::{DMat3, DVec2, DVec3};

use super::Match;
use super::epipolar::epipoles;
use super::essential::{essential_from_fundamental, relative_pose, triangulate_homogeneous};
use super::linalg::{frobenius, is_finite_mat, skew, svd3};
use crate::camera::Pose;
use crate::error::{IbrError, Result};

/// The closed forms fail when the principal point of either image is closer than this (pixels)
/// to the epipolar line of the other's: the optical axes are then coplanar with the baseline to
/// within the accuracy of any `F` estimated from real matches.
pub const MIN_PRINCIPAL_OFFSET_PX: f64 = 1.0;

/// [`refine_focal`] fails when its estimate of the focal length's standard deviation exceeds this
/// fraction of the focal length.
pub const MAX_RELATIVE_UNCERTAINTY: f64 = 0.05;

/// The smallest matching noise [`refine_focal`] assumes (pixels) when judging conditioning, so
/// that exact synthetic matches do not make a flat error curve look sharp.
const NOISE_FLOOR_PX: f64 = 0.1;

/// The calibration matrix of square pixels without skew.
fn k_matrix(focal: f64, p: DVec2) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(focal, 0.0, 0.0),
        DVec3::new(0.0, focal, 0.0),
        DVec3::new(p.x, p.y, 1.0),
    )
}

/// Checks the inputs and returns `G = K_L2^T F K_L1` with `K_L` the calibration of focal length
/// `L` (a nominal length of the size of the principal points' coordinates): in these coordinates
/// the principal points are at the origin, focal lengths are in units of `L`, and all quantities
/// are of order one. Fails for the degenerate configurations of the module documentation.
fn centred(f: &DMat3, p1: DVec2, p2: DVec2) -> Result<(DMat3, f64)> {
    if !is_finite_mat(f) || !p1.is_finite() || !p2.is_finite() {
        return Err(IbrError::NonFinite(
            "fundamental matrix or principal points".into(),
        ));
    }
    epipoles(f)?;
    let (h1, h2) = (p1.extend(1.0), p2.extend(1.0));
    let l2 = *f * h1;
    let l1 = f.transpose() * h2;
    let r = h2.dot(l2).abs();
    let d2 = r / l2.truncate().length();
    let d1 = r / l1.truncate().length();
    // NaN (a principal point at an epipole) is degenerate as well.
    if !(d1.min(d2) >= MIN_PRINCIPAL_OFFSET_PX) {
        return Err(IbrError::Degenerate(format!(
            "focal length cannot be recovered: the principal points lie {d1:.3} and {d2:.3} px \
             from each other's epipolar lines (optical axes coplanar with the baseline: parallel, \
             converging at one point, or forward motion)"
        )));
    }
    let l = p1.length().max(p2.length()).max(1.0);
    let g = essential_from_fundamental(f, &k_matrix(l, p1), &k_matrix(l, p2));
    let n = frobenius(&g);
    if !(n > 0.0 && n.is_finite()) {
        return Err(IbrError::Degenerate("fundamental matrix vanishes".into()));
    }
    Ok((g * (1.0 / n), l))
}

/// Bougnoux's closed form for the focal lengths `(f1, f2)` of both cameras from `F`
/// (`x2^T F x1 = 0`) and the principal points `p1`, `p2` (pixels):
/// `f1^2 = -(p2^T [e2]_x I~ F p1)(p1^T F^T p2) / (p2^T [e2]_x I~ F I~ F^T p2)` with
/// `I~ = diag(1, 1, 0)` and `e2` the epipole in image 2; `f2^2` likewise with `F^T` and `e1`.
///
/// Errors ([`IbrError::Degenerate`]): `F` of rank below 2, optical axes coplanar with the
/// baseline (see the module documentation), or an `f^2` that is not positive (noise, or
/// principal points inconsistent with `F`). The result can still be far off near degenerate
/// configurations; see [`refine_focal`].
pub fn bougnoux(f: &DMat3, p1: DVec2, p2: DVec2) -> Result<(f64, f64)> {
    let (g, l) = centred(f, p1, p2)?;
    let (e1, e2) = epipoles(&g)?;
    let i = DMat3::from_diagonal(DVec3::new(1.0, 1.0, 0.0));
    let p = DVec3::Z;
    let one = |g: &DMat3, e: DVec3| -> f64 {
        let num = p.dot(skew(e) * i * *g * p) * p.dot(g.transpose() * p);
        let den = p.dot(skew(e) * i * *g * i * g.transpose() * p);
        -num / den
    };
    let f1sq = one(&g, e2);
    let f2sq = one(&g.transpose(), e1);
    for (which, v) in [(1, f1sq), (2, f2sq)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(IbrError::Degenerate(format!(
                "Bougnoux: f{which}^2 = {:.6e} px^2 is not positive (noisy F, wrong principal \
                 points, or a near-degenerate configuration)",
                v * l * l
            )));
        }
    }
    Ok((l * f1sq.sqrt(), l * f2sq.sqrt()))
}

/// A polynomial in `x = f^2`, highest power first.
type Poly = [f64; 3];

/// `a^T diag(x, x, 1) b` as a linear polynomial `[0, coef, const]`.
fn quad_form(a: DVec3, b: DVec3) -> Poly {
    [0.0, a.x * b.x + a.y * b.y, a.z * b.z]
}

fn mul(p: Poly, q: Poly, s: f64) -> Poly {
    // Both linear: (p1 x + p2)(q1 x + q2).
    [
        s * p[1] * q[1],
        s * (p[1] * q[2] + p[2] * q[1]),
        s * p[2] * q[2],
    ]
}

fn sub(p: Poly, q: Poly) -> Poly {
    [p[0] - q[0], p[1] - q[1], p[2] - q[2]]
}

/// `p / (x - 1)` for a quadratic that vanishes at 1 (the remainder is dropped): a linear
/// polynomial.
fn deflate(p: Poly) -> Poly {
    [0.0, p[0], p[0] + p[1]]
}

fn eval(p: Poly, x: f64) -> f64 {
    (p[0] * x + p[1]) * x + p[2]
}

/// `|P(x)|` relative to the size of its terms.
fn relative_residual(p: Poly, x: f64) -> f64 {
    let scale = p[0].abs() * x * x + p[1].abs() * x + p[2].abs();
    if scale > 0.0 {
        eval(p, x).abs() / scale
    } else {
        0.0
    }
}

fn positive_roots(p: Poly, out: &mut Vec<f64>) {
    let [a, b, c] = p;
    let scale = a.abs().max(b.abs()).max(c.abs());
    if !(scale > 0.0) {
        return;
    }
    if a.abs() <= 1e-12 * scale {
        if b != 0.0 {
            out.push(-c / b);
        }
    } else {
        let disc = b * b - 4.0 * a * c;
        if disc >= 0.0 {
            // The numerically stable pair of roots.
            let q = -0.5 * (b + b.signum() * disc.sqrt());
            out.push(q / a);
            if q != 0.0 {
                out.push(c / q);
            }
        }
    }
    out.retain(|x| x.is_finite() && *x > 0.0);
}

/// The focal length shared by both cameras from Hartley's simplified Kruppa equations: with
/// `F = U diag(r, s, 0) V^T` in principal-point-centred coordinates and `w = diag(f^2, f^2, 1)`,
/// `u2^T w u2 / (r^2 v1^T w v1) = -u2^T w u1 / (r s v1^T w v2) = u1^T w u1 / (s^2 v2^T w v2)`.
/// Cross-multiplied, the three equalities are quadratics in `f^2`; two of them always vanish at
/// `f^2 = 1` (in the units used, where `w = I` makes both sides zero), which is divided out. The
/// positive root that satisfies all three best (relative residuals) is returned.
///
/// Errors ([`IbrError::Degenerate`]): `F` of rank below 2, a degenerate configuration (module
/// documentation), or no positive root.
pub fn kruppa_equal_focal(f: &DMat3, p1: DVec2, p2: DVec2) -> Result<f64> {
    let (g, l) = centred(f, p1, p2)?;
    let (u, sv, v) = svd3(&g).ok_or_else(|| IbrError::Degenerate("SVD of F failed".into()))?;
    let (r, s) = (sv.x, sv.y);
    let (u1, u2, v1, v2) = (u.x_axis, u.y_axis, v.x_axis, v.y_axis);
    let n1 = quad_form(u2, u2);
    let d1 = quad_form(v1, v1);
    let n2 = quad_form(u2, u1);
    let d2 = quad_form(v1, v2);
    let n3 = quad_form(u1, u1);
    let d3 = quad_form(v2, v2);
    // N1 / (r^2 D1) = -N2 / (r s D2) = N3 / (s^2 D3), cross-multiplied.
    let eq12 = sub(mul(n1, d2, r * s), mul(n2, d1, -r * r));
    let eq13 = sub(mul(n1, d3, s * s), mul(n3, d1, r * r));
    let eq23 = sub(mul(n2, d3, -s * s), mul(n3, d2, r * s));
    let eqs = [deflate(eq12), eq13, deflate(eq23)];
    let mut candidates = Vec::new();
    for e in eqs {
        positive_roots(e, &mut candidates);
    }
    let best = candidates
        .iter()
        .map(|&x| {
            (
                x,
                eqs.iter()
                    .map(|e| relative_residual(*e, x).powi(2))
                    .sum::<f64>(),
            )
        })
        .min_by(|a, b| a.1.total_cmp(&b.1));
    match best {
        Some((x, _)) => Ok(l * x.sqrt()),
        None => Err(IbrError::Degenerate(
            "Kruppa equations have no positive solution for f^2 (noisy F, wrong principal points, \
             or unequal focal lengths)"
                .into(),
        )),
    }
}

/// The result of [`refine_focal`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FocalFit {
    /// The focal length shared by both cameras, in pixels.
    pub focal: f64,
    /// RMS reprojection error over both images of the matches triangulated (linear DLT) with
    /// `pose` and `focal`, in pixels.
    pub reprojection_rms: f64,
    /// Estimated standard deviation of `focal` (pixels), from the curvature of the error profile
    /// and the residual noise (taken as at least 0.1 px, so that exact matches do not look
    /// infinitely precise).
    pub uncertainty: f64,
    /// The relative pose of camera 2 (`X2 = R X1 + t`, `|t| = 1`) at `focal`.
    pub pose: Pose,
}

/// `K2^-T [t]_x R K1^-1`.
fn f_of(pose: &Pose, k1inv: &DMat3, k2inv: &DMat3) -> DMat3 {
    k2inv.transpose() * skew(pose.translation) * pose.rotation * *k1inv
}

/// Signed Sampson residuals (pixels) of the matches for a pose.
fn sampson_residuals(pose: &Pose, k1inv: &DMat3, k2inv: &DMat3, m: &[Match], out: &mut [f64]) {
    let f = f_of(pose, k1inv, k2inv);
    let ft = f.transpose();
    for (r, (a, b)) in out.iter_mut().zip(m) {
        let (x1, x2) = (a.extend(1.0), b.extend(1.0));
        let fx1 = f * x1;
        let ftx2 = ft * x2;
        let g = fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y;
        *r = if g > 0.0 { x2.dot(fx1) / g.sqrt() } else { 0.0 };
    }
}

/// The pose moved by `d`: a rotation by the vector `d[0..3]` (radians) applied after `base`'s,
/// and the translation direction moved by `d[3] b1 + d[4] b2` in the plane orthogonal to it.
fn perturbed(base: &Pose, b1: DVec3, b2: DVec3, d: &[f64; 5]) -> Pose {
    let w = DVec3::new(d[0], d[1], d[2]);
    let rot = glam::DMat3::from_quat(glam::DQuat::from_scaled_axis(w));
    let t = (base.translation + d[3] * b1 + d[4] * b2).normalize_or(base.translation);
    Pose::new(rot * base.rotation, t)
}

/// Solves the 5x5 system `a x = b` by Gaussian elimination with partial pivoting.
fn solve5(mut a: [[f64; 5]; 5], mut b: [f64; 5]) -> Option<[f64; 5]> {
    for col in 0..5 {
        let piv = (col..5).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if !(a[piv][col].abs() > 1e-300) {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..5 {
            let k = a[row][col] / a[col][col];
            for c in col..5 {
                a[row][c] -= k * a[col][c];
            }
            b[row] -= k * b[col];
        }
    }
    let mut x = [0.0; 5];
    for row in (0..5).rev() {
        let s: f64 = (row + 1..5).map(|c| a[row][c] * x[c]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Levenberg–Marquardt on the five pose parameters, minimising the squared Sampson residuals
/// (the first-order reprojection error) for fixed calibrations. Returns the pose and the sum of
/// squares.
fn refine_pose(start: Pose, k1inv: &DMat3, k2inv: &DMat3, m: &[Match]) -> (Pose, f64) {
    let n = m.len();
    let mut pose = start;
    let mut r = vec![0.0; n];
    let mut rp = vec![0.0; n];
    let mut rm = vec![0.0; n];
    let mut jac = vec![[0.0; 5]; n];
    sampson_residuals(&pose, k1inv, k2inv, m, &mut r);
    let mut cost: f64 = r.iter().map(|v| v * v).sum();
    let mut lambda = 1e-3;
    for _ in 0..50 {
        let b1 = pose.translation.any_orthonormal_vector();
        let b2 = pose.translation.cross(b1);
        // Central differences: the residuals are smooth and cheap.
        let h = 1e-6;
        for p in 0..5 {
            let mut d = [0.0; 5];
            d[p] = h;
            sampson_residuals(&perturbed(&pose, b1, b2, &d), k1inv, k2inv, m, &mut rp);
            d[p] = -h;
            sampson_residuals(&perturbed(&pose, b1, b2, &d), k1inv, k2inv, m, &mut rm);
            for i in 0..n {
                jac[i][p] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
        let mut jtj = [[0.0; 5]; 5];
        let mut jtr = [0.0; 5];
        for (ji, ri) in jac.iter().zip(&r) {
            for a in 0..5 {
                jtr[a] += ji[a] * ri;
                for b in 0..5 {
                    jtj[a][b] += ji[a] * ji[b];
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for (k, row) in a.iter_mut().enumerate() {
                row[k] += lambda * jtj[k][k].max(1e-12);
            }
            let Some(step) = solve5(a, jtr.map(|v| -v)) else {
                lambda *= 10.0;
                continue;
            };
            let cand = perturbed(&pose, b1, b2, &step);
            sampson_residuals(&cand, k1inv, k2inv, m, &mut rp);
            let c: f64 = rp.iter().map(|v| v * v).sum();
            if c < cost {
                let gain = cost - c;
                pose = cand;
                std::mem::swap(&mut r, &mut rp);
                cost = c;
                lambda = (lambda * 0.1).max(1e-12);
                improved = gain > 1e-12 * cost.max(1e-300);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (pose, cost)
}

/// The error profile at one focal length: the pose from `E = K^T F K` (cheirality), refined by
/// minimising the Sampson error of the matches; returns the sum of squared Sampson residuals
/// and the pose.
fn profile(focal: f64, fmat: &DMat3, m: &[Match], p1: DVec2, p2: DVec2) -> Option<(f64, Pose)> {
    let k1 = k_matrix(focal, p1);
    let k2 = k_matrix(focal, p2);
    let e = essential_from_fundamental(fmat, &k1, &k2);
    let start = relative_pose(&e, &k1, &k2, m).ok()?;
    let (pose, cost) = refine_pose(start, &k1.inverse(), &k2.inverse(), m);
    cost.is_finite().then_some((cost, pose))
}

/// RMS reprojection error of the matches triangulated (DLT) with a pose and focal length.
fn reprojection_rms(focal: f64, pose: &Pose, m: &[Match], p1: DVec2, p2: DVec2) -> f64 {
    let k1 = k_matrix(focal, p1);
    let k2 = k_matrix(focal, p2);
    let c1 = (k1, DVec3::ZERO);
    let c2 = (k2 * pose.rotation, k2 * pose.translation);
    let mut sse = 0.0;
    let mut n = 0;
    for (a, b) in m {
        let Some(x) = triangulate_homogeneous(&c1, &c2, *a, *b) else {
            continue;
        };
        let h1 = c1.0 * x.truncate();
        let h2 = c2.0 * x.truncate() + c2.1 * x.w;
        if h1.z == 0.0 || h2.z == 0.0 {
            continue;
        }
        let r1 = DVec2::new(h1.x / h1.z, h1.y / h1.z) - *a;
        let r2 = DVec2::new(h2.x / h2.z, h2.y / h2.z) - *b;
        sse += r1.length_squared() + r2.length_squared();
        n += 1;
    }
    if n == 0 {
        f64::INFINITY
    } else {
        (sse / (2 * n) as f64).sqrt()
    }
}

/// Refines a focal length shared by both cameras by minimising the reprojection error of
/// `matches` (inliers of `fmat`) over the focal length, the paper's image-based metric. For a
/// candidate `f`, `E = K^T F K` gives the pose (cheirality test), which is then refined for that
/// `f` by Levenberg–Marquardt on the Sampson error of the matches (the first-order reprojection
/// error of optimally triangulated points), so the profile measures how well the *matches*, not
/// only `fmat`, fit a Euclidean pair with that focal length. A 41-sample scan of
/// `[f_init / 2, 2 f_init]` (log-spaced) brackets the minimum and golden-section search on
/// `log f` finishes it. At most 1000 matches (evenly strided) are used.
///
/// The focal length's standard deviation is estimated from the profile's curvature and the
/// residual noise; when it exceeds [`MAX_RELATIVE_UNCERTAINTY`] of the focal length, or the
/// minimum lies at the end of the range, the data do not determine the focal length and the
/// function fails with [`IbrError::Degenerate`] (near-parallel, rectified or forward-moving
/// pairs: module documentation). Bad input gives [`IbrError::Invalid`] or
/// [`IbrError::NonFinite`].
pub fn refine_focal(
    f_init: f64,
    fmat: &DMat3,
    matches: &[Match],
    p1: DVec2,
    p2: DVec2,
) -> Result<FocalFit> {
    if !(f_init.is_finite() && f_init > 0.0) {
        return Err(IbrError::Invalid(format!(
            "initial focal length {f_init} is not positive"
        )));
    }
    if !is_finite_mat(fmat) || !p1.is_finite() || !p2.is_finite() {
        return Err(IbrError::NonFinite(
            "fundamental matrix or principal points".into(),
        ));
    }
    if let Some(i) = matches
        .iter()
        .position(|(a, b)| !a.is_finite() || !b.is_finite())
    {
        return Err(IbrError::NonFinite(format!("match {i}")));
    }
    const PARAMS: usize = 6;
    if matches.len() < 2 * PARAMS {
        return Err(IbrError::Degenerate(format!(
            "focal refinement needs at least {} matches, got {}",
            2 * PARAMS,
            matches.len()
        )));
    }
    let stride = matches.len().div_ceil(1000);
    let used: Vec<Match> = matches.iter().step_by(stride).copied().collect();
    let cost = |log_f: f64| -> f64 {
        profile(log_f.exp(), fmat, &used, p1, p2).map_or(f64::INFINITY, |(c, _)| c)
    };
    const SAMPLES: usize = 41;
    let (lo, hi) = ((0.5 * f_init).ln(), (2.0 * f_init).ln());
    let grid: Vec<f64> = (0..SAMPLES)
        .map(|i| lo + (hi - lo) * i as f64 / (SAMPLES - 1) as f64)
        .collect();
    let values: Vec<f64> = grid.iter().map(|g| cost(*g)).collect();
    let (imin, vmin) = values
        .iter()
        .copied()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0, f64::INFINITY));
    if !vmin.is_finite() {
        return Err(IbrError::Degenerate(
            "no focal length in [f/2, 2f] gives a pose with matches in front of both cameras"
                .into(),
        ));
    }
    if imin == 0 || imin == SAMPLES - 1 {
        return Err(IbrError::Degenerate(format!(
            "reprojection error is smallest at the end of the search range [{:.1}, {:.1}] px: \
             the initial focal length {f_init:.1} is far off, or the pair does not determine it \
             (near-parallel, rectified or forward-moving cameras)",
            0.5 * f_init,
            2.0 * f_init
        )));
    }
    // Golden-section search on log f.
    let (mut a, mut b) = (grid[imin - 1], grid[imin + 1]);
    let inv_phi = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - inv_phi * (b - a);
    let mut d = a + inv_phi * (b - a);
    let (mut fc, mut fd) = (cost(c), cost(d));
    while b - a > 1e-8 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - inv_phi * (b - a);
            fc = cost(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + inv_phi * (b - a);
            fd = cost(d);
        }
    }
    let log_f = 0.5 * (a + b);
    let focal = log_f.exp();
    let (best, pose) = profile(focal, fmat, &used, p1, p2)
        .ok_or_else(|| IbrError::Degenerate("pose estimation failed at the optimum".into()))?;
    // Curvature of the profile in f from +-2 % steps.
    let h = 0.02;
    let up = cost(log_f + h) - best;
    let down = cost(log_f - h) - best;
    let curvature = (up + down) / (h * focal).powi(2);
    // Each match keeps one residual degree of freedom after triangulation; six parameters.
    let dof = (used.len() - PARAMS) as f64;
    let sigma2 = (best / dof).max(NOISE_FLOOR_PX * NOISE_FLOOR_PX);
    let uncertainty = if curvature > 0.0 {
        (2.0 * sigma2 / curvature).sqrt()
    } else {
        f64::INFINITY
    };
    if !(uncertainty <= MAX_RELATIVE_UNCERTAINTY * focal) {
        return Err(IbrError::Degenerate(format!(
            "focal length is ill-conditioned for this pair: best {focal:.1} px with standard \
             deviation {uncertainty:.1} px (the reprojection error hardly depends on it: \
             near-parallel, rectified or forward-moving cameras)"
        )));
    }
    let reprojection_rms = reprojection_rms(focal, &pose, &used, p1, p2);
    Ok(FocalFit {
        focal,
        reprojection_rms,
        uncertainty,
        pose,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kruppa_roots_and_deflation() {
        // (x - 1)(2 x - 6) = 2 x^2 - 8 x + 6 deflates to 2 x - 6.
        let p = [2.0, -8.0, 6.0];
        assert_eq!(deflate(p), [0.0, 2.0, -6.0]);
        let mut r = Vec::new();
        positive_roots(p, &mut r);
        r.sort_by(f64::total_cmp);
        assert!((r[0] - 1.0).abs() < 1e-15 && (r[1] - 3.0).abs() < 1e-15);
    }
}
