//! The forward transfer of a list of references into one frame, and its z-buffer band splat.

use crate::cpu;
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::parallel::{task_count, task_pool};

use super::*;

pub(super) const EMPTY: u64 = u64::MAX;

/// Most bands (tasks) of the z-buffer splat.
pub(super) const MAX_TASKS: usize = 8;

/// The largest number of references one [`ForwardTransfer::run`] merges.
pub const MAX_REFERENCES: usize = u16::MAX as usize;

/// Forward transfer into one target frame, with its reusable buffers.
///
/// Allocated once per view; [`ForwardTransfer::run`] reuses the buffers while the target size is
/// unchanged.
#[derive(Debug, Default)]
pub struct ForwardTransfer {
    /// Per target pixel, the key of the sample that holds it after a run ([`pack_key`],
    /// [`EMPTY`] for none): its depth and where it came from, for [`ForwardTransfer::sample`].
    pub(super) vis: Vec<Slot>,
    /// The visibility slots of a later reference's pass; empty between passes.
    pub(super) next: Vec<Slot>,
    /// Per target pixel, which reference holds it (kept only when a run merges several).
    pub(super) reference: Vec<u16>,
    /// The width of each reference of the last run, to turn a key into a pixel index.
    pub(super) widths: Vec<u32>,
    pub(super) maps: Vec<TransferMap>,
    /// Per band of [`ForwardTransfer::remove_see_through`], its rows and the pixels it uncovers.
    pub(super) see_through: Vec<SeeThroughScratch>,
    /// [`row_bounds`] of each reference (z-buffer only).
    pub(super) bounds: Vec<Vec<[f32; 2]>>,
    pub(super) splat_scratch: Vec<SplatScratch>,
    /// Set up every splatted cell per sample ([`SplatJob::splat_cell`], the plain reference)
    /// instead of by the vectorised row pass ([`SplatJob::row_cells`]); the same bits (tested).
    pub(super) plain_cells: bool,
    /// Merge a later reference's pass over the whole band ([`merge`], the plain reference)
    /// instead of over the pixels its pass reached ([`merge_listed`]); the same bits (tested).
    pub(super) plain_merge: bool,
}

impl ForwardTransfer {
    /// Empty buffers; they grow on the first run.
    pub fn new() -> Self {
        Self::default()
    }

    /// Transfers `views` into `frame` (which keeps its size), `maps[i]` carrying `views[i]` into
    /// the target. Every pixel of `frame` is rewritten: covered ones get colour, target depth
    /// and layer id, the others are cleared.
    pub fn run(
        &mut self,
        frame: &mut Frame,
        views: &[&ReferenceView],
        maps: &[TransferMap],
        settings: &TransferSettings,
    ) -> Result<()> {
        settings.validate()?;
        if views.len() != maps.len() {
            return Err(IbrError::Invalid(format!(
                "{} reference views and {} transfer maps",
                views.len(),
                maps.len()
            )));
        }
        if views.len() > MAX_REFERENCES {
            return Err(IbrError::Invalid(format!(
                "{} reference views given, at most {MAX_REFERENCES} can be merged",
                views.len()
            )));
        }
        for (r, view) in views.iter().enumerate() {
            let f = &view.frame;
            let n = f.width() as usize * f.height() as usize;
            if f.color.len() != n || f.depth.len() != n || f.layer.len() != n {
                return Err(IbrError::Invalid(format!(
                    "reference view {r}: buffers do not match its {}x{} size",
                    f.width(),
                    f.height()
                )));
            }
        }
        let n = frame.len();
        if frame.depth.len() != n || frame.layer.len() != n {
            return Err(IbrError::Invalid(
                "target frame buffers do not match its size".into(),
            ));
        }
        let several = views.len() > 1;
        self.vis.resize(n, EMPTY);
        if several {
            // `next` is empty between passes; a size change refills it.
            if self.next.len() != n {
                self.next.clear();
                self.next.resize(n, EMPTY);
            }
            self.reference.resize(n, 0);
        }
        self.maps.clear();
        self.maps.extend_from_slice(maps);
        self.widths.clear();
        self.widths.extend(views.iter().map(|v| v.frame.width()));
        if views.is_empty() {
            frame.clear();
            self.vis.fill(EMPTY);
            return Ok(());
        }
        let target = Target {
            width: frame.width(),
            height: frame.height(),
        };
        let pass = Pass {
            views,
            maps,
            settings: *settings,
            target,
            plain_cells: self.plain_cells,
            plain_merge: self.plain_merge,
        };
        match settings.order {
            TransferOrder::ZBuffer => {
                self.bounds.resize_with(views.len(), Vec::new);
                for (view, bounds) in views.iter().zip(&mut self.bounds) {
                    row_bounds(view, bounds);
                }
                // A few bands a thread, so that a thread slowed by other work is made up for; not many
                // more, since reference rows near a band border are transferred for both bands.
                let bands = (2 * task_pool().thread_num().max(1))
                    .min(MAX_TASKS)
                    .min(target.height as usize);
                if self.splat_scratch.len() != bands {
                    self.splat_scratch.resize_with(bands, SplatScratch::default);
                }
                let out = TargetBuffers::new(
                    &mut self.vis,
                    &mut self.next,
                    &mut self.reference,
                    several,
                    frame,
                );
                splat_zbuffer(&pass, &self.bounds, out, &mut self.splat_scratch);
            }
            TransferOrder::OcclusionCompatible => {
                if self.splat_scratch.is_empty() {
                    self.splat_scratch.push(SplatScratch::default());
                }
                self.vis.fill(EMPTY);
                for r in 0..views.len() {
                    let out = TargetBuffers::new(
                        &mut self.vis,
                        &mut self.next,
                        &mut self.reference,
                        several,
                        frame,
                    );
                    pass.painter(r, out, &mut self.splat_scratch[0]);
                }
            }
        }
        if settings.see_through_margin > 0.0 {
            self.remove_see_through(frame, settings.see_through_margin);
        }
        Ok(())
    }

