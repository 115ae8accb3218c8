//! The fundamental matrix from point matches: Hartley's normalized 8-point algorithm, the Sampson
//! distance, and a RANSAC wrapper for matches with outliers.

use glam::{DMat3, DVec2, DVec3};

use super::Match;
use super::linalg::{frobenius, from_rows, null_vector, svd3};
use super::normalize::{apply_normalization, hartley_normalization};
use crate::error::{IbrError, Result};

/// Below this ratio of the 8th to the 1st singular value of the (normalised) design matrix the
/// matches leave a null space of two or more dimensions: collinear points, a plane seen by both
/// cameras, repeated matches. Noise-free general matches sit many orders of magnitude above it.
const NULL_SPACE_TOL: f64 = 1e-9;

/// Estimates `F` with `x2^T F x1 = 0` from at least eight matches by Hartley's normalized
/// 8-point algorithm: each image's points are centred and scaled to mean distance `sqrt(2)`, the
/// least singular vector of the rows `kron(x2, x1)` gives `F'`, its smallest singular value is
/// zeroed (rank 2) and `F = T2^T F' T1`. The result has unit Frobenius norm, its largest entry
/// positive.
///
/// Errors: [`IbrError::NonFinite`] for NaN/inf coordinates; [`IbrError::Degenerate`] for fewer
/// than eight matches, or matches that do not determine `F` (collinear or coincident points, a
/// single plane, too many repeats), detected from the design matrix's singular values.
pub fn fundamental_8point(matches: &[Match]) -> Result<DMat3> {
    if matches.len() < 8 {
        return Err(IbrError::Degenerate(format!(
            "the 8-point algorithm needs at least 8 matches, got {}",
            matches.len()
        )));
    }
    check_finite(matches)?;
    let x1: Vec<DVec2> = matches.iter().map(|m| m.0).collect();
    let x2: Vec<DVec2> = matches.iter().map(|m| m.1).collect();
    let t1 = hartley_normalization(&x1)?;
    let t2 = hartley_normalization(&x2)?;
    let (f, s) = eight_point_normalized(matches, &t1, &t2).ok_or_else(|| {
        IbrError::Degenerate(format!("8-point SVD failed on {} matches", matches.len()))
    })?;
    if s[7] <= NULL_SPACE_TOL * s[0] {
        let dim = s.iter().filter(|v| **v <= NULL_SPACE_TOL * s[0]).count();
        return Err(IbrError::Degenerate(format!(
            "{} matches do not determine F (a {dim}-dimensional solution space: collinear, \
             coplanar or repeated points)",
            matches.len()
        )));
    }
    finish(f, &t1, &t2)
        .ok_or_else(|| IbrError::Degenerate(format!("{} matches give a rank-1 F", matches.len())))
}

/// Fails with [`IbrError::NonFinite`] naming the first bad match.
fn check_finite(matches: &[Match]) -> Result<()> {
    match matches
        .iter()
        .position(|(a, b)| !a.is_finite() || !b.is_finite())
    {
        Some(i) => Err(IbrError::NonFinite(format!(
            "match {i}: ({}, {}) -> ({}, {})",
            matches[i].0.x, matches[i].0.y, matches[i].1.x, matches[i].1.y
        ))),
        None => Ok(()),
    }
}

/// The least singular vector of the normalised design matrix as `F'` (rows of the vector are
/// rows of F') with the design matrix's singular values.
fn eight_point_normalized(matches: &[Match], t1: &DMat3, t2: &DMat3) -> Option<(DMat3, Vec<f64>)> {
    let mut a = Vec::with_capacity(matches.len() * 9);
    for (p1, p2) in matches {
        let p = apply_normalization(t1, *p1).extend(1.0);
        let q = apply_normalization(t2, *p2).extend(1.0);
        // x2^T F x1 = sum_rc x2_r F_rc x1_c.
        for r in 0..3 {
            for c in 0..3 {
                a.push(q[r] * p[c]);
            }
        }
    }
    let (x, s) = null_vector(&a, 9)?;
    let f = from_rows([[x[0], x[1], x[2]], [x[3], x[4], x[5]], [x[6], x[7], x[8]]]);
    Some((f, s))
}

/// Rank-2 enforcement, denormalisation and the scale/sign convention.
fn finish(f_norm: DMat3, t1: &DMat3, t2: &DMat3) -> Option<DMat3> {
    let (u, s, v) = svd3(&f_norm)?;
    if s.y <= 1e-12 * s.x {
        return None;
    }
    let f2 = u * DMat3::from_diagonal(DVec3::new(s.x, s.y, 0.0)) * v.transpose();
    normalize_f(t2.transpose() * f2 * *t1)
}

