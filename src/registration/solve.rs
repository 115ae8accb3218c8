//! Levenberg–Marquardt on a spline field: the robust data term of every pixel (brightness
//! constancy through a warp) plus a robust first-order smoothness term between neighbouring
//! control points, linearised in the control values and solved by preconditioned conjugate
//! gradients.
//!
//! The field has `D` unknowns per control point: `D = 2` for free 2-D motion, `D = 1` for motion
//! along known epipolar lines. The pixel model is a closure that, for pixel `(x, y)` of the level
//! and its interpolated field value `v`, returns the residual `r` and its derivative `J = dr/dv`
//! (or nothing where the warped point leaves the other image). Robust costs enter through
//! iteratively reweighted least squares: each pixel's weight is `rho'(r) / r` at the current
//! estimate, and a step is kept only when the true robust cost goes down.
//!
//! The normal equations couple each control point with its eight neighbours. They are built per
//! cell first (each cell's pixels touch exactly its four corners, so cells are independent and
//! are accumulated in parallel bands) and then gathered per control point, again in parallel.

use serde::{Deserialize, Serialize};

use super::image::par_rows;
use super::spline::{Grid, weight_table};

/// A robust penalty `rho(r)` with scale `sigma`; its IRLS weight is `rho'(r) / r`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Robust {
    /// `r^2` (no robustness).
    Quadratic,
    /// Huber: quadratic up to `sigma`, linear beyond.
    Huber,
    /// Charbonnier, `2 sigma^2 (sqrt(1 + (r / sigma)^2) - 1)`: a smooth L1.
    Charbonnier,
    /// Geman–McClure, `r^2 / (1 + (r / sigma)^2)`: redescending, large residuals (occlusions)
    /// cost at most `sigma^2`.
    GemanMcClure,
}

impl Robust {
    /// The penalty of `r` (`r^2` near zero for every kind).
    #[inline(always)]
    pub fn cost(self, r: f32, sigma: f32) -> f32 {
        let q = r * r;
        match self {
            Robust::Quadratic => q,
            Robust::Huber => {
                let a = r.abs();
                if a <= sigma {
                    q
                } else {
                    sigma * (2.0 * a - sigma)
                }
            }
            Robust::Charbonnier => 2.0 * sigma * sigma * ((1.0 + q / (sigma * sigma)).sqrt() - 1.0),
            Robust::GemanMcClure => q / (1.0 + q / (sigma * sigma)),
        }
    }

    /// The IRLS weight `rho'(r) / (2 r)` (1 near zero).
    #[inline(always)]
    pub fn weight(self, r: f32, sigma: f32) -> f32 {
        match self {
            Robust::Quadratic => 1.0,
            Robust::Huber => {
                let a = r.abs();
                if a <= sigma { 1.0 } else { sigma / a }
            }
            Robust::Charbonnier => 1.0 / (1.0 + r * r / (sigma * sigma)).sqrt(),
            Robust::GemanMcClure => {
                let d = 1.0 + r * r / (sigma * sigma);
                1.0 / (d * d)
            }
        }
    }
}

/// Parameters of one level's optimisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveSettings {
    /// Penalty on the data residuals.
    pub robust: Robust,
    /// Scale of the data penalty (intensity units).
    pub sigma: f32,
    /// Weight of the smoothness term per grid edge, relative to one pixel's data term.
    pub lambda: f32,
    /// Penalty on control-point differences.
    pub smooth_robust: Robust,
    /// Scale of the smoothness penalty (pixels of the level).
    pub smooth_sigma: f32,
    /// Outer (linearisation) iterations.
    pub iterations: usize,
    /// Conjugate-gradient iterations per linear solve at most.
    pub cg_iterations: usize,
    /// Largest change of a control value per step (pixels of the level).
    pub max_step: f32,
}

/// What one level's optimisation did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SolveStats {
    /// Robust cost at the start.
    pub initial_cost: f64,
    /// Robust cost at the end.
    pub final_cost: f64,
    /// Steps taken.
    pub accepted: usize,
    /// Steps rejected (the damping was raised).
    pub rejected: usize,
    /// Pixels with a valid warp at the end.
    pub valid_pixels: usize,
}

