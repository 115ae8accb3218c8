//! Hierarchical spline-based registration (Szeliski & Coughlan 1994): a dense motion field from
//! image 1 to image 2, estimated coarse to fine on Gaussian pyramids, with a per-pixel
//! confidence and a left-right consistency check.
//!
//! At every level the motion is a spline grid of control displacements (bilinear in between),
//! found by Levenberg–Marquardt (the crate-internal `solve` module) on a robust
//! brightness-constancy term plus smoothness; the next finer level starts from the coarser field
//! scaled by two. At the coarsest level an exhaustive search for the best global translation
//! gives the start, so that motions larger than a few coarse pixels (a camera pan) are still
//! caught.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::image::{Channel, Gray, par_rows};
use super::solve::{Robust, SolveSettings, optimise, residuals};
use super::spline::Grid;
use crate::error::{IbrError, Result};

/// Parameters of the dense registration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlowSettings {
    /// Pyramid levels at most (the coarsest level keeps at least [`FlowSettings::min_level_size`]
    /// pixels on its shorter side).
    pub max_levels: usize,
    /// Smallest side of the coarsest level, pixels.
    pub min_level_size: usize,
    /// Control-point spacing at every level, pixels of that level.
    pub spacing: usize,
    /// Penalty on brightness differences.
    pub robust: Robust,
    /// Scale of that penalty (intensity units of 0..255 luma).
    pub sigma: f32,
    /// Smoothness weight per grid edge, relative to one pixel's data term.
    pub lambda: f32,
    /// Penalty on control-point differences.
    pub smooth_robust: Robust,
    /// Scale of the smoothness penalty, pixels of the level.
    pub smooth_sigma: f32,
    /// Levenberg–Marquardt iterations per level.
    pub iterations: usize,
    /// Conjugate-gradient iterations per linear solve.
    pub cg_iterations: usize,
    /// Radius (Gaussian sigma, pixels of each level) of the local mean removed from the luma.
    pub highpass_sigma: f32,
    /// Fraction of that local mean removed (0: plain luma; 1: a band-pass).
    pub highpass_remove: f32,
    /// Search the best global translation at the coarsest level before refining.
    pub initial_search: bool,
    /// Left-right consistency: a match is kept when the backward flow at its target returns
    /// within this many pixels.
    pub consistency_px: f32,
    /// Matches below this confidence are dropped (0..1).
    pub min_confidence: f32,
    /// Edge-aware smoothness: a grid edge whose end points differ by `edge_kappa` in (lightly
    /// blurred) luma has half the smoothness weight, so the field can break at image edges,
    /// where depth discontinuities usually are (0: uniform smoothness).
    pub edge_kappa: f32,
    /// Structure-tensor eigenvalue (squared intensity units per pixel^2) at which the texture
    /// factor of the confidence is one half.
    pub texture_scale: f32,
}

impl Default for FlowSettings {
    fn default() -> Self {
        FlowSettings {
            max_levels: 6,
            min_level_size: 16,
            spacing: 4,
            robust: Robust::Charbonnier,
            sigma: 4.0,
            lambda: 20.0,
            smooth_robust: Robust::Charbonnier,
            smooth_sigma: 0.5,
            iterations: 8,
            cg_iterations: 25,
            highpass_sigma: 6.0,
            highpass_remove: 0.9,
            initial_search: true,
            consistency_px: 1.0,
            min_confidence: 0.05,
            texture_scale: 4.0,
            edge_kappa: 10.0,
        }
    }
}

impl FlowSettings {
    /// Fails with [`IbrError::Invalid`] naming the first parameter out of range.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: f64| {
            Err(IbrError::Invalid(format!(
                "registration setting {what} = {v} is out of range"
            )))
        };
        if self.max_levels == 0 || self.max_levels > 16 {
            return bad("max_levels", self.max_levels as f64);
        }
        if self.min_level_size < 4 {
            return bad("min_level_size", self.min_level_size as f64);
        }
        if self.spacing == 0 || self.spacing > 64 {
            return bad("spacing", self.spacing as f64);
        }
        for (name, v) in [
            ("sigma", self.sigma),
            ("smooth_sigma", self.smooth_sigma),
            ("consistency_px", self.consistency_px),
            ("texture_scale", self.texture_scale),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, v as f64);
            }
        }
        for (name, v) in [
            ("lambda", self.lambda),
            ("highpass_sigma", self.highpass_sigma),
            ("edge_kappa", self.edge_kappa),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v as f64);
            }
        }
        for (name, v) in [
            ("highpass_remove", self.highpass_remove),
            ("min_confidence", self.min_confidence),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return bad(name, v as f64);
            }
        }
        if self.iterations == 0 || self.cg_iterations == 0 {
            return bad("iterations", 0.0);
        }
        Ok(())
    }

    pub(crate) fn solve(&self) -> SolveSettings {
        SolveSettings {
            robust: self.robust,
            sigma: self.sigma,
            lambda: self.lambda,
            smooth_robust: self.smooth_robust,
            smooth_sigma: self.smooth_sigma,
            iterations: self.iterations,
            cg_iterations: self.cg_iterations,
            max_step: 2.0,
        }
    }
}