    /// Uncovers far samples seen through cracks of a nearer surface (see
    /// [`TransferSettings::see_through_margin`]). Decisions are taken on the frame as the
    /// transfer left it (each band lists its pixels), then applied: one read of the frame and
    /// a write of the few pixels found.
    pub(super) fn remove_see_through(&mut self, frame: &mut Frame, margin: f32) {
        let w = frame.width() as usize;
        let h = frame.height() as usize;
        let n = w * h;
        if frame.depth.len() != n || frame.layer.len() != n || w < 3 || h < 3 {
            return;
        }
        let tasks = task_count(h);
        let per = h.div_ceil(tasks);
        if self.see_through.len() != tasks {
            self.see_through
                .resize_with(tasks, SeeThroughScratch::default);
        }
        let (depth, layer) = (&frame.depth, &frame.layer);
        let keep = 1.0 - margin;
        task_pool().scope(|scope| {
            for (band, scratch) in self.see_through.iter_mut().enumerate() {
                let rows = (band * per).min(h)..((band + 1) * per).min(h);
                scope.spawn(async move { scratch.band(rows, depth, layer, w, keep) });
            }
        });
        for &i in self.see_through.iter().flat_map(|s| &s.found) {
            let i = i as usize;
            if let (Some(l), Some(c), Some(d)) = (
                frame.layer.get_mut(i),
                frame.color.get_mut(i),
                frame.depth.get_mut(i),
            ) {
                *l = NO_LAYER;
                *c = [0; 4];
                *d = 0.0;
            }
        }
    }

    /// The reference sample that target pixel `i` shows after the last run: which of the
    /// references given to [`ForwardTransfer::run`] it came from, and its pixel index in that
    /// reference's buffers. `None` where no sample landed; meaningful only where the
    /// transferred frame is covered (the see-through removal uncovers a few pixels that a
    /// sample had reached).
    #[inline]
    pub fn sample(&self, i: usize) -> Option<(usize, usize)> {
        let (r, x, y) = self.sample_xy(i)?;
        let w = *self.widths.get(r)? as usize;
        Some((r, y as usize * w + x as usize))
    }

    /// [`ForwardTransfer::sample`] with the reference pixel as its column and row.
    #[inline]
    pub(crate) fn sample_xy(&self, i: usize) -> Option<(usize, u32, u32)> {
        let key = *self.vis.get(i)?;
        if key == EMPTY {
            return None;
        }
        let r = if self.widths.len() > 1 {
            *self.reference.get(i)? as usize
        } else {
            0
        };
        let (_, x, y) = unpack_key(key);
        Some((r, x, y))
    }

    /// Prefetches what [`ForwardTransfer::sample`] reads of target pixel `i` (see
    /// [`crate::cpu::prefetch`]).
    #[inline(always)]
    pub(crate) fn prefetch_sample(&self, i: usize) {
        cpu::prefetch(&self.vis, i);
        if self.widths.len() > 1 {
            cpu::prefetch(&self.reference, i);
        }
    }

    /// The number of target pixels of the last run.
    pub(crate) fn target_len(&self) -> usize {
        self.vis.len()
    }

    /// The maps of the last run, in the order of its references.
    pub fn maps(&self) -> &[TransferMap] {
        &self.maps
    }
}

#[derive(Clone, Copy)]
pub(super) struct Target {
    pub(super) width: u32,
    pub(super) height: u32,
}

