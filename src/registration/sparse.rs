//! The sparse stage before the dense registration: corners, matches between them, and a robust
//! `F` from those matches.
//!
//! Coarse-to-fine flow finds motions a coarse level can see; a repetitive pattern (a
//! chessboard) or a large disparity over weak texture defeats it, because the coarse levels
//! blur the pattern away and the fine levels then lock onto the wrong period. Distinct corners
//! matched over the whole image have no such limit. So, before the dense pass:
//!
//! 1. *Corners* (Shi–Tomasi): local maxima of the smaller eigenvalue of the Gaussian-weighted
//!    structure tensor, spread over the image (a minimum distance between kept corners), each
//!    refined to sub-pixel accuracy by Förstner's operator (the point closest, in the
//!    least-squares sense, to all gradient lines of its neighbourhood; to a tenth of a pixel on
//!    the X junctions of a chessboard).
//! 2. *Matches*: a zero-mean, unit-norm patch descriptor per corner, compared by normalised
//!    cross-correlation with every corner of the other image. A match is kept when it is mutual
//!    (each is the other's best) and distinctive (Lowe's ratio test on the descriptor distance
//!    to the second best): the corners of a repetitive pattern fail the ratio test and are left
//!    out instead of matched to the wrong repeat.
//! 3. *Geometry*: RANSAC + the normalized 8-point algorithm ([`fundamental_ransac`]) on the
//!    matches, then *guided matching*: every corner is matched again, now only against corners
//!    near its epipolar line whose displacement agrees with that of the nearest inlier matches,
//!    which recovers most of the repetitive-pattern corners the ratio test had to drop; `F` is
//!    refitted on all of them.
//!
//! The dense stage then starts from these matches ([`SparseMatches::displacement_at`]) instead
//! of a single global translation, and the sparse inliers join the flow samples when `F` is
//! estimated (see [`super::register_pair`]).

use glam::{DMat3, DVec2};
use serde::{Deserialize, Serialize};

use super::image::{Gray, pool};
use crate::error::{IbrError, Result};
use crate::geometry::{
    Match, RansacOptions, fundamental_8point, fundamental_ransac, sampson_distance,
};

/// Parameters of the sparse stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SparseSettings {
    /// Run the sparse stage (when it finds no geometry the dense stage runs on its own).
    pub enabled: bool,
    /// Corners kept per image at most (strongest first).
    pub max_corners: usize,
    /// Gaussian integration scale of the structure tensor, pixels.
    pub corner_sigma: f32,
    /// Corners weaker than this fraction of the strongest are dropped.
    pub corner_quality: f32,
    /// Smallest distance between two kept corners, pixels.
    pub min_distance: f32,
    /// The descriptor samples `(2 r + 1)^2` points, `r` this.
    pub patch_radius: usize,
    /// Spacing of the descriptor's samples, pixels (the patch covers `2 r step + 1` pixels).
    pub patch_step: f32,
    /// Lowest normalised cross-correlation of a match.
    pub min_ncc: f32,
    /// Ratio test: the best descriptor distance must be below this fraction of the second
    /// best.
    pub ratio: f32,
    /// RANSAC inlier threshold (Sampson distance), pixels.
    pub ransac_threshold_px: f64,
    /// Fewer RANSAC inliers than this: the sparse stage gives no geometry.
    pub min_inliers: usize,
    /// A share of RANSAC inliers below this: the sparse stage gives no geometry.
    pub min_inlier_ratio: f64,
    /// Guided matching: a candidate's displacement may differ from the one the nearest
    /// inliers predict by at most this fraction of the distance to them (plus 3 px).
    pub guided_tolerance: f32,
}

impl Default for SparseSettings {
    fn default() -> Self {
        SparseSettings {
            enabled: true,
            max_corners: 1500,
            corner_sigma: 1.5,
            corner_quality: 0.001,
            min_distance: 5.0,
            patch_radius: 5,
            patch_step: 1.5,
            min_ncc: 0.8,
            ratio: 0.8,
            ransac_threshold_px: 1.0,
            min_inliers: 30,
            min_inlier_ratio: 0.3,
            guided_tolerance: 0.25,
        }
    }
}