/// Time and work of one pyramid level.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LevelTiming {
    /// Which pass: 0 free 2-D motion, 1 along epipolar lines, 2 the sparse stage (one entry at
    /// level 0, with its corners in image 1 as `control_points`, its inliers as `accepted` and
    /// their RMS Sampson distance as `cost_per_pixel`).
    pub pass: u8,
    /// Level (0 is full resolution).
    pub level: usize,
    /// Level width.
    pub width: usize,
    /// Level height.
    pub height: usize,
    /// Control points of one direction.
    pub control_points: usize,
    /// Wall time for both directions, seconds.
    pub seconds: f64,
    /// Levenberg–Marquardt steps kept (both directions).
    pub accepted: usize,
    /// Robust cost of the forward direction at the end, per valid pixel.
    pub cost_per_pixel: f64,
}

/// A dense motion field with its reliability.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowField {
    /// Width of the source image.
    pub width: usize,
    /// Height of the source image.
    pub height: usize,
    /// Per pixel of the source image, the displacement to its match in the other image.
    pub flow: Vec<[f32; 2]>,
    /// Per pixel, in `0..=1`: texture x photometric fit x left-right agreement.
    pub confidence: Vec<f32>,
    /// Per pixel, how far the other direction's flow at the target misses the start, pixels
    /// (`+inf` where the target is outside the other image).
    pub consistency: Vec<f32>,
    /// Per pixel: the match is kept (inside, consistent, confident enough).
    pub valid: Vec<bool>,
}

impl FlowField {
    /// A bare field: the displacements only, no reliability yet (what the consistency check
    /// of the other direction reads).
    pub(crate) fn raw(flow: Vec<[f32; 2]>, width: usize, height: usize) -> FlowField {
        FlowField {
            width,
            height,
            flow,
            confidence: Vec::new(),
            consistency: Vec::new(),
            valid: Vec::new(),
        }
    }

    /// Number of valid pixels.
    pub fn valid_count(&self) -> usize {
        self.valid.iter().filter(|v| **v).count()
    }

    /// The displacement at a centre-convention point, bilinear, clamped to the image.
    pub fn sample(&self, x: f32, y: f32) -> [f32; 2] {
        let (w, h) = (self.width, self.height);
        let fx = (x - 0.5).clamp(0.0, (w - 1) as f32);
        let fy = (y - 0.5).clamp(0.0, (h - 1) as f32);
        let x0 = (fx as usize).min(w.saturating_sub(2));
        let y0 = (fy as usize).min(h.saturating_sub(2));
        let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
        let x1 = (x0 + 1).min(w - 1);
        let y1 = (y0 + 1).min(h - 1);
        let f = |xx: usize, yy: usize| self.flow[yy * w + xx];
        let (a, b, c, d) = (f(x0, y0), f(x1, y0), f(x0, y1), f(x1, y1));
        let mut out = [0.0; 2];
        for k in 0..2 {
            out[k] =
                (1.0 - ay) * ((1.0 - ax) * a[k] + ax * b[k]) + ay * ((1.0 - ax) * c[k] + ax * d[k]);
        }
        out
    }
}

/// The two pyramids of the data channel, finest first.
pub(crate) struct Pyramids {
    pub(crate) one: Vec<Channel>,
    pub(crate) two: Vec<Channel>,
    /// The luma levels, lightly blurred, for the edge-aware smoothness.
    pub(crate) luma1: Vec<Gray>,
    pub(crate) luma2: Vec<Gray>,
}