/// Unit Frobenius norm, the entry of largest magnitude positive.
pub(crate) fn normalize_f(f: DMat3) -> Option<DMat3> {
    let n = frobenius(&f);
    if !n.is_finite() || n == 0.0 {
        return None;
    }
    let arr = f.to_cols_array();
    let big = arr
        .iter()
        .copied()
        .fold(0.0f64, |b, v| if v.abs() > b.abs() { v } else { b });
    Some(f * (big.signum() / n))
}

/// The Sampson distance of a match to `F`, in pixels: the first-order approximation of the
/// distance (in the 4-D space of both points) to the nearest exact match,
/// `|x2^T F x1| / sqrt((F x1)_1^2 + (F x1)_2^2 + (F^T x2)_1^2 + (F^T x2)_2^2)`.
/// Returns infinity where the gradient vanishes (both points at the epipoles) and the residual
/// does not.
pub fn sampson_distance(f: &DMat3, m: &Match) -> f64 {
    let x1 = m.0.extend(1.0);
    let x2 = m.1.extend(1.0);
    let fx1 = *f * x1;
    let ftx2 = f.transpose() * x2;
    let e = x2.dot(fx1);
    let g = fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y;
    if g > 0.0 {
        e.abs() / g.sqrt()
    } else if e == 0.0 {
        0.0
    } else {
        f64::INFINITY
    }
}

/// Parameters of [`fundamental_ransac`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacOptions {
    /// A match is an inlier when its Sampson distance is at most this, in pixels.
    pub threshold_px: f64,
    /// Probability of drawing at least one all-inlier sample; sets the adaptive iteration count.
    pub confidence: f64,
    /// Upper bound on the number of samples.
    pub max_iterations: usize,
    /// Seed of the sampler: the same seed and matches give the same result.
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions {
            threshold_px: 1.0,
            confidence: 0.999,
            max_iterations: 2000,
            seed: 0,
        }
    }
}

/// The result of [`fundamental_ransac`].
#[derive(Clone, Debug, PartialEq)]
pub struct RansacFit {
    /// The fundamental matrix refitted on the inliers (unit Frobenius norm).
    pub f: DMat3,
    /// Per match: is it an inlier of `f`.
    pub inliers: Vec<bool>,
    /// The number of inliers.
    pub inlier_count: usize,
}

/// SplitMix64: tiny, fast and good enough to draw samples; written here so that results do not
/// depend on another crate's stream.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`), by Lemire's multiply-shift (the bias is below 2^-32 for any
    /// realistic `n`).
    fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }
}

/// Number of samples needed to draw an all-inlier sample of `k` with probability `confidence`
/// when a fraction `w` of the matches are inliers.
fn needed_iterations(w: f64, k: i32, confidence: f64, cap: usize) -> usize {
    let good = w.powi(k);
    if good >= 1.0 {
        return 1;
    }
    if good <= 0.0 {
        return cap;
    }
    let n = (1.0 - confidence).ln() / (1.0 - good).ln();
    if n.is_finite() {
        (n.ceil() as usize).clamp(1, cap)
    } else {
        cap
    }
}

/// Inlier mask, count and summed truncated squared error (MSAC score, lower is better) of `f`.
fn score(f: &DMat3, matches: &[Match], threshold: f64, mask: &mut [bool]) -> (usize, f64) {
    let t2 = threshold * threshold;
    let mut count = 0;
    let mut cost = 0.0;
    for (m, inl) in matches.iter().zip(mask.iter_mut()) {
        let d = sampson_distance(f, m);
        *inl = d <= threshold;
        if *inl {
            count += 1;
            cost += d * d;
        } else {
            cost += t2;
        }
    }
    (count, cost)
}

