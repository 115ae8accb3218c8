//! The second, constrained pass: once `F` is known, each pixel's match can only move along its
//! epipolar line, so the motion becomes one number per pixel, `t`, with
//! `x2 = b(x1) + t d(x1)`: `b` the foot of the perpendicular from `x1` onto its epipolar line
//! `F x1` and `d` the line's unit direction. Both vary smoothly over the image (away from the
//! epipole), so `t` is a smooth field, again a spline grid, optimised coarse to fine on the
//! finest few levels like the free pass but with half the unknowns and no drift off the line.
//!
//! For a rectified pair `t` is minus the disparity; in general it is a function of the depth.

use std::time::Instant;

use glam::{DMat3, DVec3};

use super::flow::{FlowField, FlowSettings, LevelTiming, Pyramids, edge_weights, finish};
use super::image::{Channel, par_rows};
use super::solve::{optimise, residuals};
use super::spline::Grid;

/// Base point and direction of the epipolar line of every pixel of one level; `ok` is false
/// where the line is undefined (at the epipole).
pub(crate) struct Lines {
    width: usize,
    base: Vec<[f32; 2]>,
    dir: Vec<[f32; 2]>,
    ok: Vec<bool>,
}

/// `F` for coordinates divided by `2^level` (the pixel-centre convention makes that exact).
pub(crate) fn level_fundamental(f: &DMat3, level: usize) -> DMat3 {
    let s = DMat3::from_diagonal(DVec3::new(
        (1u64 << level) as f64,
        (1u64 << level) as f64,
        1.0,
    ));
    s * *f * s
}

/// Foot of the perpendicular from `(x, y)` onto `F (x, y, 1)` and the line's unit direction.
fn line_at(f: &DMat3, x: f64, y: f64) -> Option<([f64; 2], [f64; 2])> {
    let l = *f * DVec3::new(x, y, 1.0);
    let n = (l.x * l.x + l.y * l.y).sqrt();
    if !(n > 1e-12 * l.length()) || !n.is_finite() {
        return None;
    }
    let (a, b, c) = (l.x / n, l.y / n, l.z / n);
    let dist = a * x + b * y + c;
    Some(([x - dist * a, y - dist * b], [-b, a]))
}

impl Lines {
    pub(crate) fn new(f: &DMat3, width: usize, height: usize) -> Lines {
        let n = width * height;
        let mut all = vec![([0.0f32; 2], [0.0f32; 2], false); n];
        par_rows(&mut all, width, |row0, band| {
            for (k, o) in band.iter_mut().enumerate() {
                let i = row0 * width + k;
                let (x, y) = ((i % width) as f64 + 0.5, (i / width) as f64 + 0.5);
                if let Some((b, d)) = line_at(f, x, y) {
                    *o = ([b[0] as f32, b[1] as f32], [d[0] as f32, d[1] as f32], true);
                }
            }
        });
        let mut base = Vec::with_capacity(n);
        let mut dir = Vec::with_capacity(n);
        let mut ok = Vec::with_capacity(n);
        for (b, d, o) in all {
            base.push(b);
            dir.push(d);
            ok.push(o);
        }
        Lines {
            width,
            base,
            dir,
            ok,
        }
    }

    /// The displacement of pixel `i` for the line parameter `t`.
    fn flow(&self, i: usize, t: f32) -> [f32; 2] {
        let (x, y) = ((i % self.width) as f32 + 0.5, (i / self.width) as f32 + 0.5);
        [
            self.base[i][0] + t * self.dir[i][0] - x,
            self.base[i][1] + t * self.dir[i][1] - y,
        ]
    }
}

/// The constrained model: `r = I2(b + t d) - I1(p)`, `J = mean gradient . d`.
fn line_model<'a>(
    src: &'a Channel,
    dst: &'a Channel,
    lines: &'a Lines,
) -> impl Fn(usize, usize, [f32; 1]) -> Option<(f32, [f32; 1])> + Sync + 'a {
    let w = src.width();
    move |x, y, v| {
        let i = y * w + x;
        if !lines.ok[i] {
            return None;
        }
        let (b, d) = (lines.base[i], lines.dir[i]);
        let (qx, qy) = (b[0] + v[0] * d[0], b[1] + v[0] * d[1]);
        if !dst.inside(qx, qy) {
            return None;
        }
        let s = dst.sample(qx, qy);
        let r = s.v - src.value.values[i];
        let g = 0.5 * ((s.gx + src.gx[i]) * d[0] + (s.gy + src.gy[i]) * d[1]);
        Some((r, [g]))
    }
}