impl SparseSettings {
    /// Fails with [`IbrError::Invalid`] naming the first parameter out of range.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: f64| {
            Err(IbrError::Invalid(format!(
                "registration sparse setting {what} = {v} is out of range"
            )))
        };
        if self.max_corners < 8 {
            return bad("max_corners", self.max_corners as f64);
        }
        if !(self.corner_sigma > 0.0 && self.corner_sigma <= 10.0) {
            return bad("corner_sigma", self.corner_sigma as f64);
        }
        if !(0.0..1.0).contains(&self.corner_quality) {
            return bad("corner_quality", self.corner_quality as f64);
        }
        if !(self.min_distance >= 1.0 && self.min_distance <= 100.0) {
            return bad("min_distance", self.min_distance as f64);
        }
        if self.patch_radius == 0 || self.patch_radius > 16 {
            return bad("patch_radius", self.patch_radius as f64);
        }
        if !(self.patch_step > 0.0 && self.patch_step <= 8.0) {
            return bad("patch_step", self.patch_step as f64);
        }
        if !(self.min_ncc > -1.0 && self.min_ncc < 1.0) {
            return bad("min_ncc", self.min_ncc as f64);
        }
        if !(self.ratio > 0.0 && self.ratio <= 1.0) {
            return bad("ratio", self.ratio as f64);
        }
        if !(self.ransac_threshold_px.is_finite() && self.ransac_threshold_px > 0.0) {
            return bad("ransac_threshold_px", self.ransac_threshold_px);
        }
        if self.min_inliers < 8 {
            return bad("min_inliers", self.min_inliers as f64);
        }
        if !(0.0..=1.0).contains(&self.min_inlier_ratio) {
            return bad("min_inlier_ratio", self.min_inlier_ratio);
        }
        if !(self.guided_tolerance.is_finite() && self.guided_tolerance >= 0.0) {
            return bad("guided_tolerance", self.guided_tolerance as f64);
        }
        Ok(())
    }
}

/// A corner: sub-pixel position (pixel-centre convention) and strength.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    /// Position.
    pub position: DVec2,
    /// Smaller structure-tensor eigenvalue at the corner.
    pub strength: f32,
}

/// What the sparse stage found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SparseStats {
    /// Corners in image 1 and image 2.
    pub corners: [usize; 2],
    /// Mutual, distinctive matches.
    pub matches: usize,
    /// RANSAC inliers among them.
    pub inliers: usize,
    /// Inliers after guided matching.
    pub guided_inliers: usize,
    /// RMS Sampson distance of the final inliers to the sparse `F`, pixels.
    pub sampson_rms: f64,
}

/// The matches of the sparse stage and their `F`.
#[derive(Clone, Debug, PartialEq)]
pub struct SparseMatches {
    /// `F` of the inliers (`x2^T F x1 = 0`).
    pub fundamental: DMat3,
    /// The inlier matches (after guided matching).
    pub inliers: Vec<Match>,
    /// Counts.
    pub stats: SparseStats,
}

/// Gaussian-smoothed structure tensor's smaller eigenvalue per pixel.
fn min_eigenvalue(g: &Gray, sigma: f32) -> Vec<f32> {
    let (w, h) = (g.width, g.height);
    let smooth = g.blurred(0.7);
    let v = &smooth.values;
    let at = |x: usize, y: usize| v[y * w + x];
    let mut xx = vec![0.0f32; w * h];
    let mut xy = vec![0.0f32; w * h];
    let mut yy = vec![0.0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let gx = 0.5 * (at(x + 1, y) - at(x - 1, y));
            let gy = 0.5 * (at(x, y + 1) - at(x, y - 1));
            let i = y * w + x;
            xx[i] = gx * gx;
            xy[i] = gx * gy;
            yy[i] = gy * gy;
        }
    }
    let b = |values: Vec<f32>| {
        Gray {
            width: w,
            height: h,
            values,
        }
        .blurred(sigma)
        .values
    };
    let (a, bb, c) = (b(xx), b(xy), b(yy));
    (0..w * h)
        .map(|i| {
            let tr = 0.5 * (a[i] + c[i]);
            let d = (0.25 * (a[i] - c[i]).powi(2) + bb[i] * bb[i]).sqrt();
            (tr - d).max(0.0)
        })
        .collect()
}

