//! The z-buffer passes: row bounds per band, the band splat, clearing and the merge of later references.

use crate::cpu;
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::parallel::{task_count, task_pool};

use super::*;

/// The smallest and largest valid depth of every row of a reference (`[INF, 0]` for a row with
/// none), in parallel over rows: the z-buffer's bands use them to skip rows that cannot land in
/// them.
pub(super) fn row_bounds(view: &ReferenceView, bounds: &mut Vec<[f32; 2]>) {
    let f = &view.frame;
    let (w, h) = (f.width() as usize, f.height() as usize);
    bounds.clear();
    bounds.resize(h, [f32::INFINITY, 0.0]);
    if w == 0 || f.depth.len() < w * h || f.layer.len() < w * h {
        return;
    }
    let per = h.div_ceil(task_count(h));
    task_pool().scope(|scope| {
        let bands = bounds
            .chunks_mut(per)
            .zip(f.depth.chunks(per * w).zip(f.layer.chunks(per * w)));
        for (out, (depth, layer)) in bands {
            scope.spawn(async move { bounds_of_rows(depth, layer, w, out) });
        }
    });
}

cpu::dispatch! {
    /// [`row_bounds`] of the rows of `depth` and `layer` (`w` pixels each) into `out`.
    pub(super) fn bounds_of_rows / bounds_of_rows_wide = bounds_of_rows_body(
        depth: &[f32],
        layer: &[LayerId],
        w: usize,
        out: &mut [[f32; 2]],
    )
}

#[inline(always)]
pub(super) fn bounds_of_rows_body(
    depth: &[f32],
    layer: &[LayerId],
    w: usize,
    out: &mut [[f32; 2]],
) {
    // On the bit patterns (positive floats order like integers, and the infinity and NaN
    // patterns are above every finite one), eight lanes of running extremes so that it
    // vectorises.
    #[inline(always)]
    fn take(lo: &mut i32, hi: &mut i32, d: f32, l: LayerId) {
        let bits = d.to_bits() as i32;
        let ok = (l != NO_LAYER) & (bits > 0) & (bits < 0x7f80_0000);
        *lo = (*lo).min(if ok { bits } else { i32::MAX });
        *hi = (*hi).max(if ok { bits } else { 0 });
    }
    for ((b, depth), layer) in out.iter_mut().zip(depth.chunks(w)).zip(layer.chunks(w)) {
        let (mut lo, mut hi) = ([i32::MAX; 8], [0i32; 8]);
        let (dc, lc) = (depth.chunks_exact(8), layer.chunks_exact(8));
        let (dr, lr) = (dc.remainder(), lc.remainder());
        for (d8, l8) in dc.zip(lc) {
            for k in 0..8 {
                take(&mut lo[k], &mut hi[k], d8[k], l8[k]);
            }
        }
        for (&d, &l) in dr.iter().zip(lr) {
            take(&mut lo[0], &mut hi[0], d, l);
        }
        let lo = lo.into_iter().fold(i32::MAX, i32::min);
        let hi = hi.into_iter().fold(0, i32::max);
        *b = if lo == i32::MAX {
            [f32::INFINITY, 0.0]
        } else {
            [f32::from_bits(lo as u32), f32::from_bits(hi as u32)]
        };
    }
}

/// One run's inputs, shared by its tasks.
pub(super) struct Pass<'a> {
    pub(super) views: &'a [&'a ReferenceView],
    pub(super) maps: &'a [TransferMap],
    pub(super) settings: TransferSettings,
    pub(super) target: Target,
    /// [`SplatJob::plain_cells`] for every job.
    pub(super) plain_cells: bool,
    /// [`ForwardTransfer::plain_merge`](super::ForwardTransfer).
    pub(super) plain_merge: bool,
}

/// The target's per-pixel buffers, or one band of rows of them.
pub(super) struct TargetBuffers<'a> {
    /// The key of the sample each pixel shows (see [`ForwardTransfer::sample`]).
    pub(super) vis: &'a mut [Slot],
    /// The slots of a later reference's pass (empty slice when the run has one reference).
    pub(super) next: &'a mut [Slot],
    /// Which reference each pixel shows (empty slice when the run has one reference).
    pub(super) reference: &'a mut [u16],
    pub(super) color: &'a mut [[u8; 4]],
    pub(super) depth: &'a mut [f32],
    pub(super) layer: &'a mut [LayerId],
}