/// Accumulated normal-equation terms of one cell: `m[pair(k, l)] = sum w_k w_l psi J J^T`
/// (`k <= l` corners), `b[k] = sum w_k psi J r`.
#[derive(Clone, Copy, Debug)]
struct Cell<const D: usize> {
    m: [[[f32; D]; D]; 10],
    b: [[f32; D]; 4],
    cost: f32,
    valid: u32,
}

impl<const D: usize> Default for Cell<D> {
    fn default() -> Self {
        Cell {
            m: [[[0.0; D]; D]; 10],
            b: [[0.0; D]; 4],
            cost: 0.0,
            valid: 0,
        }
    }
}

/// Index of the corner pair `k <= l` (corners 0 = (0,0), 1 = (1,0), 2 = (0,1), 3 = (1,1)).
const PAIR: [[usize; 4]; 4] = [[0, 1, 2, 3], [1, 4, 5, 6], [2, 5, 7, 8], [3, 6, 8, 9]];
const CORNER: [(isize, isize); 4] = [(0, 0), (1, 0), (0, 1), (1, 1)];

/// A `D x D` block of the normal equations.
type Block<const D: usize> = [[f32; D]; D];

/// The normal equations gathered per control point: nine `D x D` blocks (neighbour offsets
/// `(di, dj)` at index `(dj + 1) * 3 + di + 1`) and the gradient.
struct System<const D: usize> {
    blocks: Vec<[Block<D>; 9]>,
    rhs: Vec<[f32; D]>,
    data_cost: f64,
    valid: usize,
}

/// The data term of every cell at the field `grid`.
fn accumulate_cells<const D: usize, M>(grid: &Grid<D>, model: &M, s: &SolveSettings) -> Vec<Cell<D>>
where
    M: Fn(usize, usize, [f32; D]) -> Option<(f32, [f32; D])> + Sync,
{
    let (cx, cy) = (grid.cells_x(), grid.cells_y());
    let sp = grid.spacing;
    let table = weight_table(sp);
    let mut cells = vec![Cell::<D>::default(); cx * cy];
    par_rows(&mut cells, cx, |row0, band| {
        for (k, cell) in band.iter_mut().enumerate() {
            let (ci, cj) = (k % cx, row0 + k / cx);
            let base = cj * grid.nx + ci;
            let corners = [
                grid.values[base],
                grid.values[base + 1],
                grid.values[base + grid.nx],
                grid.values[base + grid.nx + 1],
            ];
            let (x0, y0) = (ci * sp, cj * sp);
            let (x1, y1) = ((x0 + sp).min(grid.width), (y0 + sp).min(grid.height));
            for y in y0..y1 {
                let (wy0, wy1) = table[y - y0];
                for x in x0..x1 {
                    let (wx0, wx1) = table[x - x0];
                    let w = [wx0 * wy0, wx1 * wy0, wx0 * wy1, wx1 * wy1];
                    let mut v = [0.0f32; D];
                    for (c, wc) in corners.iter().zip(w) {
                        for d in 0..D {
                            v[d] += wc * c[d];
                        }
                    }
                    let Some((r, j)) = model(x, y, v) else {
                        continue;
                    };
                    let psi = s.robust.weight(r, s.sigma);
                    cell.cost += s.robust.cost(r, s.sigma);
                    cell.valid += 1;
                    let mut jj = [[0.0f32; D]; D];
                    for a in 0..D {
                        for b in 0..D {
                            jj[a][b] = psi * j[a] * j[b];
                        }
                    }
                    for k in 0..4 {
                        for d in 0..D {
                            cell.b[k][d] += w[k] * psi * j[d] * r;
                        }
                        for l in k..4 {
                            let ww = w[k] * w[l];
                            let m = &mut cell.m[PAIR[k][l]];
                            for a in 0..D {
                                for b in 0..D {
                                    m[a][b] += ww * jj[a][b];
                                }
                            }
                        }
                    }
                }
            }
        }
    });
    cells
}