impl Pyramids {
    pub(crate) fn new(a: &Gray, b: &Gray, s: &FlowSettings) -> Pyramids {
        let mut la = vec![a.clone()];
        let mut lb = vec![b.clone()];
        while la.len() < s.max_levels {
            let (Some(pa), Some(pb)) = (la.last(), lb.last()) else {
                break;
            };
            let small = pa.width.min(pa.height).min(pb.width).min(pb.height);
            if small / 2 < s.min_level_size {
                break;
            }
            let (na, nb) = (pa.downsample(), pb.downsample());
            la.push(na);
            lb.push(nb);
        }
        let chan = |g: &Gray| Channel::new(g, s.highpass_sigma, s.highpass_remove);
        Pyramids {
            one: la.iter().map(chan).collect(),
            two: lb.iter().map(chan).collect(),
            luma1: la.iter().map(|g| g.blurred(1.0)).collect(),
            luma2: lb.iter().map(|g| g.blurred(1.0)).collect(),
        }
    }

    pub(crate) fn levels(&self) -> usize {
        self.one.len()
    }
}

/// Per control point of a grid over `luma`, the smoothness factors of its edges to the right and
/// down: `1 / (1 + (dI / kappa)^2)` for the luma difference `dI` of the end points, at least
/// 0.02 so that the field stays determined where the data says nothing.
pub(crate) fn edge_weights(
    luma: &Gray,
    nx: usize,
    ny: usize,
    spacing: usize,
    kappa: f32,
) -> Vec<[f32; 2]> {
    if !(kappa > 0.0) {
        return Vec::new();
    }
    let at = |i: usize, j: usize| {
        let x = (i * spacing).min(luma.width - 1);
        let y = (j * spacing).min(luma.height - 1);
        luma.values[y * luma.width + x]
    };
    let f = |d: f32| (1.0 / (1.0 + (d / kappa).powi(2))).max(0.02);
    let mut out = vec![[1.0f32; 2]; nx * ny];
    for j in 0..ny {
        for i in 0..nx {
            let v = at(i, j);
            let right = if i + 1 < nx { f(at(i + 1, j) - v) } else { 1.0 };
            let down = if j + 1 < ny { f(at(i, j + 1) - v) } else { 1.0 };
            out[j * nx + i] = [right, down];
        }
    }
    out
}

/// The free-motion model of one level: `r = I2(p + v) - I1(p)` with the mean of both images'
/// gradients as the Jacobian (which converges over a wider basin than either alone).
pub(crate) fn flow_model<'a>(
    src: &'a Channel,
    dst: &'a Channel,
) -> impl Fn(usize, usize, [f32; 2]) -> Option<(f32, [f32; 2])> + Sync + 'a {
    let w = src.width();
    move |x, y, v| {
        let (qx, qy) = (x as f32 + 0.5 + v[0], y as f32 + 0.5 + v[1]);
        if !dst.inside(qx, qy) {
            return None;
        }
        let s = dst.sample(qx, qy);
        let i = y * w + x;
        let r = s.v - src.value.values[i];
        Some((r, [0.5 * (s.gx + src.gx[i]), 0.5 * (s.gy + src.gy[i])]))
    }
}

/// The best integer translation of `dst` against `src` (robust mean cost over the overlap,
/// which must cover at least a third of `src`), or `None` if it is no clear improvement on 0.
fn global_translation(src: &Channel, dst: &Channel, s: &FlowSettings) -> Option<[f32; 2]> {
    let (w, h) = (src.width() as isize, src.height() as isize);
    let (w2, h2) = (dst.width() as isize, dst.height() as isize);
    let cost = |dx: isize, dy: isize| -> Option<f64> {
        let mut c = 0.0f64;
        let mut n = 0usize;
        for y in 0..h {
            let yy = y + dy;
            if yy < 0 || yy >= h2 {
                continue;
            }
            for x in 0..w {
                let xx = x + dx;
                if xx < 0 || xx >= w2 {
                    continue;
                }
                let r = dst.value.values[(yy * w2 + xx) as usize]
                    - src.value.values[(y * w + x) as usize];
                c += s.robust.cost(r, s.sigma) as f64;
                n += 1;
            }
        }
        (3 * n >= (w * h) as usize).then(|| c / n as f64)
    };
    let zero = cost(0, 0)?;
    let mut best = (zero, 0isize, 0isize);
    let (rx, ry) = (w / 2, h / 2);
    for dy in -ry..=ry {
        for dx in -rx..=rx {
            if let Some(c) = cost(dx, dy)
                && c < best.0
            {
                best = (c, dx, dy);
            }
        }
    }
    (best.0 < 0.9 * zero && (best.1, best.2) != (0, 0)).then_some([best.1 as f32, best.2 as f32])
}