/// Förstner's sub-pixel corner: the point minimising the squared distances to the lines through
/// each neighbourhood pixel along its edge (normal = gradient), Gaussian weighted, iterated from
/// `p`. `None` if the neighbourhood does not pin a point down or the point runs away.
fn refine_corner(g: &Gray, p: DVec2, radius: isize) -> Option<DVec2> {
    let (w, h) = (g.width as isize, g.height as isize);
    let v = &g.values;
    let at = |x: isize, y: isize| v[(y * w + x) as usize] as f64;
    let mut q = p;
    let sigma2 = (0.5 * radius as f64).powi(2).max(1.0);
    for _ in 0..4 {
        let (cx, cy) = ((q.x - 0.5).round() as isize, (q.y - 0.5).round() as isize);
        if cx - radius < 1 || cy - radius < 1 || cx + radius >= w - 1 || cy + radius >= h - 1 {
            return None;
        }
        let (mut a, mut b, mut c, mut bx, mut by) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for y in cy - radius..=cy + radius {
            for x in cx - radius..=cx + radius {
                let gx = 0.5 * (at(x + 1, y) - at(x - 1, y));
                let gy = 0.5 * (at(x, y + 1) - at(x, y - 1));
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let d2 = (px - q.x).powi(2) + (py - q.y).powi(2);
                let wt = (-d2 / (2.0 * sigma2)).exp();
                let (gxx, gxy, gyy) = (wt * gx * gx, wt * gx * gy, wt * gy * gy);
                a += gxx;
                b += gxy;
                c += gyy;
                bx += gxx * px + gxy * py;
                by += gxy * px + gyy * py;
            }
        }
        let det = a * c - b * b;
        let tr = a + c;
        if !(det > 1e-6 * tr * tr) {
            return None;
        }
        let n = DVec2::new((c * bx - b * by) / det, (a * by - b * bx) / det);
        let step = (n - q).length();
        q = n;
        if step < 0.01 {
            break;
        }
    }
    ((q - p).length() <= radius as f64).then_some(q)
}

/// Shi–Tomasi corners of `g`, strongest first, at least `min_distance` apart, refined to
/// sub-pixel accuracy; at most `max` of them, none within `margin` pixels of the border.
pub fn detect_corners(g: &Gray, s: &SparseSettings, margin: usize) -> Vec<Corner> {
    let (w, h) = (g.width, g.height);
    if w <= 2 * margin + 2 || h <= 2 * margin + 2 {
        return Vec::new();
    }
    let r = min_eigenvalue(g, s.corner_sigma);
    let top = r.iter().copied().fold(0.0f32, f32::max);
    if !(top > 0.0) {
        return Vec::new();
    }
    let floor = (s.corner_quality * top).max(1e-3);
    // Local maxima of the 3x3 neighbourhood above the floor.
    let mut cand: Vec<(f32, usize, usize)> = Vec::new();
    for y in margin.max(1)..h - margin.max(1) {
        for x in margin.max(1)..w - margin.max(1) {
            let v = r[y * w + x];
            if v < floor {
                continue;
            }
            let mut peak = true;
            'n: for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    if (dx, dy) == (0, 0) {
                        continue;
                    }
                    let (xx, yy) = ((x as isize + dx) as usize, (y as isize + dy) as usize);
                    let o = r[yy * w + xx];
                    // Ties go to the first pixel in scan order.
                    if o > v || (o == v && (dy < 0 || (dy == 0 && dx < 0))) {
                        peak = false;
                        break 'n;
                    }
                }
            }
            if peak {
                cand.push((v, x, y));
            }
        }
    }
    cand.sort_by(|a, b| b.0.total_cmp(&a.0));
    // Greedy minimum distance on a coarse occupancy grid.
    let cell = s.min_distance.max(1.0);
    let (gw, gh) = (
        (w as f32 / cell).ceil() as usize + 1,
        (h as f32 / cell).ceil() as usize + 1,
    );
    let mut occupied: Vec<Vec<DVec2>> = vec![Vec::new(); gw * gh];
    let mut out = Vec::new();
    let smooth = g.blurred(0.7);
    let d2min = (s.min_distance as f64).powi(2);
    for (v, x, y) in cand {
        if out.len() >= s.max_corners {
            break;
        }
        let p0 = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
        let Some(p) = refine_corner(&smooth, p0, 4) else {
            continue;
        };
        if p.x < margin as f64
            || p.y < margin as f64
            || p.x > (w - margin) as f64
            || p.y > (h - margin) as f64
        {
            continue;
        }
        let (ci, cj) = ((p.x as f32 / cell) as usize, (p.y as f32 / cell) as usize);
        let mut free = true;
        'c: for j in cj.saturating_sub(1)..(cj + 2).min(gh) {
            for i in ci.saturating_sub(1)..(ci + 2).min(gw) {
                if occupied[j * gw + i]
                    .iter()
                    .any(|q| (*q - p).length_squared() < d2min)
                {
                    free = false;
                    break 'c;
                }
            }
        }
        if free {
            occupied[cj * gw + ci].push(p);
            out.push(Corner {
                position: p,
                strength: v,
            });
        }
    }
    out
}