/// Bits of the column in a packed source position (`y << SOURCE_X_BITS | x`).
pub(super) const SOURCE_X_BITS: u32 = 14;
const _: () = assert!(crate::frame::MAX_DIMENSION <= 1 << SOURCE_X_BITS);

/// The visibility key of a sample: the target depth's `f32` bits (positive floats order like
/// their bits) above the packed source position, so that the smallest key is the nearest
/// sample, and ties go to the lower source position.
#[inline(always)]
pub(super) fn pack_key(z: f32, x: u32, y: u32) -> u64 {
    ((z.to_bits() as u64) << 32) | ((y << SOURCE_X_BITS) | x) as u64
}

/// `(depth, source x, source y)` of a key.
#[inline(always)]
pub(super) fn unpack_key(key: u64) -> (f32, u32, u32) {
    let src = key as u32;
    (
        f32::from_bits((key >> 32) as u32),
        src & ((1 << SOURCE_X_BITS) - 1),
        src >> SOURCE_X_BITS,
    )
}

/// The visibility slots hold, per target pixel, the key of the sample that holds it
/// ([`pack_key`]; [`EMPTY`] for none); the sample's colour goes straight into the target frame
/// (a later reference's sample is only stored where the merge will take it, see [`Prior`]).
/// Each splat task owns the slots and pixels of its band of target rows; 8 bytes a pixel, where
/// a slot that also carried the colour took 12.
pub(super) type Slot = u64;

/// Per-task row buffers of the splat: where each pixel of a reference row lands (target pixel
/// index, depth) and, for the bilinear resampling, the reference cell and weights (`wx | wy <<
/// 16`, in 1/256) of the preimage of that target pixel's centre (structure of arrays, so that
/// the arithmetic vectorises); for the first reference also the colour each pixel gives, where
/// [`SplatJob::row_colors`] could take it on the fast path.
#[derive(Clone, Debug, Default)]
pub(crate) struct SplatScratch {
    pub(super) ti: Vec<u32>,
    pub(super) z: Vec<f32>,
    /// Where the pixel lands (target pixel coordinates), for [`SplatJob::splat_cell`].
    pub(super) tx: Vec<f32>,
    pub(super) ty: Vec<f32>,
    pub(super) x0: Vec<i32>,
    pub(super) y0: Vec<i32>,
    pub(super) wxy: Vec<u32>,
    pub(super) color: Vec<u32>,
    /// Whether `color` holds the pixel's colour (1) or [`SplatJob::color`] must compute it (0).
    pub(super) fast: Vec<u32>,
    /// The pixel's cell as [`SplatJob::row_cells`] set it up: the inverse Jacobian
    /// `[k00, k01, k10, k11]`, and the target pixels its image can hold (columns `cx0..cx1`,
    /// `cx1 = i32::MIN` for no cell; rows `cy0..cy1`, before clipping to a band).
    pub(super) ck: [Vec<f32>; 4],
    pub(super) cx0: Vec<i32>,
    pub(super) cx1: Vec<i32>,
    pub(super) cy0: Vec<i32>,
    pub(super) cy1: Vec<i32>,
    /// The band's pixels whose slot a later reference's pass filled (each once, in the order
    /// reached), for [`merge_listed`].
    pub(super) touched: Vec<u32>,
}

impl SplatScratch {
    pub(super) fn resize(&mut self, w: usize) {
        self.ti.resize(w, u32::MAX);
        self.z.resize(w, 0.0);
        self.tx.resize(w, 0.0);
        self.ty.resize(w, 0.0);
        self.x0.resize(w, 0);
        self.y0.resize(w, 0);
        self.wxy.resize(w, 0);
        self.color.resize(w, 0);
        self.fast.resize(w, 0);
        for k in &mut self.ck {
            k.resize(w, 0.0);
        }
        self.cx0.resize(w, 0);
        self.cx1.resize(w, i32::MIN);
        self.cy0.resize(w, 0);
        self.cy1.resize(w, 0);
    }
}

/// `round(v)` for `|v| < 2^22` by the float's own rounding (adding 1.5 * 2^23 leaves the
/// integer in the mantissa): a bit cast instead of a saturating conversion, so that the row
/// loops vectorise cheaply. Out of that range the result is meaningless but defined.
#[inline(always)]
pub(super) fn round_small(v: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    ((v + MAGIC).to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32)
}

/// What the splat of one reference needs to read.
#[derive(Clone, Copy)]
pub(super) struct SplatJob<'a> {
    pub(super) frame: &'a Frame,
    pub(super) kernel: Kernel,
    pub(super) target: Target,
    pub(super) bilinear: bool,
    /// [`TransferSettings::splat_cells`], for this reference.
    pub(super) cells: bool,
    pub(super) tolerance: f32,
    /// [`row_bounds`] of the reference (z-buffer only).
    pub(super) bounds: &'a [[f32; 2]],
    /// For a later reference, what the earlier ones left in the target.
    pub(super) prior: Option<Prior<'a>>,
    /// Cells set up by [`SplatJob::splat_cell`], the plain reference, instead of
    /// [`SplatJob::row_cells`].
    pub(super) plain_cells: bool,
}

