//! The spline motion field of Szeliski & Coughlan: displacements stored at control points on a
//! regular grid and interpolated bilinearly in between (the tensor-product linear B-spline), so
//! each pixel's motion is a fixed linear combination of its cell's four control points.
//!
//! Control point `(i, j)` sits on the centre of pixel `(i s, j s)` of its level, `s` the
//! spacing; pixel `(x, y)` lies in cell `(x / s, y / s)` with weights from `(x mod s) / s` and
//! `(y mod s) / s`, the same for every cell, so they are tabulated once.

/// A field of `D`-dimensional values at the control points of one pyramid level.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<const D: usize> {
    /// Control spacing in pixels of the level.
    pub spacing: usize,
    /// Image width the grid covers.
    pub width: usize,
    /// Image height the grid covers.
    pub height: usize,
    /// Control points per row.
    pub nx: usize,
    /// Control rows.
    pub ny: usize,
    /// Row-major control values.
    pub values: Vec<[f32; D]>,
}

/// Per offset inside a cell, the bilinear weight of the cell's left (`.0`) and right (`.1`)
/// control point along one axis.
pub fn weight_table(spacing: usize) -> Vec<(f32, f32)> {
    (0..spacing)
        .map(|k| {
            let a = k as f32 / spacing as f32;
            (1.0 - a, a)
        })
        .collect()
}

impl<const D: usize> Grid<D> {
    /// A zero field covering a `width x height` image with control spacing `spacing` (>= 1).
    pub fn zeros(width: usize, height: usize, spacing: usize) -> Self {
        let spacing = spacing.max(1);
        let nx = (width.max(1) - 1) / spacing + 2;
        let ny = (height.max(1) - 1) / spacing + 2;
        Grid {
            spacing,
            width,
            height,
            nx,
            ny,
            values: vec![[0.0; D]; nx * ny],
        }
    }

    /// Number of cells per row (`nx - 1`).
    pub fn cells_x(&self) -> usize {
        self.nx - 1
    }

    /// Number of cell rows (`ny - 1`).
    pub fn cells_y(&self) -> usize {
        self.ny - 1
    }

    /// The interpolated value at a centre-convention point of the level (clamped to the grid).
    pub fn eval(&self, x: f32, y: f32) -> [f32; D] {
        let s = self.spacing as f32;
        let gx = ((x - 0.5) / s).clamp(0.0, (self.nx - 1) as f32);
        let gy = ((y - 0.5) / s).clamp(0.0, (self.ny - 1) as f32);
        let i = (gx as usize).min(self.nx - 2);
        let j = (gy as usize).min(self.ny - 2);
        let (ax, ay) = (gx - i as f32, gy - j as f32);
        let v = |ii: usize, jj: usize| self.values[jj * self.nx + ii];
        let (a, b, c, d) = (v(i, j), v(i + 1, j), v(i, j + 1), v(i + 1, j + 1));
        let mut out = [0.0; D];
        for k in 0..D {
            out[k] =
                (1.0 - ay) * ((1.0 - ax) * a[k] + ax * b[k]) + ay * ((1.0 - ax) * c[k] + ax * d[k]);
        }
        out
    }

    /// The value at every pixel centre of the level, row-major.
    pub fn dense(&self) -> Vec<[f32; D]> {
        let s = self.spacing;
        let table = weight_table(s);
        let mut out = vec![[0.0; D]; self.width * self.height];
        for y in 0..self.height {
            let (cj, (wy0, wy1)) = (y / s, table[y % s]);
            for x in 0..self.width {
                let (ci, (wx0, wx1)) = (x / s, table[x % s]);
                let base = cj * self.nx + ci;
                let (a, b) = (self.values[base], self.values[base + 1]);
                let (c, d) = (self.values[base + self.nx], self.values[base + self.nx + 1]);
                let o = &mut out[y * self.width + x];
                for k in 0..D {
                    o[k] = wy0 * (wx0 * a[k] + wx1 * b[k]) + wy1 * (wx0 * c[k] + wx1 * d[k]);
                }
            }
        }
        out
    }

    /// A grid for the next finer level (`width x height`, spacing `spacing`) whose field is this
    /// one's scaled by `factor` (2 for displacements measured in level pixels) at the same
    /// scene positions.
    pub fn refined(&self, width: usize, height: usize, spacing: usize, factor: f32) -> Self {
        let mut g = Grid::zeros(width, height, spacing);
        let s = g.spacing as f32;
        for j in 0..g.ny {
            for i in 0..g.nx {
                // The control point's centre on the finer level, then on this one.
                let (x, y) = (i as f32 * s + 0.5, j as f32 * s + 0.5);
                let v = self.eval(0.5 * x, 0.5 * y);
                g.values[j * g.nx + i] = v.map(|c| c * factor);
            }
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_fields_are_reproduced_exactly() {
        // An affine field is in the span of the bilinear basis: dense, eval and refined agree
        // with it everywhere.
        let f = |x: f32, y: f32| [0.25 * x - 0.5 * y + 3.0, 0.1 * x + 0.2 * y - 1.0];
        let mut g: Grid<2> = Grid::zeros(37, 23, 4);
        for j in 0..g.ny {
            for i in 0..g.nx {
                g.values[j * g.nx + i] = f(i as f32 * 4.0 + 0.5, j as f32 * 4.0 + 0.5);
            }
        }
        let d = g.dense();
        for y in 0..23 {
            for x in 0..37 {
                let want = f(x as f32 + 0.5, y as f32 + 0.5);
                let got = d[y * 37 + x];
                assert!((got[0] - want[0]).abs() < 1e-4 && (got[1] - want[1]).abs() < 1e-4);
            }
        }
        // On the finer level the same scene point is at twice the coordinates and the
        // displacement doubles: u'(2p) = 2 u(p).
        let r = g.refined(74, 46, 4, 2.0);
        let e = r.eval(20.5, 30.5);
        let w = f(10.25, 15.25);
        assert!((e[0] - 2.0 * w[0]).abs() < 1e-4 && (e[1] - 2.0 * w[1]).abs() < 1e-4);
    }
}