/// Gathers the cells into per-control-point blocks and adds the smoothness term at `grid`;
/// returns the system and the smoothness cost.
fn gather<const D: usize>(
    grid: &Grid<D>,
    cells: &[Cell<D>],
    s: &SolveSettings,
    edges: &[[f32; 2]],
) -> (System<D>, f64) {
    let (nx, ny) = (grid.nx, grid.ny);
    let (cx, cy) = (grid.cells_x(), grid.cells_y());
    let mut blocks = vec![[[[0.0f32; D]; D]; 9]; nx * ny];
    let mut rhs = vec![[0.0f32; D]; nx * ny];
    let mut data_cost = 0.0f64;
    let mut valid = 0usize;
    for c in cells {
        data_cost += c.cost as f64;
        valid += c.valid as usize;
    }
    // Per control point: the four cells around it, as corner k of each.
    let mut pairs: Vec<([Block<D>; 9], [f32; D])> = vec![([[[0.0; D]; D]; 9], [0.0; D]); nx * ny];
    par_rows(&mut pairs, nx, |row0, band| {
        for (n, (blk, r)) in band.iter_mut().enumerate() {
            let (i, j) = ((n % nx) as isize, (row0 + n / nx) as isize);
            for (k, &(ox, oy)) in CORNER.iter().enumerate() {
                // The cell that has this control point as corner k.
                let (ci, cj) = (i - ox, j - oy);
                if ci < 0 || cj < 0 || ci >= cx as isize || cj >= cy as isize {
                    continue;
                }
                let cell = &cells[cj as usize * cx + ci as usize];
                for d in 0..D {
                    r[d] += cell.b[k][d];
                }
                for (l, &(lx, ly)) in CORNER.iter().enumerate() {
                    let (di, dj) = (lx - ox, ly - oy);
                    let idx = ((dj + 1) * 3 + di + 1) as usize;
                    let m = &cell.m[PAIR[k.min(l)][k.max(l)]];
                    for a in 0..D {
                        for b in 0..D {
                            blk[idx][a][b] += m[a][b];
                        }
                    }
                }
            }
        }
    });
    for (n, (b, r)) in pairs.into_iter().enumerate() {
        blocks[n] = b;
        rhs[n] = r;
    }
    // Smoothness: lambda * rho_s(|v_c - v_d|) on every horizontal and vertical grid edge.
    let mut smooth_cost = 0.0f64;
    let v = &grid.values;
    for j in 0..ny {
        for i in 0..nx {
            let c = j * nx + i;
            for (e, (di, dj)) in [(1usize, 0usize), (0, 1)].into_iter().enumerate() {
                let (ii, jj) = (i + di, j + dj);
                if ii >= nx || jj >= ny {
                    continue;
                }
                let d = jj * nx + ii;
                let mut diff = [0.0f32; D];
                let mut q = 0.0f32;
                for a in 0..D {
                    diff[a] = v[c][a] - v[d][a];
                    q += diff[a] * diff[a];
                }
                let len = q.sqrt();
                let lambda = s.lambda * edges.get(c).map_or(1.0, |w| w[e]);
                smooth_cost += (lambda * s.smooth_robust.cost(len, s.smooth_sigma)) as f64;
                let wgt = lambda * s.smooth_robust.weight(len, s.smooth_sigma);
                let (fwd, back) = ((dj * 3 + di + 4), (4 - dj * 3 - di));
                for a in 0..D {
                    blocks[c][4][a][a] += wgt;
                    blocks[d][4][a][a] += wgt;
                    blocks[c][fwd][a][a] -= wgt;
                    blocks[d][back][a][a] -= wgt;
                    rhs[c][a] += wgt * diff[a];
                    rhs[d][a] -= wgt * diff[a];
                }
            }
        }
    }
    (
        System {
            blocks,
            rhs,
            data_cost,
            valid,
        },
        smooth_cost,
    )
}