/// Zero-mean, unit-norm descriptors of the corners: bilinear samples of `g` on a
/// `(2 r + 1)^2` grid of spacing `step` centred on each corner. Corners whose patch is flat get
/// `None`.
fn descriptors(g: &Gray, corners: &[Corner], r: usize, step: f32) -> Vec<Option<Vec<f32>>> {
    let (w, h) = (g.width, g.height);
    let v = &g.values;
    let sample = |x: f32, y: f32| {
        let fx = (x - 0.5).clamp(0.0, (w - 1) as f32);
        let fy = (y - 0.5).clamp(0.0, (h - 1) as f32);
        let (x0, y0) = ((fx as usize).min(w - 2), (fy as usize).min(h - 2));
        let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
        let i = y0 * w + x0;
        (1.0 - ay) * ((1.0 - ax) * v[i] + ax * v[i + 1])
            + ay * ((1.0 - ax) * v[i + w] + ax * v[i + w + 1])
    };
    let n = 2 * r as isize + 1;
    corners
        .iter()
        .map(|c| {
            let (cx, cy) = (c.position.x as f32, c.position.y as f32);
            let mut d: Vec<f32> = Vec::with_capacity((n * n) as usize);
            for j in -(r as isize)..=r as isize {
                for i in -(r as isize)..=r as isize {
                    d.push(sample(cx + i as f32 * step, cy + j as f32 * step));
                }
            }
            let mean = d.iter().sum::<f32>() / d.len() as f32;
            d.iter_mut().for_each(|x| *x -= mean);
            let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            (norm > 1e-3 * d.len() as f32).then(|| {
                d.iter_mut().for_each(|x| *x /= norm);
                d
            })
        })
        .collect()
}