/// Whether the transfer may magnify a reference cell to [`CELL_MIN_AREA`] target pixels
/// anywhere (a generous estimate: the Jacobian's determinant on a 5x5 grid of the image at the
/// nearest and farthest depth of `bounds`, against 90 % of the threshold). Where it says no, the
/// z-buffer bands need not reach beyond their rows for cells, and no cell is splatted: a view
/// that magnifies less than the estimate missed leaves its cracks to the hole fill.
pub(super) fn may_magnify(f: &Frame, k: &Kernel, bounds: &[[f32; 2]]) -> bool {
    let (lo, hi) = bounds.iter().fold((f32::INFINITY, 0.0f32), |(lo, hi), b| {
        (lo.min(b[0]), hi.max(b[1]))
    });
    if !(lo <= hi) {
        return false;
    }
    let (w, h) = (f.width() as f32, f.height() as f32);
    (0..5).any(|i| {
        (0..5).any(|j| {
            let (x, y) = (w * i as f32 / 4.0, h * j as f32 / 4.0);
            [lo, hi].into_iter().any(|d| {
                let p = k.point(k.row_start(y), x, d);
                if !(p.z > 0.0) {
                    return false;
                }
                let [a00, a10, a01, a11] = k.jacobian(p.x / p.z, p.y / p.z, d / p.z);
                a00 * a11 - a01 * a10 >= 0.9 * CELL_MIN_AREA
            })
        })
    })
}

impl<'a> TargetBuffers<'a> {
    /// The whole target: `frame`'s buffers and the slots; `next` and `reference` only when the
    /// run merges `several` references.
    pub(super) fn new(
        vis: &'a mut [Slot],
        next: &'a mut [Slot],
        reference: &'a mut [u16],
        several: bool,
        frame: &'a mut Frame,
    ) -> Self {
        TargetBuffers {
            vis,
            next: if several { next } else { &mut [] },
            reference: if several { reference } else { &mut [] },
            color: &mut frame.color,
            depth: &mut frame.depth,
            layer: &mut frame.layer,
        }
    }
}

/// The first reference's outputs in one z-buffer band (target rows `rows`), for
/// [`SplatJob::splat_cell`].
pub(super) struct BandPixels<'a> {
    pub(super) rows: std::ops::Range<usize>,
    pub(super) vis: &'a mut [Slot],
    pub(super) colors: &'a mut [[u8; 4]],
    pub(super) depth: &'a mut [f32],
    pub(super) layer: &'a mut [LayerId],
}

/// The first `len` items of `rest` (fewer if it is shorter), leaving the others in `rest`.
pub(super) fn take_front<'a, T>(rest: &mut &'a mut [T], len: usize) -> &'a mut [T] {
    let all = std::mem::take(rest);
    let (front, back) = all.split_at_mut(len.min(all.len()));
    *rest = back;
    front
}