/// `y = (H + mu diag(H)) x` for the gathered system.
fn apply<const D: usize>(sys: &System<D>, nx: usize, mu: f32, x: &[[f32; D]], y: &mut [[f32; D]]) {
    let ny = x.len() / nx;
    par_rows(y, nx, |row0, band| {
        for (n, out) in band.iter_mut().enumerate() {
            let (i, j) = (n % nx, row0 + n / nx);
            let c = j * nx + i;
            let blk = &sys.blocks[c];
            let mut acc = [0.0f32; D];
            for dj in 0..3usize {
                let jj = j as isize + dj as isize - 1;
                if jj < 0 || jj >= ny as isize {
                    continue;
                }
                for di in 0..3usize {
                    let ii = i as isize + di as isize - 1;
                    if ii < 0 || ii >= nx as isize {
                        continue;
                    }
                    let xv = &x[jj as usize * nx + ii as usize];
                    let m = &blk[dj * 3 + di];
                    for a in 0..D {
                        for b in 0..D {
                            acc[a] += m[a][b] * xv[b];
                        }
                    }
                }
            }
            for a in 0..D {
                acc[a] += mu * blk[4][a][a] * x[c][a];
            }
            *out = acc;
        }
    });
}

/// Inverse of a small symmetric block (`D` is 1 or 2), with a floor on the diagonal.
fn invert<const D: usize>(m: &[[f32; D]; D], mu: f32) -> [[f32; D]; D] {
    let mut out = [[0.0f32; D]; D];
    if D == 1 {
        let a = m[0][0] * (1.0 + mu) + 1e-6;
        out[0][0] = 1.0 / a;
    } else if D == 2 {
        let a = m[0][0] * (1.0 + mu) + 1e-6;
        let d = m[1][1] * (1.0 + mu) + 1e-6;
        let b = m[0][1];
        let det = a * d - b * b;
        if det.abs() > 1e-12 * a * d {
            out[0][0] = d / det;
            out[1][1] = a / det;
            out[0][1] = -b / det;
            out[1][0] = -b / det;
        } else {
            out[0][0] = 1.0 / a;
            out[1][1] = 1.0 / d;
        }
    }
    out
}

fn dot<const D: usize>(a: &[[f32; D]], b: &[[f32; D]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (0..D).map(|k| x[k] as f64 * y[k] as f64).sum::<f64>())
        .sum()
}

