//! Bilinear taps of a reference cell on one surface.

use crate::frame::{Frame, LayerId};

/// Whether the four taps of the reference cell whose top-left pixel starts `l` and `d` (rows
/// `w` apart) are all of layer `layer` at depths within `tol` of `depth`: the cell lies on that
/// surface. Without branches (`&`), since the answer is unpredictable at silhouettes.
#[inline(always)]
pub(super) fn cell_on_surface(
    l: &[LayerId],
    d: &[f32],
    w: usize,
    layer: LayerId,
    depth: f32,
    tol: f32,
) -> bool {
    let (Some(l), Some(d)) = (l.get(..w + 2), d.get(..w + 2)) else {
        return false;
    };
    let same = (l[0] == layer) & (l[1] == layer) & (l[w] == layer) & (l[w + 1] == layer);
    let near = ((d[0] - depth).abs() <= tol)
        & ((d[1] - depth).abs() <= tol)
        & ((d[w] - depth).abs() <= tol)
        & ((d[w + 1] - depth).abs() <= tol);
    same & near
}

/// The four bilinear weights in 1/256 for fractions `wx`, `wy` in 1/256: split by rows
/// exactly, then each row's weight split by columns rounded to nearest, so each weight is
/// within half a unit of the exact product and they sum to exactly 256 (the blend of 8-bit
/// values then stays within 16 bits).
#[inline(always)]
pub(super) fn bilinear_weights(wx: u32, wy: u32) -> [u32; 4] {
    let (wx, wy) = (wx.min(256), wy.min(256));
    let (top, bottom) = (256 - wy, wy);
    let w00 = ((256 - wx) * top + 128) >> 8;
    let w01 = ((256 - wx) * bottom + 128) >> 8;
    [w00, top - w00, w01, bottom - w01]
}

/// Bilinear blend of four RGBA8 colours (as little-endian `u32`: top-left, top-right,
/// bottom-left, bottom-right) with weights `wx`, `wy` in 1/256, rounded to nearest. Fixed point, two channels at a time in the 16-bit lanes of a
/// `u32` (red and blue, green and alpha): with weights summing to 256 a lane holds at most
/// 255 * 256 + 128, so nothing carries into the next.
#[inline(always)]
pub(super) fn blend(p: [u32; 4], wx: u32, wy: u32) -> u32 {
    const LANES: u32 = 0x00ff_00ff;
    let [w00, w10, w01, w11] = bilinear_weights(wx, wy);
    let rb =
        w00 * (p[0] & LANES) + w10 * (p[1] & LANES) + w01 * (p[2] & LANES) + w11 * (p[3] & LANES);
    let ga = w00 * ((p[0] >> 8) & LANES)
        + w10 * ((p[1] >> 8) & LANES)
        + w01 * ((p[2] >> 8) & LANES)
        + w11 * ((p[3] >> 8) & LANES);
    (((rb + 0x0080_0080) >> 8) & LANES) | ((ga + 0x0080_0080) & !LANES)
}

/// Four RGBA8 colours (as [`blend`] takes them) widened to 16-bit lanes for [`blend_wide`]:
/// the top pair `[p0, p1]` and the bottom pair `[p2, p3]`, each channel in its own lane. Set up
/// once for the many target pixels of one splatted cell.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
pub(super) struct WideTaps {
    top: std::arch::x86_64::__m128i,
    bottom: std::arch::x86_64::__m128i,
}

#[cfg(target_arch = "x86_64")]
impl WideTaps {
    #[inline(always)]
    pub(super) fn new(p: [u32; 4]) -> Self {
        use std::arch::x86_64::*;
        // SAFETY: SSE2, the only feature these intrinsics need, is part of the x86-64 baseline.
        let pair = |a: u32, b: u32| unsafe {
            let v = _mm_cvtsi64_si128(((b as u64) << 32 | a as u64) as i64);
            _mm_unpacklo_epi8(v, _mm_setzero_si128())
        };
        WideTaps {
            top: pair(p[0], p[1]),
            bottom: pair(p[2], p[3]),
        }
    }
}