impl Pass<'_> {
    pub(super) fn job<'b>(
        &'b self,
        r: usize,
        bounds: &'b [[f32; 2]],
        prior: Option<Prior<'b>>,
    ) -> Option<SplatJob<'b>> {
        Some(SplatJob {
            frame: &self.views.get(r)?.frame,
            kernel: *self.maps.get(r)?.kernel(),
            target: self.target,
            bilinear: self.settings.resample == Resample::Bilinear,
            cells: self.settings.splat_cells
                && self.settings.resample == Resample::Bilinear
                && r == 0
                && self.settings.order == TransferOrder::ZBuffer
                && may_magnify(
                    &self.views.get(r)?.frame,
                    self.maps.get(r)?.kernel(),
                    bounds,
                ),
            tolerance: self.settings.depth_tolerance,
            bounds,
            prior,
            plain_cells: self.plain_cells,
        })
    }

    /// The z-buffer splat of every reference into target rows `band`, whose buffers `out` are:
    /// the first reference's samples go straight into the band (no resolve pass, and the band's
    /// buffers stay in this core's cache); each later one is splatted into `next` and merged.
    pub(super) fn zbuffer_band(
        &self,
        band: std::ops::Range<usize>,
        bounds: &[Vec<[f32; 2]>],
        out: TargetBuffers<'_>,
        s: &mut SplatScratch,
    ) {
        let TargetBuffers {
            vis,
            next,
            reference,
            color,
            depth,
            layer,
        } = out;
        // Only the layer is cleared before the first splat: an uncovered layer marks a slot
        // as empty to the depth test, so the slots need no clearing, and the colour and depth
        // of the pixels left uncovered are zeroed after.
        layer.fill(NO_LAYER);
        reference.fill(0);
        let keep = 1.0 - self.settings.merge_margin;
        for r in 0..self.views.len() {
            let b = bounds.get(r).map_or(&[][..], |b| &b[..]);
            if r == 0 {
                if let Some(job) = self.job(0, b, None) {
                    job.zbuffer::<true>(band.clone(), vis, color, depth, layer, s);
                }
                clear_uncovered(vis, color, depth, layer);
                continue;
            }
            let prior = Prior { depth, layer, keep };
            s.touched.clear();
            if let Some(job) = self.job(r, b, Some(prior)) {
                job.zbuffer::<false>(band.clone(), next, color, &mut [], &mut [], s);
            }
            let f = &self.views[r].frame;
            let out = Merge {
                vis,
                reference,
                depth,
                layer,
            };
            if self.plain_merge {
                merge(r as u16, f, keep, next, out);
            } else {
                merge_listed(r as u16, f, keep, next, out, &s.touched);
            }
        }
    }

    /// The painter's splat of reference `r` into the whole target `out`, then for a later
    /// reference its merge.
    pub(super) fn painter(&self, r: usize, out: TargetBuffers<'_>, s: &mut SplatScratch) {
        let TargetBuffers {
            vis,
            next,
            reference,
            color,
            depth,
            layer,
        } = out;
        let (Some(map), Some(view)) = (self.maps.get(r), self.views.get(r)) else {
            return;
        };
        let keep = 1.0 - self.settings.merge_margin;
        if r == 0 {
            color.fill([0; 4]);
            depth.fill(0.0);
            layer.fill(NO_LAYER);
            reference.fill(0);
            if let Some(job) = self.job(0, &[], None) {
                splat_painter(&job, map.epipole(), vis, color, Some((depth, layer)), s);
            }
            return;
        }
        let prior = Prior { depth, layer, keep };
        if let Some(job) = self.job(r, &[], Some(prior)) {
            splat_painter(&job, map.epipole(), next, color, None, s);
        }
        let out = Merge {
            vis,
            reference,
            depth,
            layer,
        };
        merge(r as u16, &view.frame, keep, next, out);
    }
}

/// The z-buffer splat: the target rows are split into bands, a few per thread of the pool, and
/// each task owns its band's buffers: it transfers the reference rows that can land there and
/// keeps the nearest sample of each pixel and its colour, with plain loads and stores (no
/// read-modify-write, no lock). Deterministic, whatever the thread timing: within a band the
/// smallest key wins.
pub(super) fn splat_zbuffer(
    pass: &Pass<'_>,
    bounds: &[Vec<[f32; 2]>],
    out: TargetBuffers<'_>,
    scratch: &mut [SplatScratch],
) {
    let rows = pass.target.height as usize;
    let tw = pass.target.width as usize;
    let tasks = scratch.len().clamp(1, rows.max(1));
    let per = rows.div_ceil(tasks);
    let TargetBuffers {
        mut vis,
        mut next,
        mut reference,
        mut color,
        mut depth,
        mut layer,
    } = out;
    task_pool().scope(|scope| {
        for (task, s) in scratch.iter_mut().enumerate() {
            let band = (task * per).min(rows)..((task + 1) * per).min(rows);
            let len = band.len() * tw;
            let out = TargetBuffers {
                vis: take_front(&mut vis, len),
                next: take_front(&mut next, len),
                reference: take_front(&mut reference, len),
                color: take_front(&mut color, len),
                depth: take_front(&mut depth, len),
                layer: take_front(&mut layer, len),
            };
            if band.is_empty() {
                continue;
            }
            scope.spawn(async move { pass.zbuffer_band(band, bounds, out, s) });
        }
    });
}

cpu::dispatch! {
    /// Empties the slot and zeroes the colour and depth of every pixel its layer marks
    /// uncovered (see `clear_uncovered_body`).
    pub(super) fn clear_uncovered / clear_uncovered_wide = clear_uncovered_body(
        vis: &mut [Slot],
        color: &mut [[u8; 4]],
        depth: &mut [f32],
        layer: &[LayerId],
    )
}