/// The target as the earlier references left it (the rows the splat writes, indexed like its
/// slots): a later reference's sample can only take a pixel that is empty or farther by the
/// merge margin (the rule of [`merge`]), so the splat skips the others before computing their
/// colour.
#[derive(Clone, Copy)]
pub(super) struct Prior<'a> {
    pub(super) depth: &'a [f32],
    pub(super) layer: &'a [LayerId],
    pub(super) keep: f32,
}

impl Prior<'_> {
    /// Whether a sample at target depth `z` can take target pixel `t`.
    #[inline(always)]
    pub(super) fn admits(&self, t: usize, z: f32) -> bool {
        match (self.layer.get(t), self.depth.get(t)) {
            (Some(&l), Some(&d)) => l == NO_LAYER || z < d * self.keep,
            _ => false,
        }
    }
}

impl SplatJob<'_> {
    cpu::dispatch! {
        /// Transfers reference row `y` into `s` (see `SplatJob::row_body`).
        pub(super) fn row / row_wide = row_body(&self, y: u32, s: &mut SplatScratch)
    }

    /// Transfers reference row `y` into `s` (branch-free over the row, so that it vectorises):
    /// the index of the target pixel each pixel lands in (`u32::MAX`: no valid depth, or it does
    /// not land in the target), its target depth, and for bilinear resampling the preimage of
    /// that target pixel's centre, `u = x + J^-1 (p - m)`, as a reference cell `(x0, y0)` with
    /// weights `(wx, wy)` in 1/256. `J` is the Jacobian of the transfer at the landing point `m` at the
    /// pixel's depth: d(h / h_z)/dx with h = Z (B x) + b4 and Z held fixed is
    /// (Z / h_z) (c - m c_z), h_z the target depth; the inverse-depth gradient adds a term of
    /// the order of the parallax times the surface slope, negligible over the sub-pixel
    /// distance corrected here.
    // `max(..).min(..)` rather than `clamp`, which is not always inlined in this loop.
    #[allow(clippy::manual_clamp)]
    #[inline(always)]
    pub(super) fn row_body(&self, y: u32, s: &mut SplatScratch) {
        let f = self.frame;
        let w = f.width() as usize;
        let base = y as usize * w;
        let (Some(depth), Some(layer)) = (f.depth.get(base..base + w), f.layer.get(base..base + w))
        else {
            return;
        };
        let k = &self.kernel;
        let row = k.row_start(y as f32 + 0.5);
        let (tw, th) = (self.target.width as f32, self.target.height as f32);
        let twi = self.target.width;
        let (tis, zs, x0s, y0s, wxys) = (
            &mut s.ti[..w],
            &mut s.z[..w],
            &mut s.x0[..w],
            &mut s.y0[..w],
            &mut s.wxy[..w],
        );
        let (txs, tys) = (&mut s.tx[..w], &mut s.ty[..w]);
        let (c0, c1) = (k.c0, k.c1);
        let cells = self.cells;
        for x in 0..w {
            let d = depth[x];
            let h = k.point(row, x as f32 + 0.5, d);
            let inv = 1.0 / h.z;
            let tx = h.x * inv;
            let ty = h.y * inv;
            // `&`, not `&&`: no branches. Written so that NaN fails every test.
            let ok = (layer[x] != NO_LAYER)
                & (d > 0.0)
                & (d < f32::INFINITY)
                & (h.z > 0.0)
                & (tx >= 0.0)
                & (ty >= 0.0)
                & (tx < tw)
                & (ty < th);
            // floor(tx) for 0 <= tx < tw (rounding tx - 1/2; exact pixel edges may go either way).
            let ix = round_small((tx - 0.5).min(tw - 1.0));
            let iy = round_small((ty - 0.5).min(th - 1.0));
            tis[x] = if ok {
                iy as u32 * twi + ix as u32
            } else {
                u32::MAX
            };
            zs[x] = h.z;
            txs[x] = tx;
            tys[x] = ty;
            let j00 = c0.x - tx * c0.z;
            let j10 = c0.y - ty * c0.z;
            let j01 = c1.x - tx * c1.z;
            let j11 = c1.y - ty * c1.z;
            let det = (j00 * j11 - j01 * j10) * d;
            let scale = if det.abs() > 1e-8 * h.z {
                h.z / det
            } else {
                0.0
            };
            let dx = ix as f32 + 0.5 - tx;
            let dy = iy as f32 + 0.5 - ty;
            let du = ((j11 * dx - j01 * dy) * scale).max(-1.0).min(1.0);
            let dv = ((j00 * dy - j10 * dx) * scale).max(-1.0).min(1.0);
            // u = (x + 1/2 + du, y + 1/2 + dv): its cell is (x + floor(du), y + floor(dv)).
            let fu = (du >= 1.0) as i32 - (du < 0.0) as i32;
            let fv = (dv >= 1.0) as i32 - (dv < 0.0) as i32;
            x0s[x] = x as i32 + fu;
            y0s[x] = y as i32 + fv;
            let wx = round_small((du - fu as f32) * 256.0) as u32;
            let wy = round_small((dv - fv as f32) * 256.0) as u32;
            // The cell's image covers `det J = det Z / h_z^2` target pixels (J at fixed depth).
            let big = cells & (det * d > CELL_MIN_AREA * h.z * h.z);
            wxys[x] = wx | (wy << 16) | ((big as u32) << 31);
        }
    }

    cpu::dispatch! {
        /// The colours of the pixels of reference row `y` (see `SplatJob::row_colors_body`).
        pub(super) fn row_colors / row_colors_wide = row_colors_body(&self, y: u32, s: &mut SplatScratch)
    }

    /// The colours of the pixels of reference row `y` after [`SplatJob::row`], where they come
    /// from the fast path of [`SplatJob::color`] (every tap on the sample's surface), in one
    /// branch-free pass that vectorises: the nine pixels around each one are plain loads, and
    /// the taps are chosen among them by the cell `(x0, y0)`. `s.fast` marks those pixels;
    /// the others (beside a silhouette, at the image border) are left to [`SplatJob::color`].
    /// The same arithmetic as [`SplatJob::color`] in the same order, so both give the same bits.
    #[inline(always)]
    pub(super) fn row_colors_body(&self, y: u32, s: &mut SplatScratch) {
        let f = self.frame;
        let (w, h) = (f.width() as usize, f.height() as usize);
        let y = y as usize;
        let fast = &mut s.fast[..w];
        if y == 0 || y + 1 >= h || w < 3 {
            fast.fill(0);
            return;
        }
        // The loop below sets every other pixel's flag.
        fast[0] = 0;
        fast[w - 1] = 0;
        let (Some((cu, cmd)), Some(dd), Some(ll)) = (
            f.color.get((y - 1) * w..(y + 2) * w).map(|r| r.split_at(w)),
            f.depth.get((y - 1) * w..(y + 2) * w),
            f.layer.get((y - 1) * w..(y + 2) * w),
        ) else {
            s.fast.fill(0);
            return;
        };
        let (cm, cd) = cmd.split_at(w);
        let (d_u, dmd) = dd.split_at(w);
        let (dm, dn) = dmd.split_at(w);
        let (lu, lmd) = ll.split_at(w);
        let (lm, ln) = lmd.split_at(w);
        // Pixel k of these stands for column k + 1, `l`/`c`/`r` for the columns left of it, its
        // own and right of it, `u`/`m`/`n` for the rows above, its own and below. Every slice
        // has length n, so the indexing below needs no checks and the loop vectorises.
        let n = w - 2;
        // `o + n <= w`, the length of each row slice.
        macro_rules! at {
            ($r:expr, $o:literal) => {
                &$r[$o..$o + n]
            };
        }
        let (dul, duc, dur) = (at!(d_u, 0), at!(d_u, 1), at!(d_u, 2));
        let (dml, dmc, dmr) = (at!(dm, 0), at!(dm, 1), at!(dm, 2));
        let (dnl, dnc, dnr) = (at!(dn, 0), at!(dn, 1), at!(dn, 2));
        let (lul, luc, lur) = (at!(lu, 0), at!(lu, 1), at!(lu, 2));
        let (lml, lmc, lmr) = (at!(lm, 0), at!(lm, 1), at!(lm, 2));
        let (lnl, lnc, lnr) = (at!(ln, 0), at!(ln, 1), at!(ln, 2));
        let (cul, cuc, cur) = (at!(cu, 0), at!(cu, 1), at!(cu, 2));
        let (cml, cmc, cmr) = (at!(cm, 0), at!(cm, 1), at!(cm, 2));
        let (cnl, cnc, cnr) = (at!(cd, 0), at!(cd, 1), at!(cd, 2));
        let (x0s, y0s, wxys) = (at!(&s.x0, 1), at!(&s.y0, 1), at!(&s.wxy, 1));
        let (colors, fast) = (&mut s.color[1..n + 1], &mut fast[1..n + 1]);
        let tolerance = self.tolerance;
        let c32 = u32::from_le_bytes;
        let y = y as i32;
        for k in 0..n {
            // The cell starts one column (row) before the pixel or at it; one after it (a
            // preimage a whole pixel away) is left to the per-sample path.
            let (fu, fv) = (x0s[k] - (k as i32 + 1), y0s[k] - y);
            // Branch-free choices (a mask, not `if`, so that every load is unconditional and
            // the loop stays vectorised).
            let (left, up) = (
                ((fu < 0) as u32).wrapping_neg(),
                ((fv < 0) as u32).wrapping_neg(),
            );
            let ok = (fu <= 0) & (fv <= 0);
            let pick = |m: u32, a: u32, b: u32| (a & m) | (b & !m);
            let (depth, layer) = (dmc[k], lmc[k]);
            let tol = tolerance * depth;
            let fb = f32::to_bits;
            // The cell's rows above, at and below the pixel, each as its left and right tap.
            let dt0 = pick(left, fb(dul[k]), fb(duc[k]));
            let dt1 = pick(left, fb(duc[k]), fb(dur[k]));
            let dm0 = pick(left, fb(dml[k]), fb(dmc[k]));
            let dm1 = pick(left, fb(dmc[k]), fb(dmr[k]));
            let db0 = pick(left, fb(dnl[k]), fb(dnc[k]));
            let db1 = pick(left, fb(dnc[k]), fb(dnr[k]));
            let lt0 = pick(left, lul[k] as u32, luc[k] as u32);
            let lt1 = pick(left, luc[k] as u32, lur[k] as u32);
            let lm0 = pick(left, lml[k] as u32, lmc[k] as u32);
            let lm1 = pick(left, lmc[k] as u32, lmr[k] as u32);
            let lb0 = pick(left, lnl[k] as u32, lnc[k] as u32);
            let lb1 = pick(left, lnc[k] as u32, lnr[k] as u32);
            let ct0 = pick(left, c32(cul[k]), c32(cuc[k]));
            let ct1 = pick(left, c32(cuc[k]), c32(cur[k]));
            let cm0 = pick(left, c32(cml[k]), c32(cmc[k]));
            let cm1 = pick(left, c32(cmc[k]), c32(cmr[k]));
            let cb0 = pick(left, c32(cnl[k]), c32(cnc[k]));
            let cb1 = pick(left, c32(cnc[k]), c32(cnr[k]));
            let d = [
                pick(up, dt0, dm0),
                pick(up, dt1, dm1),
                pick(up, dm0, db0),
                pick(up, dm1, db1),
            ]
            .map(f32::from_bits);
            let l = [
                pick(up, lt0, lm0),
                pick(up, lt1, lm1),
                pick(up, lm0, lb0),
                pick(up, lm1, lb1),
            ];
            let c = [
                pick(up, ct0, cm0),
                pick(up, ct1, cm1),
                pick(up, cm0, cb0),
                pick(up, cm1, cb1),
            ];
            let layer = layer as u32;
            // The test and the blend of `SplatJob::color`'s fast path.
            let same = (l[0] == layer) & (l[1] == layer) & (l[2] == layer) & (l[3] == layer);
            let near = ((d[0] - depth).abs() <= tol)
                & ((d[1] - depth).abs() <= tol)
                & ((d[2] - depth).abs() <= tol)
                & ((d[3] - depth).abs() <= tol);
            fast[k] = (ok & same & near) as u32;
            let wxy = wxys[k];
            colors[k] = blend(c, wxy & 0xffff, (wxy >> 16) & 0x7fff);
        }
    }

    /// The colour that reference pixel `i` (depth `depth`, layer `layer`) gives the target pixel
    /// it lands on, from the last [`SplatJob::row`]'s cell `(x0, y0)` and weights `wxy`; `None`
    /// (bilinear only) where that target pixel's centre lies beyond the surface's silhouette.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn color(
        &self,
        i: usize,
        depth: f32,
        layer: LayerId,
        x0: i32,
        y0: i32,
        wxy: u32,
    ) -> Option<u32> {
        let f = self.frame;
        let w = f.width() as usize;
        if !self.bilinear {
            return f.color.get(i).map(|c| u32::from_le_bytes(*c));
        }
        let (wx, wy) = (wxy & 0xffff, (wxy >> 16) & 0x7fff);
        let tol = self.tolerance * depth;
        // `0 <= x0 < w - 1` and `0 <= y0 < h - 1` in one comparison each (negative values wrap).
        let inner = ((x0 as u32) < f.width() - 1) & ((y0 as u32) < f.height() - 1);
        if inner {
            let tl = y0 as usize * w + x0 as usize;
            // The common case: all four taps on the sample's surface, tested without branches
            // (the cell is next to the sample itself, so these loads hit the cache). One slice
            // per buffer spans the cell's two rows, so each is bounds-checked once.
            if let (Some(l), Some(d), Some(c)) = (
                f.layer.get(tl..tl + w + 2),
                f.depth.get(tl..tl + w + 2),
                f.color.get(tl..tl + w + 2),
            ) && cell_on_surface(l, d, w, layer, depth, tol)
            {
                return Some(blend(
                    [c[0], c[1], c[w], c[w + 1]].map(u32::from_le_bytes),
                    wx,
                    wy,
                ));
            }
        }
        bilinear_taps(f, layer, depth, tol, x0, y0, wx, wy)
    }

    /// [`SplatJob::color`] out of line, for the few samples the vector colour pass leaves
    /// (silhouettes, the image border): the splat loop stays small.
    #[inline(never)]
    #[cold]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn color_apart(
        &self,
        i: usize,
        depth: f32,
        layer: LayerId,
        x0: i32,
        y0: i32,
        wxy: u32,
    ) -> Option<u32> {
        self.color(i, depth, layer, x0, y0, wxy)
    }

    /// Whether any pixel of reference row `y` can land in target rows `lo..hi` (conservative).
    /// Over the row's columns and the range of its depths the target ordinate is a
    /// linear-fractional function of `(x * Z, Z)` on a convex region, so its extremes are at the
    /// four corners; a corner behind the target camera makes the answer yes.
    pub(super) fn row_may_land(
        &self,
        y: u32,
        [dmin, dmax]: [f32; 2],
        w: usize,
        lo: f32,
        hi: f32,
    ) -> bool {
        if !(dmin <= dmax) {
            return false;
        }
        let k = &self.kernel;
        let row = k.row_start(y as f32 + 0.5);
        let (mut ymin, mut ymax) = (f32::INFINITY, f32::NEG_INFINITY);
        for x in [0.5, w as f32 - 0.5] {
            for d in [dmin, dmax] {
                let h = k.point(row, x, d);
                if !(h.z > 0.0) {
                    return true;
                }
                let ty = h.y / h.z;
                ymin = ymin.min(ty);
                ymax = ymax.max(ty);
            }
        }
        ymax >= lo - 1.0 && ymin <= hi + 1.0
    }

    /// The z-buffer splat into target rows `band` (which this task owns, `vis` and `colors`
    /// being its slots and colours): every reference row that can land there is transferred,
    /// and the nearest sample of each pixel kept. For the first reference (`FIRST`) the
    /// sample's depth and layer go straight into the band's `depth` and `layer` too; a later
    /// one leaves them to [`merge`] (and they are the [`Prior`] it is tested against).
    /// A later reference's pass lists the pixels whose slot it fills in `s.touched` (see
    /// [`merge_listed`]).
    #[inline(never)]
    pub(super) fn zbuffer<const FIRST: bool>(
        &self,
        band: std::ops::Range<usize>,
        vis: &mut [Slot],
        colors: &mut [[u8; 4]],
        depth_out: &mut [f32],
        layer_out: &mut [LayerId],
        s: &mut SplatScratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        if cpu::wide() {
            // SAFETY: `wide()` checked that this CPU has every feature `zbuffer_wide` is
            // compiled with, which is the only requirement of calling it.
            return unsafe {
                self.zbuffer_wide::<FIRST>(band, vis, colors, depth_out, layer_out, s)
            };
        }
        self.zbuffer_body::<FIRST>(band, vis, colors, depth_out, layer_out, s)
    }

    /// [`SplatJob::zbuffer`] compiled with the x86-64-v3 features (see [`crate::cpu`]): the
    /// band loop and the cell pixel loop inlined into it are scalar code, which gains from
    /// the three-operand forms; the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    fn zbuffer_wide<const FIRST: bool>(
        &self,
        band: std::ops::Range<usize>,
        vis: &mut [Slot],
        colors: &mut [[u8; 4]],
        depth_out: &mut [f32],
        layer_out: &mut [LayerId],
        s: &mut SplatScratch,
    ) {
        self.zbuffer_body::<FIRST>(band, vis, colors, depth_out, layer_out, s)
    }

    #[inline(always)]
    fn zbuffer_body<const FIRST: bool>(
        &self,
        band: std::ops::Range<usize>,
        vis: &mut [Slot],
        colors: &mut [[u8; 4]],
        depth_out: &mut [f32],
        layer_out: &mut [LayerId],
        s: &mut SplatScratch,
    ) {
        let f = self.frame;
        let w = f.width() as usize;
        let tw = self.target.width as usize;
        // The buffers are the band's own (target pixels `lo..hi`).
        let (lo, hi) = (band.start * tw, band.end * tw);
        let n = hi - lo;
        if vis.len() != n
            || colors.len() != n
            || (FIRST && (depth_out.len() != n || layer_out.len() != n))
        {
            return;
        }
        let (vis, colors) = (&mut vis[..n], &mut colors[..n]);
        let (depth_out, layer_out) = if FIRST {
            (&mut depth_out[..n], &mut layer_out[..n])
        } else {
            (&mut [][..], &mut [][..])
        };
        s.resize(w);
        let mut touched = std::mem::take(&mut s.touched);
        touched.clear();
        // The colour pass computes every pixel's colour, wanted or not: it pays where it
        // vectorises 8 wide, and for the first reference, whose samples mostly win.
        let vector_colors = FIRST && self.bilinear && cpu::wide();
        let cells = FIRST && self.cells;
        for y in 0..f.height() as usize {
            let base = y * w;
            let (Some(depth), Some(layer)) =
                (f.depth.get(base..base + w), f.layer.get(base..base + w))
            else {
                continue;
            };
            let bounds = self.bounds.get(y).copied().unwrap_or([0.0, f32::INFINITY]);
            // A splatted cell reaches from its sample's landing point by its two sides, each at
            // most the largest stretch long.
            let reach = if cells { 2.0 * CELL_MAX_STRETCH } else { 0.0 };
            let (top, bottom) = (band.start as f32 - reach, band.end as f32 + reach);
            if !self.row_may_land(y as u32, bounds, w, top, bottom) {
                continue;
            }
            self.row(y as u32, s);
            if vector_colors {
                self.row_colors(y as u32, s);
            }
            let prepared = cells && !self.plain_cells;
            if prepared {
                self.row_cells(y as u32, s);
            }
            let (ti, z) = (&s.ti[..w], &s.z[..w]);
            let (x0, y0, wxy) = (&s.x0[..w], &s.y0[..w], &s.wxy[..w]);
            let (row_colors, fast) = (&s.color[..w], &s.fast[..w]);
            let (cx0, cx1, cy0, cy1) = (&s.cx0[..w], &s.cx1[..w], &s.cy0[..w], &s.cy1[..w]);
            let (band_lo, band_hi) = (band.start as i32, band.end as i32);
            for x in 0..w {
                if prepared {
                    // The cell's rows within the band; most cells of a row that reaches
                    // the band lie in it, the others cost this test.
                    let (py0, py1) = (cy0[x].max(band_lo), cy1[x].min(band_hi));
                    if cx1[x] > cx0[x] && py1 > py0 {
                        let out = BandPixels {
                            rows: band.clone(),
                            vis: &mut *vis,
                            colors: &mut *colors,
                            depth: &mut *depth_out,
                            layer: &mut *layer_out,
                        };
                        let k = [s.ck[0][x], s.ck[1][x], s.ck[2][x], s.ck[3][x]];
                        let tbox = [cx0[x], cx1[x], py0, py1];
                        self.cell_pixels(x, y, [s.tx[x], s.ty[x], z[x]], k, tbox, out);
                    }
                } else if cells && wxy[x] >> 31 != 0 && ti[x] != u32::MAX {
                    let out = BandPixels {
                        rows: band.clone(),
                        vis: &mut *vis,
                        colors: &mut *colors,
                        depth: &mut *depth_out,
                        layer: &mut *layer_out,
                    };
                    self.splat_cell(x, y, [s.tx[x], s.ty[x], z[x]], out);
                }
                // One unsigned comparison for `lo <= t < hi` (and `u32::MAX`, no landing).
                let t = (ti[x] as usize).wrapping_sub(lo);
                if t >= n {
                    continue;
                }
                if !FIRST
                    && let Some(p) = &self.prior
                    && !p.admits(t, z[x])
                {
                    continue;
                }
                let key = pack_key(z[x], x as u32, y as u32);
                // For the first reference a slot is empty where the layer is (see
                // `Pass::zbuffer_band`); later passes start from empty slots.
                if (!FIRST || layer_out[t] != NO_LAYER) && key >= vis[t] {
                    continue;
                }
                let color = if vector_colors {
                    if fast[x] != 0 {
                        Some(row_colors[x])
                    } else {
                        self.color_apart(base + x, depth[x], layer[x], x0[x], y0[x], wxy[x])
                    }
                } else {
                    self.color(base + x, depth[x], layer[x], x0[x], y0[x], wxy[x])
                };
                let Some(color) = color else {
                    continue;
                };
                if !FIRST && vis[t] == EMPTY {
                    touched.push(t as u32);
                }
                vis[t] = key;
                colors[t] = color.to_le_bytes();
                if FIRST {
                    depth_out[t] = z[x];
                    layer_out[t] = layer[x];
                }
            }
        }
        s.touched = touched;
    }
}