/// The discrete 1-D search along the epipolar lines: for every control point, block matching
/// over its support (the `2s x 2s` pixels its basis function covers, tent-weighted) at line
/// parameters in whole-pixel steps over the range the field takes within `radius` control
/// points (widened by 2 px). A control point moves to the best value when that lowers its
/// support's robust cost by a tenth, which pulls out matches that coarse-to-fine smoothing left
/// on the wrong side of a depth discontinuity; the next optimisation makes them sub-pixel.
fn discrete_search(
    grid: &mut Grid<1>,
    src: &Channel,
    dst: &Channel,
    lines: &Lines,
    s: &FlowSettings,
    radius: usize,
) -> usize {
    let (nx, ny, sp) = (grid.nx, grid.ny, grid.spacing);
    let (w, h) = (src.width(), src.height());
    let dense = grid.dense();
    let old = grid.values.clone();
    // Range of the field around each control point (separable min / max).
    let mut lo = vec![f32::INFINITY; nx * ny];
    let mut hi = vec![f32::NEG_INFINITY; nx * ny];
    for j in 0..ny {
        for i in 0..nx {
            let (a, b) = (i.saturating_sub(radius), (i + radius).min(nx - 1));
            for k in a..=b {
                let v = old[j * nx + k][0];
                lo[j * nx + i] = lo[j * nx + i].min(v);
                hi[j * nx + i] = hi[j * nx + i].max(v);
            }
        }
    }
    let (lo_r, hi_r) = (lo.clone(), hi.clone());
    for j in 0..ny {
        for i in 0..nx {
            let (a, b) = (j.saturating_sub(radius), (j + radius).min(ny - 1));
            for k in a..=b {
                lo[j * nx + i] = lo[j * nx + i].min(lo_r[k * nx + i]);
                hi[j * nx + i] = hi[j * nx + i].max(hi_r[k * nx + i]);
            }
        }
    }
    let robust = |r: f32| s.robust.cost(r, s.sigma);
    let mut moved = vec![0u8; nx * ny];
    let mut new = old.clone();
    let mut jobs: Vec<([f32; 1], u8)> = old.iter().map(|v| (*v, 0u8)).collect();
    par_rows(&mut jobs, nx, |row0, band| {
        for (k, out) in band.iter_mut().enumerate() {
            let (i, j) = (k % nx, row0 + k / nx);
            let (cx, cy) = ((i * sp) as isize, (j * sp) as isize);
            let r = sp as isize;
            // Every other row and column of the support: a quarter of the work, and plenty
            // to tell a wrong side of a discontinuity from the right one.
            let pixels = || {
                (cy - r + 1..cy + r)
                    .step_by(2)
                    .flat_map(move |y| (cx - r + 1..cx + r).step_by(2).map(move |x| (x, y)))
            };
            let block = |t: Option<f32>| -> f32 {
                let (mut c, mut n) = (0.0f32, 0.0f32);
                for (x, y) in pixels() {
                    if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                        continue;
                    }
                    let (x, y) = (x as usize, y as usize);
                    let p = y * w + x;
                    if !lines.ok[p] {
                        continue;
                    }
                    let tv = t.unwrap_or(dense[p][0]);
                    let (b, d) = (lines.base[p], lines.dir[p]);
                    let (qx, qy) = (b[0] + tv * d[0], b[1] + tv * d[1]);
                    if !dst.inside(qx, qy) {
                        continue;
                    }
                    let wt = (1.0 - (x as f32 - cx as f32).abs() / sp as f32)
                        * (1.0 - (y as f32 - cy as f32).abs() / sp as f32);
                    c += wt * robust(dst.sample(qx, qy).v - src.value.values[p]);
                    n += wt;
                }
                if n > 0.06 * (sp * sp) as f32 {
                    c / n
                } else {
                    f32::INFINITY
                }
            };
            let current = block(None);
            let c = j * nx + i;
            let (a, b) = (lo[c] - 2.0, hi[c] + 2.0);
            let steps = ((b - a).ceil() as usize).min(512);
            let mut best = (current, out.0[0]);
            for step in 0..=steps {
                let t = a + step as f32;
                let v = block(Some(t));
                if v < best.0 {
                    best = (v, t);
                }
            }
            if best.0 < 0.9 * current && (best.1 - out.0[0]).abs() > 1.0 {
                *out = ([best.1], 1);
            }
        }
    });
    for (k, (v, m)) in jobs.into_iter().enumerate() {
        new[k] = v;
        moved[k] = m;
    }
    grid.values = new;
    moved.iter().filter(|m| **m > 0).count()
}

/// The line parameters of a level's control points from a full-resolution free-motion field.
fn initial_grid(
    flow: &FlowField,
    f_level: &DMat3,
    level: usize,
    w: usize,
    h: usize,
    s: usize,
) -> Grid<1> {
    let mut g: Grid<1> = Grid::zeros(w, h, s);
    let scale = (1u64 << level) as f32;
    for j in 0..g.ny {
        for i in 0..g.nx {
            let (x, y) = (i as f32 * s as f32 + 0.5, j as f32 * s as f32 + 0.5);
            let u = flow.sample(x * scale, y * scale);
            let (tx, ty) = (x + u[0] / scale, y + u[1] / scale);
            let t = match line_at(f_level, x as f64, y as f64) {
                Some((b, d)) => (tx as f64 - b[0]) * d[0] + (ty as f64 - b[1]) * d[1],
                None => 0.0,
            };
            g.values[j * g.nx + i] = [t as f32];
        }
    }
    g
}

