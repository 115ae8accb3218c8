//! Removing far samples seen through thin cracks of a nearer magnified surface.

use crate::cpu;
use crate::frame::{LayerId, NO_LAYER};

/// One band's buffers of the see-through removal.
#[derive(Debug, Default)]
pub(super) struct SeeThroughScratch {
    /// Three rows of depth with uncovered pixels at infinity (row `r` in slot `r % 3`).
    pub(super) eff: Vec<f32>,
    /// Per column, the nearer of the rows above and below.
    pub(super) vmin: Vec<f32>,
    /// Per column, whether some 8-neighbour is nearer by the margin (1) or not (0).
    pub(super) candidate: Vec<u8>,
    /// The pixels to uncover.
    pub(super) found: Vec<u32>,
}

impl SeeThroughScratch {
    cpu::dispatch! {
        /// Lists the see-through pixels of target rows `rows`: a branch-free screen (some
        /// 8-neighbour nearer by the margin, which vectorises) and the exact test on the few
        /// candidates.
        pub(super) fn band / band_wide = band_body(&mut self, rows: std::ops::Range<usize>, depth: &[f32], layer: &[LayerId], w: usize, keep: f32)
    }

    #[inline(always)]
    pub(super) fn band_body(
        &mut self,
        rows: std::ops::Range<usize>,
        depth: &[f32],
        layer: &[LayerId],
        w: usize,
        keep: f32,
    ) {
        let h = depth.len() / w.max(1);
        self.found.clear();
        self.eff.resize(3 * w, 0.0);
        self.vmin.resize(w, 0.0);
        self.candidate.resize(w, 0);
        let mut next = 0;
        for y in rows {
            if y == 0 || y + 1 == h {
                self.found.extend(
                    (y * w..y * w + w)
                        .filter(|&i| see_through(depth, layer, w, h, i, keep))
                        .map(|i| i as u32),
                );
                continue;
            }
            // Rows are filled in increasing order; filling row y + 1 overwrites row y - 2,
            // which is no longer needed.
            for r in y - 1..=y + 1 {
                if next <= r {
                    let out = &mut self.eff[(r % 3) * w..(r % 3) * w + w];
                    let (d, l) = (&depth[r * w..r * w + w], &layer[r * w..r * w + w]);
                    for ((e, &d), &l) in out.iter_mut().zip(d).zip(l) {
                        *e = if l == NO_LAYER { f32::INFINITY } else { d };
                    }
                    next = r + 1;
                }
            }
            let row = |r: usize| &self.eff[(r % 3) * w..(r % 3) * w + w];
            let (up, mid, down) = (row(y - 1), row(y), row(y + 1));
            // `fmin`, not `f32::min`: no NaN here, and the plain comparison vectorises.
            let fmin = |a: f32, b: f32| if a < b { a } else { b };
            for ((v, &a), &b) in self.vmin.iter_mut().zip(up).zip(down) {
                *v = fmin(a, b);
            }
            // Column k + 1 of the row, from slices of one length (no bounds tests, so that the
            // loop vectorises).
            let n = w - 2;
            let (vl, vc, vr) = (&self.vmin[..n], &self.vmin[1..n + 1], &self.vmin[2..n + 2]);
            let (ml, mc, mr) = (&mid[..n], &mid[1..n + 1], &mid[2..n + 2]);
            let cand = &mut self.candidate[1..n + 1];
            for k in 0..n {
                let m = fmin(fmin(vl[k], vc[k]), fmin(vr[k], fmin(ml[k], mr[k])));
                cand[k] = (m < mc[k] * keep) as u8;
            }
            self.candidate[0] = 1;
            self.candidate[w - 1] = 1;
            // Candidates are rare: whole chunks without one are skipped after one vectorised
            // test.
            for (c, chunk) in self.candidate.chunks(32).enumerate() {
                if chunk.iter().fold(0, |a, &b| a | b) == 0 {
                    continue;
                }
                for (k, _) in chunk.iter().enumerate().filter(|(_, c)| **c != 0) {
                    let i = y * w + c * 32 + k;
                    if see_through(depth, layer, w, h, i, keep) {
                        self.found.push(i as u32);
                    }
                }
            }
        }
    }
}

/// Whether covered pixel `i` lies in a gap of at most two pixels between nearer samples of one
/// layer (depth below `keep` times its own) along a row, column or diagonal.
#[inline]
pub(super) fn see_through(
    depth: &[f32],
    layer: &[LayerId],
    w: usize,
    h: usize,
    i: usize,
    keep: f32,
) -> bool {
    let (Some(&z), Some(&l)) = (depth.get(i), layer.get(i)) else {
        return false;
    };
    if l == NO_LAYER {
        return false;
    }
    let limit = z * keep;
    let (x, y) = ((i % w) as isize, (i / w) as isize);
    // The nearer sample's layer at offset k along (dx, dy), if any.
    let nearer = |dx: isize, dy: isize| -> Option<LayerId> {
        let (qx, qy) = (x + dx, y + dy);
        if qx < 0 || qy < 0 || qx as usize >= w || qy as usize >= h {
            return None;
        }
        let q = qy as usize * w + qx as usize;
        let lq = *layer.get(q)?;
        (lq != NO_LAYER && *depth.get(q)? < limit).then_some(lq)
    };
    for (dx, dy) in [(1isize, 0isize), (0, 1), (1, 1), (1, -1)] {
        let Some(a) = nearer(-dx, -dy).or_else(|| nearer(-2 * dx, -2 * dy)) else {
            continue;
        };
        let Some(b) = nearer(dx, dy).or_else(|| nearer(2 * dx, 2 * dy)) else {
            continue;
        };
        if a == b {
            return true;
        }
    }
    false
}