/// Robust `F` from matches with outliers: RANSAC over minimal 8-point samples drawn by a seeded
/// generator, inliers by Sampson distance, an iteration count that adapts to the inlier ratio
/// found so far (capped by `max_iterations`), then the normalised 8-point on all inliers,
/// repeated while the inlier set grows.
///
/// Errors: bad options ([`IbrError::Invalid`]), NaN/inf ([`IbrError::NonFinite`]), fewer than 8
/// matches or no sample with 8 inliers ([`IbrError::Degenerate`]).
pub fn fundamental_ransac(matches: &[Match], options: &RansacOptions) -> Result<RansacFit> {
    let o = options;
    if !(o.threshold_px.is_finite() && o.threshold_px > 0.0) {
        return Err(IbrError::Invalid(format!(
            "RANSAC threshold must be positive, got {}",
            o.threshold_px
        )));
    }
    if !(o.confidence > 0.0 && o.confidence < 1.0) {
        return Err(IbrError::Invalid(format!(
            "RANSAC confidence must be in (0, 1), got {}",
            o.confidence
        )));
    }
    if o.max_iterations == 0 {
        return Err(IbrError::Invalid(
            "RANSAC needs at least one iteration".into(),
        ));
    }
    if matches.len() < 8 {
        return Err(IbrError::Degenerate(format!(
            "RANSAC for F needs at least 8 matches, got {}",
            matches.len()
        )));
    }
    check_finite(matches)?;
    let n = matches.len();
    let mut rng = SplitMix64(o.seed ^ 0x6A09_E667_F3BC_C908);
    let mut best: Option<(DMat3, usize, f64)> = None;
    let mut mask = vec![false; n];
    let mut needed = o.max_iterations;
    let mut sample = [0usize; 8];
    let mut picked = [(DVec2::ZERO, DVec2::ZERO); 8];
    let mut it = 0;
    while it < needed.min(o.max_iterations) {
        it += 1;
        // Eight distinct indices.
        let mut k = 0;
        while k < 8 {
            let i = rng.below(n);
            if !sample[..k].contains(&i) {
                sample[k] = i;
                k += 1;
            }
        }
        for (p, &i) in picked.iter_mut().zip(&sample) {
            *p = matches[i];
        }
        let Ok(f) = fundamental_8point(&picked) else {
            continue;
        };
        let (count, cost) = score(&f, matches, o.threshold_px, &mut mask);
        let better = match &best {
            None => true,
            Some((_, bc, bcost)) => count > *bc || (count == *bc && cost < *bcost),
        };
        if better {
            best = Some((f, count, cost));
            needed = needed_iterations(count as f64 / n as f64, 8, o.confidence, o.max_iterations);
        }
    }
    let Some((mut f, mut count, mut cost)) = best else {
        return Err(IbrError::Degenerate(format!(
            "RANSAC: no non-degenerate 8-match sample among {n} matches"
        )));
    };
    if count < 8 {
        return Err(IbrError::Degenerate(format!(
            "RANSAC: at most {count} of {n} matches agree on any F (threshold {} px)",
            o.threshold_px
        )));
    }
    // Refit on the inliers while that improves the consensus.
    score(&f, matches, o.threshold_px, &mut mask);
    for _ in 0..5 {
        let inl: Vec<Match> = matches
            .iter()
            .zip(&mask)
            .filter(|(_, k)| **k)
            .map(|(m, _)| *m)
            .collect();
        let Ok(refit) = fundamental_8point(&inl) else {
            break;
        };
        let mut new_mask = vec![false; n];
        let (c, cst) = score(&refit, matches, o.threshold_px, &mut new_mask);
        if c > count || (c == count && cst < cost) {
            let same = new_mask == mask;
            f = refit;
            count = c;
            cost = cst;
            mask = new_mask;
            if same {
                break;
            }
        } else {
            break;
        }
    }
    score(&f, matches, o.threshold_px, &mut mask);
    Ok(RansacFit {
        f,
        inliers: mask,
        inlier_count: count,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iteration_count_follows_the_inlier_ratio() {
        assert_eq!(needed_iterations(1.0, 8, 0.99, 100), 1);
        assert_eq!(needed_iterations(0.0, 8, 0.99, 100), 100);
        // 0.5^8 = 1/256: about 1177 samples for 99%.
        assert_eq!(needed_iterations(0.5, 8, 0.99, 5000), 1177);
    }

    #[test]
    fn sampler_covers_the_range_evenly() {
        let mut r = SplitMix64(1);
        let mut hist = [0usize; 7];
        for _ in 0..70_000 {
            hist[r.below(7)] += 1;
        }
        assert!(hist.iter().all(|h| (9_500..10_500).contains(h)), "{hist:?}");
    }

    #[test]
    fn sampson_distance_of_a_pure_horizontal_shift() {
        // Rectified pair: F = [e1]_x, epipolar lines are rows. A match off by 2 px vertically
        // has Sampson distance 2 / sqrt(2) (the error is shared by both points).
        let f = from_rows([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]);
        let m = (DVec2::new(10.0, 5.0), DVec2::new(3.0, 7.0));
        assert!((sampson_distance(&f, &m) - 2f64.sqrt()).abs() < 1e-12);
    }
}