/// Per pixel, the structure measure along the epipolar direction: the box mean of
/// `(grad . d)^2`.
fn line_texture(c: &Channel, lines: &Lines, r: usize) -> Vec<f32> {
    let (w, h) = (c.width(), c.height());
    let g: Vec<f32> = (0..w * h)
        .map(|i| {
            let d = lines.dir[i];
            let v = c.gx[i] * d[0] + c.gy[i] * d[1];
            v * v
        })
        .collect();
    super::flow::box_filter(&g, w, h, r)
}

/// Runs the constrained pass in both directions (`f` maps image 1 to lines in image 2; the
/// backward direction uses `F^T`) on the finest `levels = (count, search_radius)` levels
/// (with the discrete search of that radius at each), starting from the free fields; returns
/// the new fields and the per-level timings.
pub(crate) fn refine_along_lines(
    pyr: &Pyramids,
    f: &DMat3,
    forward: &FlowField,
    backward: &FlowField,
    (levels, search_radius): (usize, usize),
    s: &FlowSettings,
    on_level: &dyn Fn(usize),
) -> (FlowField, FlowField, Vec<LevelTiming>) {
    let top = levels.clamp(1, pyr.levels()) - 1;
    let ft = f.transpose();
    let solve = s.solve();
    let mut grids: Option<(Grid<1>, Grid<1>)> = None;
    let mut timings = Vec::new();
    let mut last_lines = None;
    for level in (0..=top).rev() {
        let start = Instant::now();
        let (c1, c2) = (&pyr.one[level], &pyr.two[level]);
        let (f1, f2) = (level_fundamental(f, level), level_fundamental(&ft, level));
        let (mut g1, mut g2) = match grids.take() {
            Some((a, b)) => (
                a.refined(c1.width(), c1.height(), s.spacing, 2.0),
                b.refined(c2.width(), c2.height(), s.spacing, 2.0),
            ),
            None => (
                initial_grid(forward, &f1, level, c1.width(), c1.height(), s.spacing),
                initial_grid(backward, &f2, level, c2.width(), c2.height(), s.spacing),
            ),
        };
        let l1 = Lines::new(&f1, c1.width(), c1.height());
        let l2 = Lines::new(&f2, c2.width(), c2.height());
        let e1 = edge_weights(&pyr.luma1[level], g1.nx, g1.ny, g1.spacing, s.edge_kappa);
        let e2 = edge_weights(&pyr.luma2[level], g2.nx, g2.ny, g2.spacing, s.edge_kappa);
        let mut sa = optimise(&mut g1, &line_model(c1, c2, &l1), &solve, &e1);
        let mut sb = optimise(&mut g2, &line_model(c2, c1, &l2), &solve, &e2);
        if search_radius > 0 {
            if discrete_search(&mut g1, c1, c2, &l1, s, search_radius) > 0 {
                sa = optimise(&mut g1, &line_model(c1, c2, &l1), &solve, &e1);
            }
            if discrete_search(&mut g2, c2, c1, &l2, s, search_radius) > 0 {
                sb = optimise(&mut g2, &line_model(c2, c1, &l2), &solve, &e2);
            }
        }
        timings.push(LevelTiming {
            pass: 1,
            level,
            width: c1.width(),
            height: c1.height(),
            control_points: g1.values.len(),
            seconds: start.elapsed().as_secs_f64(),
            accepted: sa.accepted + sb.accepted,
            cost_per_pixel: sa.final_cost / sa.valid_pixels.max(1) as f64,
        });
        grids = Some((g1, g2));
        last_lines = Some((l1, l2));
        on_level(level);
    }
    let (Some((g1, g2)), Some((l1, l2))) = (grids, last_lines) else {
        return (forward.clone(), backward.clone(), timings);
    };
    let (c1, c2) = (&pyr.one[0], &pyr.two[0]);
    let dense = |g: &Grid<1>, lines: &Lines| -> Vec<[f32; 2]> {
        g.dense()
            .iter()
            .enumerate()
            .map(|(i, t)| lines.flow(i, t[0]))
            .collect()
    };
    let (d1, d2) = (dense(&g1, &l1), dense(&g2, &l2));
    let r1 = residuals(&g1, &line_model(c1, c2, &l1));
    let r2 = residuals(&g2, &line_model(c2, c1, &l2));
    let radius = (s.spacing / 2).max(2);
    let (t1, t2) = (line_texture(c1, &l1, radius), line_texture(c2, &l2, radius));
    let o2 = FlowField::raw(d2.clone(), c2.width(), c2.height());
    let o1 = FlowField::raw(d1.clone(), c1.width(), c1.height());
    let fwd = finish(d1, &o2, &r1, &t1, (c1.width(), c1.height()), s);
    let bwd = finish(d2, &o1, &r2, &t2, (c2.width(), c2.height()), s);
    (fwd, bwd, timings)
}