/// Solves `(H + mu diag H) delta = -rhs` by block-Jacobi preconditioned conjugate gradients.
fn solve<const D: usize>(sys: &System<D>, nx: usize, mu: f32, iterations: usize) -> Vec<[f32; D]> {
    let n = sys.rhs.len();
    let pre: Vec<[[f32; D]; D]> = sys.blocks.iter().map(|b| invert(&b[4], mu)).collect();
    let precondition = |r: &[[f32; D]], z: &mut [[f32; D]]| {
        for ((zi, ri), p) in z.iter_mut().zip(r).zip(&pre) {
            for a in 0..D {
                zi[a] = (0..D).map(|b| p[a][b] * ri[b]).sum();
            }
        }
    };
    let mut x = vec![[0.0f32; D]; n];
    let mut r: Vec<[f32; D]> = sys.rhs.iter().map(|v| v.map(|c| -c)).collect();
    let mut z = vec![[0.0f32; D]; n];
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut q = vec![[0.0f32; D]; n];
    let mut rz = dot(&r, &z);
    let r0 = dot(&r, &r).sqrt();
    if !(r0 > 0.0) {
        return x;
    }
    for _ in 0..iterations {
        apply(sys, nx, mu, &p, &mut q);
        let pq = dot(&p, &q);
        if !(pq > 0.0) {
            break;
        }
        let alpha = (rz / pq) as f32;
        for k in 0..n {
            for a in 0..D {
                x[k][a] += alpha * p[k][a];
                r[k][a] -= alpha * q[k][a];
            }
        }
        if dot(&r, &r).sqrt() < 1e-3 * r0 {
            break;
        }
        precondition(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = (rz_new / rz) as f32;
        rz = rz_new;
        for k in 0..n {
            for a in 0..D {
                p[k][a] = z[k][a] + beta * p[k][a];
            }
        }
    }
    x
}

/// Minimises the robust data + smoothness cost over the control values of `grid` by
/// Levenberg–Marquardt (steps kept only when the robust cost decreases). `edges` scales the
/// smoothness weight of the edges from each control point to its right and lower neighbour
/// (empty: all 1).
pub fn optimise<const D: usize, M>(
    grid: &mut Grid<D>,
    model: &M,
    s: &SolveSettings,
    edges: &[[f32; 2]],
) -> SolveStats
where
    M: Fn(usize, usize, [f32; D]) -> Option<(f32, [f32; D])> + Sync,
{
    let cells = accumulate_cells(grid, model, s);
    let (mut sys, smooth) = gather(grid, &cells, s, edges);
    let mut cost = sys.data_cost + smooth;
    let mut stats = SolveStats {
        initial_cost: cost,
        final_cost: cost,
        ..SolveStats::default()
    };
    let mut mu = 1e-3f32;
    let mut outer = 0;
    while outer < s.iterations {
        outer += 1;
        let delta = solve(&sys, grid.nx, mu, s.cg_iterations);
        let mut trial = grid.clone();
        for (v, d) in trial.values.iter_mut().zip(&delta) {
            for a in 0..D {
                v[a] += d[a].clamp(-s.max_step, s.max_step);
            }
        }
        let cells = accumulate_cells(&trial, model, s);
        let (tsys, tsmooth) = gather(&trial, &cells, s, edges);
        let tcost = tsys.data_cost + tsmooth;
        // Pixels leaving the image lower the cost for free: require the valid count to hold.
        if tcost < cost && tsys.valid + tsys.valid / 50 >= sys.valid {
            let gain = cost - tcost;
            *grid = trial;
            sys = tsys;
            cost = tcost;
            mu = (mu * 0.3).max(1e-4);
            stats.accepted += 1;
            if gain < 1e-4 * cost {
                break;
            }
        } else {
            mu *= 10.0;
            stats.rejected += 1;
            if mu > 1e4 {
                break;
            }
        }
    }
    stats.final_cost = cost;
    stats.valid_pixels = sys.valid;
    stats
}

/// Per pixel, the residual at the field (NaN where the model gives none).
pub fn residuals<const D: usize, M>(grid: &Grid<D>, model: &M) -> Vec<f32>
where
    M: Fn(usize, usize, [f32; D]) -> Option<(f32, [f32; D])> + Sync,
{
    let dense = grid.dense();
    let w = grid.width;
    let mut out = vec![f32::NAN; dense.len()];
    par_rows(&mut out, w, |row0, band| {
        for (k, o) in band.iter_mut().enumerate() {
            let (x, y) = (k % w, row0 + k / w);
            if let Some((r, _)) = model(x, y, dense[y * w + x]) {
                *o = r;
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robust_weights_are_the_derivative_over_twice_r() {
        for kind in [
            Robust::Quadratic,
            Robust::Huber,
            Robust::Charbonnier,
            Robust::GemanMcClure,
        ] {
            for r in [0.1f32, 0.7, 2.5, 9.0] {
                let h = 1e-3;
                let d = (kind.cost(r + h, 2.0) - kind.cost(r - h, 2.0)) / (2.0 * h);
                let w = kind.weight(r, 2.0);
                assert!(
                    (d / (2.0 * r) - w).abs() < 2e-3,
                    "{kind:?} {r}: {} vs {w}",
                    d / (2.0 * r)
                );
            }
        }
    }

    #[test]
    fn recovers_a_smooth_1d_field_from_linear_observations() {
        // Pixel model r = v - target(x, y) with J = 1: the minimiser with a tiny smoothness
        // weight is the least-squares fit of the bilinear spline to the targets, and for an
        // affine target that is exact.
        let want = |x: f32, y: f32| 0.05 * x - 0.03 * y + 1.0;
        // The field is evaluated at pixel centres, (x + 0.5, y + 0.5).
        let model = |x: usize, y: usize, v: [f32; 1]| {
            Some((v[0] - want(x as f32 + 0.5, y as f32 + 0.5), [1.0]))
        };
        let mut g: Grid<1> = Grid::zeros(40, 30, 5);
        let s = SolveSettings {
            robust: Robust::Quadratic,
            sigma: 1.0,
            lambda: 1e-4,
            smooth_robust: Robust::Quadratic,
            smooth_sigma: 1.0,
            iterations: 10,
            cg_iterations: 500,
            max_step: 100.0,
        };
        let st = optimise(&mut g, &model, &s, &[]);
        assert!(st.final_cost < 1e-3 * st.initial_cost, "{st:?}");
        let got = g.eval(20.5, 10.5);
        assert!((got[0] - want(20.5, 10.5)).abs() < 1e-3, "{got:?}");
    }
}