/// Runs `f(first_index, items)` over `out` cut into one chunk per pool thread and a few more.
fn par_chunks<T: Send>(out: &mut [T], f: impl Fn(usize, &mut [T]) + Send + Sync) {
    let threads = pool().thread_num().max(1);
    if threads == 1 || out.len() < 64 {
        f(0, out);
        return;
    }
    let per = out.len().div_ceil(threads * 4);
    let f = &f;
    pool().scope(|s| {
        for (b, chunk) in out.chunks_mut(per).enumerate() {
            s.spawn(async move { f(b * per, chunk) });
        }
    });
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Per descriptor of `a`, the best and second best correlation with a descriptor of `b` among
/// the candidates `allowed(i, j)` says may match: `(best j, best ncc, second ncc)`.
fn best_two(
    a: &[Option<Vec<f32>>],
    b: &[Option<Vec<f32>>],
    allowed: &(dyn Fn(usize, usize) -> bool + Sync),
) -> Vec<(usize, f32, f32)> {
    let mut out = vec![(usize::MAX, -1.0f32, -1.0f32); a.len()];
    par_chunks(&mut out, |i0, band| {
        for (k, o) in band.iter_mut().enumerate() {
            let i = i0 + k;
            let Some(da) = &a[i] else { continue };
            for (j, db) in b.iter().enumerate() {
                let Some(db) = db else { continue };
                if !allowed(i, j) {
                    continue;
                }
                let c = dot(da, db);
                if c > o.1 {
                    o.2 = o.1;
                    *o = (j, c, o.2);
                } else if c > o.2 {
                    o.2 = c;
                }
            }
        }
    });
    out
}

/// Mutual, distinctive matches `(i, j)` between descriptor sets under a candidate filter.
fn mutual_matches(
    a: &[Option<Vec<f32>>],
    b: &[Option<Vec<f32>>],
    s: &SparseSettings,
    allowed: &(dyn Fn(usize, usize) -> bool + Sync),
) -> Vec<(usize, usize)> {
    let ab = best_two(a, b, allowed);
    let ba = best_two(b, a, &|j, i| allowed(i, j));
    // Distance of unit vectors: |a - b|^2 = 2 (1 - ncc).
    let distinct = |best: f32, second: f32| {
        second < -0.5 || (1.0 - best).max(0.0) < s.ratio * s.ratio * (1.0 - second).max(0.0)
    };
    let mut out = Vec::new();
    for (i, &(j, c, c2)) in ab.iter().enumerate() {
        if j == usize::MAX || c < s.min_ncc || !distinct(c, c2) {
            continue;
        }
        let (back, cb, cb2) = ba[j];
        if back == i && distinct(cb, cb2) {
            out.push((i, j));
        }
    }
    out
}

/// The sparse stage on two luma images: corners, matches, RANSAC `F`, guided matching.
///
/// Errors ([`IbrError::Degenerate`]) when the images give too few corners, matches or inliers;
/// the caller then registers without the sparse stage.
pub fn sparse_matches(g1: &Gray, g2: &Gray, s: &SparseSettings) -> Result<SparseMatches> {
    let margin = (s.patch_radius as f32 * s.patch_step).ceil() as usize + 2;
    let (c1, c2) = (detect_corners(g1, s, margin), detect_corners(g2, s, margin));
    if c1.len().min(c2.len()) < s.min_inliers {
        return Err(IbrError::Degenerate(format!(
            "sparse stage: only {} and {} corners",
            c1.len(),
            c2.len()
        )));
    }
    let (b1, b2) = (g1.blurred(0.8), g2.blurred(0.8));
    let d1 = descriptors(&b1, &c1, s.patch_radius, s.patch_step);
    let d2 = descriptors(&b2, &c2, s.patch_radius, s.patch_step);
    let pairs = mutual_matches(&d1, &d2, s, &|_, _| true);
    let matches: Vec<Match> = pairs
        .iter()
        .map(|&(i, j)| (c1[i].position, c2[j].position))
        .collect();
    if matches.len() < s.min_inliers {
        return Err(IbrError::Degenerate(format!(
            "sparse stage: only {} distinctive matches among {} and {} corners",
            matches.len(),
            c1.len(),
            c2.len()
        )));
    }
    let opts = RansacOptions {
        threshold_px: s.ransac_threshold_px,
        confidence: 0.999,
        max_iterations: 5000,
        seed: 0,
    };
    let fit = fundamental_ransac(&matches, &opts)?;
    let ratio = fit.inlier_count as f64 / matches.len() as f64;
    if fit.inlier_count < s.min_inliers || ratio < s.min_inlier_ratio {
        return Err(IbrError::Degenerate(format!(
            "sparse stage: only {} of {} matches (of {} and {} corners) agree on one F",
            fit.inlier_count,
            matches.len(),
            c1.len(),
            c2.len()
        )));
    }
    let first: Vec<Match> = matches
        .iter()
        .zip(&fit.inliers)
        .filter(|(_, k)| **k)
        .map(|(m, _)| *m)
        .collect();
    // Guided matching: near the epipolar line and near the displacement the nearest inliers
    // predict.
    let f = fit.f;
    let tol = s.guided_tolerance;
    let predicted: Vec<Option<(DVec2, f64)>> =
        c1.iter().map(|c| predict(&first, c.position)).collect();
    let thr = 2.0 * s.ransac_threshold_px;
    let allowed = |i: usize, j: usize| {
        let m = (c1[i].position, c2[j].position);
        let Some((d, dist)) = predicted[i] else {
            return false;
        };
        let off = (m.1 - m.0 - d).length();
        off <= tol as f64 * dist + 3.0 && sampson_distance(&f, &m) <= thr
    };
    let guided = mutual_matches(&d1, &d2, s, &allowed);
    let mut all: Vec<Match> = guided
        .iter()
        .map(|&(i, j)| (c1[i].position, c2[j].position))
        .collect();
    if all.len() < first.len() {
        all = first.clone();
    }
    let refit = fundamental_ransac(&all, &opts)?;
    let inliers: Vec<Match> = all
        .iter()
        .zip(&refit.inliers)
        .filter(|(_, k)| **k)
        .map(|(m, _)| *m)
        .collect();
    let f = fundamental_8point(&inliers).unwrap_or(refit.f);
    let rms = (inliers
        .iter()
        .map(|m| sampson_distance(&f, m).powi(2))
        .sum::<f64>()
        / inliers.len().max(1) as f64)
        .sqrt();
    Ok(SparseMatches {
        fundamental: f,
        stats: SparseStats {
            corners: [c1.len(), c2.len()],
            matches: matches.len(),
            inliers: first.len(),
            guided_inliers: inliers.len(),
            sampson_rms: rms,
        },
        inliers,
    })
}

/// The displacement the matches predict at `p`: the median (per axis) of the 5 nearest
/// matches' displacements, with the distance to the farthest of them.
fn predict(m: &[Match], p: DVec2) -> Option<(DVec2, f64)> {
    let mut near: Vec<(f64, DVec2)> = m
        .iter()
        .map(|(a, b)| ((*a - p).length_squared(), *b - *a))
        .collect();
    let k = 5.min(near.len());
    if k == 0 {
        return None;
    }
    near.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
    near.truncate(k);
    let dist = near.iter().map(|n| n.0).fold(0.0, f64::max).sqrt();
    let mut xs: Vec<f64> = near.iter().map(|n| n.1.x).collect();
    let mut ys: Vec<f64> = near.iter().map(|n| n.1.y).collect();
    xs.sort_by(f64::total_cmp);
    ys.sort_by(f64::total_cmp);
    Some((DVec2::new(xs[k / 2], ys[k / 2]), dist))
}

impl SparseMatches {
    /// The same matches from image 2 to image 1.
    pub fn reversed(&self) -> SparseMatches {
        SparseMatches {
            fundamental: self.fundamental.transpose(),
            inliers: self.inliers.iter().map(|(a, b)| (*b, *a)).collect(),
            stats: self.stats.clone(),
        }
    }

    /// The displacement the matches predict at a point (for seeding the dense stage): the
    /// median of the 5 nearest inliers' displacements.
    pub fn displacement_at(&self, p: DVec2) -> DVec2 {
        predict(&self.inliers, p).map_or(DVec2::ZERO, |d| d.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chessboard of `square` px squares whose corner lattice goes through `origin`, rendered
    /// with 8x8 supersampling, optionally rotated by `angle`.
    fn board(w: usize, h: usize, square: f64, origin: DVec2, angle: f64) -> Gray {
        let (c, s) = (angle.cos(), angle.sin());
        let mut values = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..8 {
                    for sx in 0..8 {
                        let p = DVec2::new(
                            x as f64 + (sx as f64 + 0.5) / 8.0,
                            y as f64 + (sy as f64 + 0.5) / 8.0,
                        ) - origin;
                        let (u, v) = (c * p.x + s * p.y, -s * p.x + c * p.y);
                        let k = (u / square).floor() as i64 + (v / square).floor() as i64;
                        acc += if k.rem_euclid(2) == 0 { 200.0 } else { 40.0 };
                    }
                }
                values[y * w + x] = acc / 64.0;
            }
        }
        Gray {
            width: w,
            height: h,
            values,
        }
    }

    #[test]
    fn corners_of_a_chessboard_are_found_to_a_tenth_of_a_pixel() {
        let origin = DVec2::new(40.3, 37.8);
        let square = 16.0;
        let angle = 0.2f64;
        let g = board(160, 140, square, origin, angle);
        let corners = detect_corners(&g, &SparseSettings::default(), 8);
        // The true junctions inside the image (away from the border).
        let (c, s) = (angle.cos(), angle.sin());
        let mut truth = Vec::new();
        for j in -10..10 {
            for i in -10..10 {
                let (u, v) = (i as f64 * square, j as f64 * square);
                let p = origin + DVec2::new(c * u - s * v, s * u + c * v);
                if p.x > 12.0 && p.y > 12.0 && p.x < 148.0 && p.y < 128.0 {
                    truth.push(p);
                }
            }
        }
        let mut found = 0;
        let mut worst = 0.0f64;
        for t in &truth {
            if let Some(d) = corners
                .iter()
                .map(|c| (c.position - *t).length())
                .min_by(f64::total_cmp)
                && d < 2.0
            {
                found += 1;
                worst = worst.max(d);
            }
        }
        assert!(
            found == truth.len(),
            "{found} of {} junctions found",
            truth.len()
        );
        // Measured 0.098 px at worst (central differences of a lightly blurred image).
        assert!(worst < 0.12, "worst sub-pixel error {worst}");
    }
}
