//! The cell splat of the z-buffer transfer (see [`TransferSettings::splat_cells`]): each
//! reference cell on one surface that the view magnifies is drawn over the target pixel centres
//! its image covers. [`SplatJob::row_cells`] sets up a whole row's cells in one vectorised pass;
//! [`SplatJob::splat_cell`] is the plain per-sample set-up it is tested against.

use crate::cpu;
use crate::frame::NO_LAYER;

use super::*;

impl SplatJob<'_> {
    cpu::dispatch! {
        /// Sets up the cells of reference row `y` (see `SplatJob::row_cells_body`).
        pub(super) fn row_cells / row_cells_wide = row_cells_body(&self, y: u32, s: &mut SplatScratch)
    }

    /// Sets up, after [`SplatJob::row`], the cell of every pixel of reference row `y` that
    /// [`SplatJob::splat_cell`] would splat, in one branch-free pass over the row that
    /// vectorises: the surface test of its four corners, the Jacobian at the landing point,
    /// its inverse and the target pixels the cell's image can hold (`s.ck`, `s.cx0..`), the
    /// same arithmetic in the same order as [`SplatJob::splat_cell`], so both give the same
    /// bits; a pixel whose cell is not splatted gets `s.cx1 = i32::MIN`. What is left per cell
    /// is its pixel loop ([`SplatJob::cell_pixels`]).
    #[allow(clippy::manual_clamp)]
    #[inline(always)]
    pub(super) fn row_cells_body(&self, y: u32, s: &mut SplatScratch) {
        let f = self.frame;
        let (w, h) = (f.width() as usize, f.height() as usize);
        let y = y as usize;
        let cx1 = &mut s.cx1[..w];
        // Cells reach to the next row and column: none starts in the last row or column.
        cx1.fill(i32::MIN);
        if y + 1 >= h || w < 2 {
            return;
        }
        let (Some(dd), Some(ll)) = (
            f.depth.get(y * w..(y + 2) * w),
            f.layer.get(y * w..(y + 2) * w),
        ) else {
            return;
        };
        let (d0, d1) = dd.split_at(w);
        let (l0, l1) = ll.split_at(w);
        let n = w - 1;
        // The corners of pixel k's cell: itself, right, below, below right.
        let (dc, dr, db, dbr) = (&d0[..n], &d0[1..n + 1], &d1[..n], &d1[1..n + 1]);
        let (lc, lr, lb, lbr) = (&l0[..n], &l0[1..n + 1], &l1[..n], &l1[1..n + 1]);
        let (tis, zs, txs, tys, wxys) =
            (&s.ti[..n], &s.z[..n], &s.tx[..n], &s.ty[..n], &s.wxy[..n]);
        let [k00s, k01s, k10s, k11s] = &mut s.ck;
        let (k00s, k01s, k10s, k11s) = (
            &mut k00s[..n],
            &mut k01s[..n],
            &mut k10s[..n],
            &mut k11s[..n],
        );
        let (cx0, cx1) = (&mut s.cx0[..n], &mut cx1[..n]);
        let (cy0, cy1) = (&mut s.cy0[..n], &mut s.cy1[..n]);
        let k = &self.kernel;
        let tolerance = self.tolerance;
        let tw = self.target.width as i32;
        // Plain comparisons, as in `splat_cell`.
        let lo = |a: f32, b: f32| if a < b { a } else { b };
        let hi = |a: f32, b: f32| if a > b { a } else { b };
        for i in 0..n {
            let (layer, depth) = (lc[i], dc[i]);
            let tol = tolerance * depth;
            let same = (lc[i] == layer) & (lr[i] == layer) & (lb[i] == layer) & (lbr[i] == layer);
            let near = ((dc[i] - depth).abs() <= tol)
                & ((dr[i] - depth).abs() <= tol)
                & ((db[i] - depth).abs() <= tol)
                & ((dbr[i] - depth).abs() <= tol);
            let (mx, my, hz) = (txs[i], tys[i], zs[i]);
            let [a00, a10, a01, a11] = k.jacobian(mx, my, depth / hz);
            let det = a00 * a11 - a01 * a10;
            let stretch = hi(hi(a00.abs(), a01.abs()), hi(a10.abs(), a11.abs()));
            let ok = (wxys[i] >> 31 != 0)
                & (tis[i] != u32::MAX)
                & same
                & near
                & (hz > 0.0)
                & (det > 0.0)
                & (stretch <= CELL_MAX_STRETCH);
            let idet = 1.0 / det;
            k00s[i] = a11 * idet;
            k01s[i] = -a01 * idet;
            k10s[i] = -a10 * idet;
            k11s[i] = a00 * idet;
            let (x_lo, x_hi) = (
                mx + lo(a00, 0.0) + lo(a01, 0.0),
                mx + hi(a00, 0.0) + hi(a01, 0.0),
            );
            let (y_lo, y_hi) = (
                my + lo(a10, 0.0) + lo(a11, 0.0),
                my + hi(a10, 0.0) + hi(a11, 0.0),
            );
            cx0[i] = ceil_i32(x_lo - 0.5).max(0);
            let px1 = ceil_i32(x_hi - 0.5).min(tw);
            cx1[i] = if ok { px1 } else { i32::MIN };
            cy0[i] = ceil_i32(y_lo - 0.5);
            cy1[i] = ceil_i32(y_hi - 0.5);
        }
    }

    /// Splats the cell of reference pixel `(x, y)` (its square to the next column and row, see
    /// [`TransferSettings::splat_cells`]) into the band's pixels: every target pixel centre `p`
    /// whose preimage `u = (x, y) + 1/2 + J^-1 (p - m)` lies in the cell gets the cell's bilinear
    /// colour at `u`, where the sample's key wins the depth test (all four corners on the
    /// sample's surface, else nothing is splatted). `J` is the transfer's Jacobian at the sample
    /// at its depth, as for the sample's own pixel.
    #[inline(never)]
    pub(super) fn splat_cell(
        &self,
        x: usize,
        y: usize,
        [mx, my, hz]: [f32; 3],
        out: BandPixels<'_>,
    ) {
        let f = self.frame;
        let (w, h) = (f.width() as usize, f.height() as usize);
        if x + 1 >= w || y + 1 >= h {
            return;
        }
        let i = y * w + x;
        let (Some(l), Some(d)) = (f.layer.get(i..i + w + 2), f.depth.get(i..i + w + 2)) else {
            return;
        };
        let (layer, depth) = (l[0], d[0]);
        let tol = self.tolerance * depth;
        if !cell_on_surface(l, d, w, layer, depth, tol) || !(hz > 0.0) {
            return;
        }
        let k = &self.kernel;
        // J at fixed depth where the row pass found the sample lands.
        let [a00, a10, a01, a11] = k.jacobian(mx, my, depth / hz);
        let det = a00 * a11 - a01 * a10;
        // Plain comparisons: no NaN can reach here but `f32::min` would still test for it.
        let lo = |a: f32, b: f32| if a < b { a } else { b };
        let hi = |a: f32, b: f32| if a > b { a } else { b };
        let stretch = hi(hi(a00.abs(), a01.abs()), hi(a10.abs(), a11.abs()));
        if !(det > 0.0) || !(stretch <= CELL_MAX_STRETCH) {
            return;
        }
        let idet = 1.0 / det;
        let (k00, k01, k10, k11) = (a11 * idet, -a01 * idet, -a10 * idet, a00 * idet);
        // The target pixels whose centres the cell's image (a parallelogram from m) can hold.
        let (x_lo, x_hi) = (
            mx + lo(a00, 0.0) + lo(a01, 0.0),
            mx + hi(a00, 0.0) + hi(a01, 0.0),
        );
        let (y_lo, y_hi) = (
            my + lo(a10, 0.0) + lo(a11, 0.0),
            my + hi(a10, 0.0) + hi(a11, 0.0),
        );
        let tw = self.target.width as i32;
        let px0 = ceil_i32(x_lo - 0.5).max(0);
        let px1 = ceil_i32(x_hi - 0.5).min(tw);
        let py0 = ceil_i32(y_lo - 0.5).max(out.rows.start as i32);
        let py1 = ceil_i32(y_hi - 0.5).min(out.rows.end as i32);
        self.cell_pixels(
            x,
            y,
            [mx, my, hz],
            [k00, k01, k10, k11],
            [px0, px1, py0, py1],
            out,
        );
    }

    /// The pixel loop of a splatted cell (see [`SplatJob::splat_cell`]): the target pixels of
    /// columns `px0..px1` and rows `py0..py1` (within the band) whose centre's preimage, by the
    /// inverse Jacobian `[k00, k01, k10, k11]` from the landing point `(mx, my)`, lies in the
    /// cell of reference pixel `(x, y)` get its bilinear colour there where the sample wins the
    /// depth test. The caller checked that the cell lies on one surface.
    // Inlined: its arguments then stay in registers (passed in memory, the arrays were
    // stored as scalars and loaded as vectors, which stalls).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn cell_pixels(
        &self,
        x: usize,
        y: usize,
        [mx, my, hz]: [f32; 3],
        [k00, k01, k10, k11]: [f32; 4],
        [px0, px1, py0, py1]: [i32; 4],
        out: BandPixels<'_>,
    ) {
        let f = self.frame;
        let w = f.width() as usize;
        let i = y * w + x;
        let (Some(&layer), Some(c)) = (f.layer.get(i), f.color.get(i..i + w + 2)) else {
            return;
        };
        let tw = self.target.width as i32;
        let key = pack_key(hz, x as u32, y as u32);
        let c32 = u32::from_le_bytes;
        let taps = WideTaps::new([c32(c[0]), c32(c[1]), c32(c[w]), c32(c[w + 1])]);
        let lo = out.rows.start * tw as usize;
        let n = out
            .vis
            .len()
            .min(out.colors.len())
            .min(out.depth.len())
            .min(out.layer.len());
        let (vis, colors) = (&mut out.vis[..n], &mut out.colors[..n]);
        let (depths, layers) = (&mut out.depth[..n], &mut out.layer[..n]);
        // The preimage's cell coordinates (a, b) step by K's first column along a target row.
        let mut qy = py0 as f32 + 0.5 - my;
        let qx = px0 as f32 + 0.5 - mx;
        for py in py0..py1 {
            let row = (py as usize * tw as usize).wrapping_sub(lo);
            let (mut a, mut b) = (k00 * qx + k01 * qy, k10 * qx + k11 * qy);
            for px in px0..px1 {
                let t = row.wrapping_add(px as usize);
                let inside = (0.0..1.0).contains(&a) && (0.0..1.0).contains(&b);
                if inside && t < n && (layers[t] == NO_LAYER || key < vis[t]) {
                    let (wx, wy) = (round_small(a * 256.0) as u32, round_small(b * 256.0) as u32);
                    vis[t] = key;
                    colors[t] = blend_wide(taps, wx, wy).to_le_bytes();
                    depths[t] = hz;
                    layers[t] = layer;
                }
                a += k00;
                b += k10;
            }
            qy += 1.0;
        }
    }
}