/// Most of a frame is covered: whole chunks of 16 covered pixels are skipped after one
/// vectorised test of their layers (`NO_LAYER` is the largest id). In the other chunks the
/// few uncovered pixels are cleared one by one: branch-free selects over the whole chunk
/// rewrite its covered pixels too and cost more (`tools/perf_alternate.sh` on
/// `twelve_layers.ron`).
#[inline(always)]
pub(super) fn clear_uncovered_body(
    vis: &mut [Slot],
    color: &mut [[u8; 4]],
    depth: &mut [f32],
    layer: &[LayerId],
) {
    const CHUNK: usize = 16;
    let n = vis.len().min(color.len()).min(depth.len()).min(layer.len());
    let mut clear = |i: usize| {
        if let (Some(v), Some(c), Some(d)) = (vis.get_mut(i), color.get_mut(i), depth.get_mut(i)) {
            *v = EMPTY;
            *c = [0; 4];
            *d = 0.0;
        }
    };
    let chunks = layer[..n].chunks_exact(CHUNK);
    let tail = n - chunks.remainder().len();
    for (c, chunk) in chunks.enumerate() {
        let chunk: &[LayerId; CHUNK] = chunk.try_into().unwrap_or(&[0; CHUNK]);
        if chunk.iter().fold(0, |a: LayerId, &b| a.max(b)) != NO_LAYER {
            continue;
        }
        for (k, &l) in chunk.iter().enumerate() {
            if l == NO_LAYER {
                clear(c * CHUNK + k);
            }
        }
    }
    for i in tail..n {
        if layer[i] == NO_LAYER {
            clear(i);
        }
    }
}

/// [`clear_uncovered`] pixel by pixel: the plain reference it is tested against.
#[cfg(test)]
pub(super) fn clear_uncovered_plain(
    vis: &mut [Slot],
    color: &mut [[u8; 4]],
    depth: &mut [f32],
    layer: &[LayerId],
) {
    for (((v, c), d), &l) in vis.iter_mut().zip(color).zip(depth).zip(layer) {
        if l == NO_LAYER {
            *v = EMPTY;
            *c = [0; 4];
            *d = 0.0;
        }
    }
}

/// What [`merge`] writes.
pub(super) struct Merge<'a> {
    pub(super) vis: &'a mut [Slot],
    pub(super) reference: &'a mut [u16],
    pub(super) depth: &'a mut [f32],
    pub(super) layer: &'a mut [LayerId],
}

cpu::dispatch! {
    /// Merges the pass of later reference `r` (frame `f`, its slots `next`, emptied on the
    /// way) into the target (see `merge_body`).
    pub(super) fn merge / merge_wide = merge_body(r: u16, f: &Frame, keep: f32, next: &mut [Slot], out: Merge<'_>)
}

/// A later reference's sample takes a pixel that is empty or farther by the merge margin
/// (`keep` = 1 - margin); [`Prior`] let only those write their colour, so here the depth,
/// layer, key and reference follow.
#[inline(always)]
pub(super) fn merge_body(r: u16, f: &Frame, keep: f32, next: &mut [Slot], out: Merge<'_>) {
    let pixels = next
        .iter_mut()
        .zip(out.vis.iter_mut())
        .zip(out.reference.iter_mut())
        .zip(out.depth.iter_mut().zip(out.layer.iter_mut()));
    for (((slot, v), reference), (depth, layer)) in pixels {
        merge_pixel(r, f, keep, slot, v, reference, depth, layer);
    }
}

/// [`merge`] of only the pixels `touched` of the band, those whose slot the later reference's
/// pass filled (it lists each one once, [`SplatJob::zbuffer`]): every other slot is empty, so
/// the full merge would leave those pixels alone. A later reference mostly fills the few
/// pixels the earlier ones left empty or farther, so this reads a fraction of the band's
/// buffers; the same bits as [`merge`] (tested).
pub(super) fn merge_listed(
    r: u16,
    f: &Frame,
    keep: f32,
    next: &mut [Slot],
    out: Merge<'_>,
    touched: &[u32],
) {
    for &t in touched {
        let t = t as usize;
        if let (Some(slot), Some(v), Some(reference), Some(depth), Some(layer)) = (
            next.get_mut(t),
            out.vis.get_mut(t),
            out.reference.get_mut(t),
            out.depth.get_mut(t),
            out.layer.get_mut(t),
        ) {
            merge_pixel(r, f, keep, slot, v, reference, depth, layer);
        }
    }
}

/// One pixel of [`merge`]: empties its slot and takes that sample where the rule admits it.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn merge_pixel(
    r: u16,
    f: &Frame,
    keep: f32,
    slot: &mut Slot,
    v: &mut Slot,
    reference: &mut u16,
    depth: &mut f32,
    layer: &mut LayerId,
) {
    let key = std::mem::replace(slot, EMPTY);
    if key == EMPTY {
        return;
    }
    let (z, sx, sy) = unpack_key(key);
    if !(*layer == NO_LAYER || z < *depth * keep) {
        return;
    }
    if let Some(&l) = f.layer.get(sy as usize * f.width() as usize + sx as usize) {
        *depth = z;
        *layer = l;
        *v = key;
        *reference = r;
    }
}