/// [`blend`] of the taps `t` with the same weights and rounding, the four channels in 16-bit
/// lanes of one SSE2 register: two vector multiplies where [`blend`] has eight scalar ones
/// (which share one port). Each lane's products sum to at most `255 * 256` (the weights sum to
/// 256), so nothing wraps, and each channel is `(sum + 128) >> 8` as in [`blend`]: the same
/// bits (`blend_wide_equals_blend` checks every weight pair).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(super) fn blend_wide(t: WideTaps, wx: u32, wy: u32) -> u32 {
    use std::arch::x86_64::*;
    let [w00, w10, w01, w11] = bilinear_weights(wx, wy);
    let w = (w00 as u64) | (w10 as u64) << 16 | (w01 as u64) << 32 | (w11 as u64) << 48;
    // SAFETY: SSE2, the only feature these intrinsics need, is part of the x86-64 baseline.
    unsafe {
        // [w00, w00, w10, w10, w01, w01, w11, w11], then each weight over the four channels of
        // its tap.
        let w = _mm_cvtsi64_si128(w as i64);
        let w = _mm_unpacklo_epi16(w, w);
        let (wt, wb) = (_mm_unpacklo_epi32(w, w), _mm_unpackhi_epi32(w, w));
        let sum = _mm_add_epi16(_mm_mullo_epi16(t.top, wt), _mm_mullo_epi16(t.bottom, wb));
        // The left tap's channels in the low half, the right tap's in the high half.
        let sum = _mm_add_epi16(sum, _mm_srli_si128::<8>(sum));
        let v = _mm_srli_epi16::<8>(_mm_add_epi16(sum, _mm_set1_epi16(128)));
        _mm_cvtsi128_si32(_mm_packus_epi16(v, v)) as u32
    }
}

/// The taps as they are, where there is no SSE2 copy of the blend.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Clone, Copy)]
pub(super) struct WideTaps([u32; 4]);

#[cfg(not(target_arch = "x86_64"))]
impl WideTaps {
    #[inline(always)]
    pub(super) fn new(p: [u32; 4]) -> Self {
        WideTaps(p)
    }
}

/// [`blend`] itself, where there is no SSE2 copy.
#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
pub(super) fn blend_wide(t: WideTaps, wx: u32, wy: u32) -> u32 {
    blend(t.0, wx, wy)
}

/// The bilinear colour of reference cell `(x0, y0)` (weights `wx`, `wy` in 1/256) from the taps
/// on the surface of layer `layer` at depth `depth` (within `tol`), renormalised; `None` when
/// the tap nearest to the point is not on it: the point is then beyond the surface's
/// silhouette, and the surface does not cover it.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
pub(super) fn bilinear_taps(
    f: &Frame,
    layer: LayerId,
    depth: f32,
    tol: f32,
    x0: i32,
    y0: i32,
    wx: u32,
    wy: u32,
) -> Option<u32> {
    let (rw, rh) = (f.width() as i32, f.height() as i32);
    let nearest = (wx >= 128) as usize + 2 * (wy >= 128) as usize;
    let (mut lo, mut hi, mut total) = (0u64, 0u64, 0u32);
    for k in 0..4 {
        let (x, y) = (x0 + (k & 1) as i32, y0 + (k >> 1) as i32);
        let wt =
            (if k & 1 == 1 { wx } else { 256 - wx }) * (if k >> 1 == 1 { wy } else { 256 - wy });
        let inside = x >= 0 && y >= 0 && x < rw && y < rh;
        let t = if inside {
            y as usize * rw as usize + x as usize
        } else {
            usize::MAX
        };
        let ok = matches!((f.layer.get(t), f.depth.get(t)), (Some(&l), Some(&d)) if l == layer && (d - depth).abs() <= tol);
        let color = f.color.get(t);
        match (ok, color) {
            (true, Some(c)) => {
                let c = u32::from_le_bytes(*c) as u64;
                lo += wt as u64 * ((c & 0xff) | ((c & 0xff_0000) << 16));
                hi += wt as u64 * (((c >> 8) & 0xff) | ((c & 0xff00_0000) << 8));
                total += wt;
            }
            _ if k == nearest => return None,
            _ => {}
        }
    }
    let t = total.max(1) as u64;
    let r = |v: u64, sh: u32| ((((v >> sh) & 0xffff_ffff) + (t >> 1)) / t).min(255) as u32;
    Some(r(lo, 0) | (r(hi, 0) << 8) | (r(lo, 32) << 16) | (r(hi, 32) << 24))
}