/// The result of [`register_flows`]: both directions' control grids at full resolution.
pub(crate) struct FlowGrids {
    pub(crate) forward: Grid<2>,
    pub(crate) backward: Grid<2>,
    pub(crate) timings: Vec<LevelTiming>,
}

/// Coarse-to-fine free-motion registration in both directions.
pub(crate) fn register_flows(
    pyr: &Pyramids,
    s: &FlowSettings,
    on_level: &dyn Fn(usize),
) -> FlowGrids {
    register_flows_seeded(pyr, s, None, on_level)
}

/// A displacement field at full resolution (pixel-centre points to displacements) that starts
/// the coarsest level instead of the global translation search.
pub(crate) type Seed<'a> = &'a (dyn Fn(glam::DVec2) -> glam::DVec2 + Sync);

/// The control grid of a level sampled from a full-resolution seed.
fn seeded_grid(w: usize, h: usize, spacing: usize, level: usize, seed: Seed) -> Grid<2> {
    let mut g = Grid::zeros(w, h, spacing);
    let scale = (1u64 << level) as f64;
    for j in 0..g.ny {
        for i in 0..g.nx {
            let p = glam::DVec2::new((i * spacing) as f64 + 0.5, (j * spacing) as f64 + 0.5);
            let d = seed(p * scale) / scale;
            g.values[j * g.nx + i] = [d.x as f32, d.y as f32];
        }
    }
    g
}

/// [`register_flows`] with the coarsest level of each direction started from a seed (the
/// sparse stage's matches) when one is given.
pub(crate) fn register_flows_seeded(
    pyr: &Pyramids,
    s: &FlowSettings,
    seed: Option<(Seed, Seed)>,
    on_level: &dyn Fn(usize),
) -> FlowGrids {
    let levels = pyr.levels();
    let solve = s.solve();
    let mut timings = Vec::new();
    let mut grids: Option<(Grid<2>, Grid<2>)> = None;
    for level in (0..levels).rev() {
        let start = Instant::now();
        let (c1, c2) = (&pyr.one[level], &pyr.two[level]);
        let (mut fwd, mut bwd) = match (grids.take(), seed) {
            (Some((f, b)), _) => (
                f.refined(c1.width(), c1.height(), s.spacing, 2.0),
                b.refined(c2.width(), c2.height(), s.spacing, 2.0),
            ),
            (None, Some((a, b))) => (
                seeded_grid(c1.width(), c1.height(), s.spacing, level, a),
                seeded_grid(c2.width(), c2.height(), s.spacing, level, b),
            ),
            (None, None) => {
                let mut f = Grid::zeros(c1.width(), c1.height(), s.spacing);
                let mut b = Grid::zeros(c2.width(), c2.height(), s.spacing);
                if s.initial_search
                    && let Some(t) = global_translation(c1, c2, s)
                {
                    f.values.fill(t);
                    b.values.fill([-t[0], -t[1]]);
                }
                (f, b)
            }
        };
        let e1 = edge_weights(&pyr.luma1[level], fwd.nx, fwd.ny, fwd.spacing, s.edge_kappa);
        let e2 = edge_weights(&pyr.luma2[level], bwd.nx, bwd.ny, bwd.spacing, s.edge_kappa);
        let sf = optimise(&mut fwd, &flow_model(c1, c2), &solve, &e1);
        let sb = optimise(&mut bwd, &flow_model(c2, c1), &solve, &e2);
        timings.push(LevelTiming {
            pass: 0,
            level,
            width: c1.width(),
            height: c1.height(),
            control_points: fwd.values.len(),
            seconds: start.elapsed().as_secs_f64(),
            accepted: sf.accepted + sb.accepted,
            cost_per_pixel: sf.final_cost / sf.valid_pixels.max(1) as f64,
        });
        grids = Some((fwd, bwd));
        on_level(level);
    }
    let (forward, backward) = grids.unwrap_or_else(|| {
        (
            Grid::zeros(pyr.one[0].width(), pyr.one[0].height(), s.spacing),
            Grid::zeros(pyr.two[0].width(), pyr.two[0].height(), s.spacing),
        )
    });
    FlowGrids {
        forward,
        backward,
        timings,
    }
}

/// Per pixel, the smaller eigenvalue of the structure tensor of `c` averaged over a
/// `(2 r + 1)^2` box: how well the neighbourhood pins a 2-D motion down.
pub(crate) fn texture(c: &Channel, r: usize) -> Vec<f32> {
    let (w, h) = (c.width(), c.height());
    let mut sxx = vec![0.0f32; w * h];
    let mut sxy = vec![0.0f32; w * h];
    let mut syy = vec![0.0f32; w * h];
    for i in 0..w * h {
        sxx[i] = c.gx[i] * c.gx[i];
        sxy[i] = c.gx[i] * c.gy[i];
        syy[i] = c.gy[i] * c.gy[i];
    }
    let boxed = |v: &[f32]| box_filter(v, w, h, r);
    let (a, b, d) = (boxed(&sxx), boxed(&sxy), boxed(&syy));
    (0..w * h)
        .map(|i| {
            let tr = a[i] + d[i];
            let det = a[i] * d[i] - b[i] * b[i];
            let disc = (0.25 * tr * tr - det).max(0.0).sqrt();
            (0.5 * tr - disc).max(0.0)
        })
        .collect()
}

/// Mean over a `(2 r + 1)^2` box, clipped at the borders.
pub(crate) fn box_filter(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r).min(w - 1));
            let s: f32 = v[y * w + x0..=y * w + x1].iter().sum();
            tmp[y * w + x] = s / (x1 - x0 + 1) as f32;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            let mut s = 0.0;
            for yy in y0..=y1 {
                s += tmp[yy * w + x];
            }
            out[y * w + x] = s / (y1 - y0 + 1) as f32;
        }
    }
    out
}

/// The dense field of one direction with its confidence and left-right check against the other
/// direction's dense field.
///
/// `texture` is the structure-tensor measure of the source (its meaning depends on the pass:
/// 2-D for free motion, along the epipolar line for the constrained pass).
pub(crate) fn finish(
    flow: Vec<[f32; 2]>,
    other: &FlowField,
    residual: &[f32],
    texture: &[f32],
    (w, h): (usize, usize),
    s: &FlowSettings,
) -> FlowField {
    let mut confidence = vec![0.0f32; w * h];
    let mut consistency = vec![f32::INFINITY; w * h];
    let mut valid = vec![false; w * h];
    let (ow, oh) = (other.width as f32, other.height as f32);
    let mut out: Vec<(f32, f32, bool)> = vec![(0.0, f32::INFINITY, false); w * h];
    par_rows(&mut out, w, |row0, band| {
        for (k, o) in band.iter_mut().enumerate() {
            let i = row0 * w + k;
            let (x, y) = ((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
            let u = flow[i];
            let (qx, qy) = (x + u[0], y + u[1]);
            let r = residual[i];
            if !(qx >= 0.5 && qy >= 0.5 && qx <= ow - 0.5 && qy <= oh - 0.5) || r.is_nan() {
                continue;
            }
            let b = other.sample(qx, qy);
            let e = ((u[0] + b[0]).powi(2) + (u[1] + b[1]).powi(2)).sqrt();
            let c_lr = (-(e / s.consistency_px).powi(2)).exp();
            let c_r = 1.0 / (1.0 + (r / s.sigma).powi(2));
            let c_t = texture[i] / (texture[i] + s.texture_scale);
            let c = c_lr * c_r * c_t;
            *o = (c, e, e <= s.consistency_px && c >= s.min_confidence);
        }
    });
    for (i, (c, e, v)) in out.into_iter().enumerate() {
        confidence[i] = c;
        consistency[i] = e;
        valid[i] = v;
    }
    FlowField {
        width: w,
        height: h,
        flow,
        confidence,
        consistency,
        valid,
    }
}

/// Both directions' dense fields from their grids, checked against each other.
pub(crate) fn fields(
    pyr: &Pyramids,
    forward: &Grid<2>,
    backward: &Grid<2>,
    s: &FlowSettings,
) -> (FlowField, FlowField) {
    let (c1, c2) = (&pyr.one[0], &pyr.two[0]);
    let f = forward.dense();
    let b = backward.dense();
    let rf = residuals(forward, &flow_model(c1, c2));
    let rb = residuals(backward, &flow_model(c2, c1));
    let radius = (s.spacing / 2).max(2);
    let (t1, t2) = (texture(c1, radius), texture(c2, radius));
    // The consistency of each direction needs the other's raw field only.
    let fb = FlowField::raw(b.clone(), c2.width(), c2.height());
    let ff = FlowField::raw(f.clone(), c1.width(), c1.height());
    let fwd = finish(f, &fb, &rf, &t1, (c1.width(), c1.height()), s);
    let bwd = finish(b, &ff, &rb, &t2, (c2.width(), c2.height()), s);
    (fwd, bwd)
}
