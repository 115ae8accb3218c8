//! Intralayer hole filling by Elliptical Weighted Average interpolation.
//!
//! Greene and Heckbert's EWA filter with Zwicker et al.'s resampling kernel: a reference sample
//! `u_k` that the transfer carries to `m(u_k)` contributes to a target point `x` the weight
//!
//! ```text
//! w_k(x) = exp(-1/2 (x - m(u_k))^T V^-1 (x - m(u_k))),   V = J V_r J^T + V_h
//! ```
//!
//! with `J` the 2x2 Jacobian of the transfer at the sample, `V_r` the reconstruction kernel of
//! the reference grid (variance [`EwaSettings::reconstruction_variance`], reference pixels²) and
//! `V_h` the low-pass of the target grid ([`EwaSettings::lowpass_variance`], target pixels²).
//! Where the transfer magnifies, `J` is large and so is the kernel: the holes it leaves between
//! transferred samples are covered, whatever the magnification (a one-pixel crack or the lattice
//! of gaps of a 4x zoom alike).
//!
//! # Evaluation
//! The kernel is evaluated where it is cheapest and exact for the surface the hole lies on. For
//! a hole pixel `x` of an intralayer hole, [`classify`](crate::holes::classify) gives its
//! nearest covered pixel (the *anchor*). The anchor's winning reference pixel `x_s` and its
//! depth neighbours define the local surface, the plane `rho(u) = rho_s + g . (u - x_s)` in the
//! reference's pixel coordinates; on it the transfer's Jacobian at `x_s` is
//! `J = (c_j,xy - m c_j,z + g_j (b4_xy - m b4_z)) / g_z` (`c_j` the columns of `B`, `m` where
//! `x_s` lands, `g_z` the third coordinate of `B x_s + rho_s b4`), and `x` comes back to the
//! reference at `u = x_s + J^-1 (x - m)`. With `d = J d_ref` for affine neighbourhoods,
//!
//! ```text
//! d^T (J V_r J^T + V_h)^-1 d = d_ref^T (V_r + J^-1 V_h J^-T)^-1 d_ref,
//! ```
//!
//! so the sum over reference samples becomes a sum over the reference pixels around `u` with the
//! texture-space ellipse `V_r + J^-1 V_h J^-T`: only as many taps as the ellipse covers, and the
//! reference samples need not have won a target pixel. Taps are restricted to the anchor's layer
//! and to depths on the anchor's surface, the weights are normalised, and a table of the
//! Gaussian replaces `exp` (as Greene and Heckbert did). The ellipse's half-axes are capped at
//! [`EwaSettings::max_radius`] reference pixels, and hole pixels farther than `max_radius`
//! target pixels from any sample are not filled.
//!
//! Where the view magnifies the reference (a target pixel's step maps within one reference
//! pixel), `J^-1 V_h J^-T` is smaller than `V_h` and the reconstruction kernel `V_r` shapes the
//! sum. There, by default ([`EwaSettings::bilinear_when_magnified`]), the reconstruction is the
//! tent instead of the Gaussian: the bilinear interpolation of the four taps around `u`, when
//! all four lie on the anchor's surface (else the Gaussian sum runs). That is the interpolation
//! of an exact-geometry oracle resampling the reference, and a quarter of the taps, and on
//! magnified textures closer to the exact render than the Gaussian
//! (`tests/pipeline/transfer.rs`, `magnified_holes_are_the_bilinear_interpolation_at_their_preimage`).
//!
//! When the surface behind the hole is not in the reference (a disocclusion inside one layer:
//! the taps around `u` lie on another surface and carry less than
//! [`EwaSettings::min_support`] of the kernel's mass), the pixel is filled in the target
//! instead, from the covered pixels of its layer around it that lie on the farthest surface
//! there (a disocclusion shows what is behind); where the reference shows a farther surface than
//! the anchor's at the preimage (the anchor is a silhouette), only pixels farther than the
//! anchor, else the pixel is left to completion. Hole pixels whose preimage is outside the
//! reference image altogether are left alone.
//!
//! Covered pixels are never changed; only pixels of intralayer holes are written.

use glam::Vec2;

use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::holes::{HoleKind, HoleMap};
use crate::parallel::{task_count, task_pool};
use crate::transfer::{ForwardTransfer, TransferMap, ceil_i32, floor_i32};

/// Parameters of the EWA fill (every field optional in a scene file).
///
/// The defaults (`V_r = 0.2`, `V_h = 0.1`) are smaller than the unit variances of EWA splatting:
/// here the kernel reconstructs the reference inside holes rather than anti-aliasing a
/// minified image; on smooth textures the cracks they fill stay close to bilinear resampling,
/// where unit-sized variances blur them (`tests/pipeline/transfer.rs` measures the fill against the
/// exact render).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct EwaSettings {
    /// `V_r`: variance of the reconstruction kernel on the reference grid, in reference pixels².
    pub reconstruction_variance: f32,
    /// `V_h`: variance of the low-pass on the target grid, in target pixels².
    pub lowpass_variance: f32,
    /// The kernel is cut where the Mahalanobis distance reaches this many standard deviations.
    pub cutoff: f32,
    /// Cap on the kernel's half-axes (reference pixels) and on the distance from the nearest
    /// sample at which a hole pixel is still filled (target pixels).
    pub max_radius: u32,
    /// Relative depth difference within which a tap counts as on the anchor's surface.
    pub depth_tolerance: f32,
    /// Least fraction of the kernel's mass the accepted taps must carry for the reference to
    /// fill the pixel.
    pub min_support: f32,
    /// Where the view magnifies the reference (a target pixel's step maps within one reference
    /// pixel along each axis), `J^-1 V_h J^-T` is below `V_h` and the reconstruction kernel
    /// shapes the sum alone. With this set, that reconstruction is the tent (bilinear) one on
    /// the four taps around the preimage instead of the Gaussian: the interpolation the
    /// exact-geometry oracle uses, at a quarter of the taps. Pixels where a tap is off the
    /// anchor's surface (silhouettes, creases) keep the Gaussian sum.
    pub bilinear_when_magnified: bool,
}

impl Default for EwaSettings {
    fn default() -> Self {
        EwaSettings {
            reconstruction_variance: 0.2,
            lowpass_variance: 0.1,
            cutoff: 2.5,
            max_radius: 8,
            depth_tolerance: 0.05,
            min_support: 0.2,
            bilinear_when_magnified: true,
        }
    }
}

impl EwaSettings {
    /// Fails for variances that are not positive, a cutoff outside `(0, 8]`, a radius of 0 or
    /// over 64, or tolerances outside `[0, 1)`.
    pub fn validate(&self) -> Result<()> {
        let pos = |name: &str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(IbrError::Invalid(format!(
                    "EWA setting {name} = {v} must be positive"
                )))
            }
        };
        pos("reconstruction_variance", self.reconstruction_variance)?;
        pos("lowpass_variance", self.lowpass_variance)?;
        if !(self.cutoff > 0.0 && self.cutoff <= 8.0) {
            return Err(IbrError::Invalid(format!(
                "EWA cutoff {} is outside (0, 8]",
                self.cutoff
            )));
        }
        if !(1..=64).contains(&self.max_radius) {
            return Err(IbrError::Invalid(format!(
                "EWA max_radius {} is outside 1..=64",
                self.max_radius
            )));
        }
        for (name, v) in [
            ("depth_tolerance", self.depth_tolerance),
            ("min_support", self.min_support),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(IbrError::Invalid(format!(
                    "EWA setting {name} = {v} is outside [0, 1)"
                )));
            }
        }
        Ok(())
    }
}

/// What one fill did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FillStats {
    /// Intralayer hole pixels filled from the reference.
    pub filled: usize,
    /// Intralayer hole pixels filled from the surrounding target pixels (disocclusions).
    pub extrapolated: usize,
    /// Intralayer hole pixels left empty (too far from a sample, or outside the reference).
    pub unfilled: usize,
}

/// How many hole pixels ahead [`Ctx::fill_pixels`] prefetches.
const PREFETCH: usize = 16;

const LUT_SIZE: usize = 512;
/// The weight of the kernel's centre in the integer table.
const LUT_ONE: u32 = 4096;

#[derive(Clone, Copy, Debug, Default)]
struct Fill {
    color: [u8; 4],
    depth: f32,
    layer: LayerId,
    /// How the pixel was filled: not at all (0, the default), [`FROM_REFERENCE`] or
    /// [`FROM_TARGET`].
    how: u8,
}

const FROM_REFERENCE: u8 = 1;
const FROM_TARGET: u8 = 2;

/// The EWA filler with its reusable buffers.
#[derive(Clone, Debug, Default)]
pub struct EwaFill {
    /// The intralayer hole pixels of the current fill, row-major.
    todo: Vec<u32>,
    out: Vec<Fill>,
    lut: Vec<u32>,
    lut_cutoff: f32,
    /// [`Ctx::extrapolate`]'s weights (from `lut`).
    spread: Spread,
    /// Set up every hole pixel's anchor afresh (the plain reference) instead of reusing the
    /// set-up of the pixel before when both have one anchor; the same bits (tested).
    plain: bool,
}

/// The largest window radius of [`Ctx::extrapolate`].
const SPREAD_RADIUS: usize = 4;
const SPREAD_SIDE: usize = 2 * SPREAD_RADIUS + 1;

/// Per window radius `r` in `1..=SPREAD_RADIUS`, the Gaussian weight (sigma `r / 2 + 1/2`) of
/// each offset of the window, row-major over `-SPREAD_RADIUS..=SPREAD_RADIUS` squared: table
/// `r - 1` is `SPREAD_AREA` weights from `(r - 1) * SPREAD_AREA`.
type Spread = Vec<u32>;
const SPREAD_AREA: usize = SPREAD_SIDE * SPREAD_SIDE;

/// [`Spread`] from the Gaussian table `lut` (indexed by `q * lut_scale` for `q` in variances).
fn spread_weights(lut: &[u32], lut_scale: f32) -> Spread {
    let mut out = vec![0; SPREAD_AREA * SPREAD_RADIUS];
    let qmax = (LUT_SIZE - 1) as f32;
    for (k, table) in out.chunks_exact_mut(SPREAD_AREA).enumerate() {
        let sigma = 0.5 * (k + 1) as f32 + 0.5;
        let scale = lut_scale / (sigma * sigma);
        for (i, wt) in table.iter_mut().enumerate() {
            let dx = (i % SPREAD_SIDE) as f32 - SPREAD_RADIUS as f32;
            let dy = (i / SPREAD_SIDE) as f32 - SPREAD_RADIUS as f32;
            let q = ((dx * dx + dy * dy) * scale).min(qmax);
            *wt = lut.get(q as usize).copied().unwrap_or(0);
        }
    }
    out
}

/// Read-only inputs of one fill.
struct Ctx<'a> {
    frame: &'a Frame,
    holes: &'a HoleMap,
    views: &'a [&'a ReferenceView],
    maps: &'a [TransferMap],
    transfer: &'a ForwardTransfer,
    s: EwaSettings,
    lut: &'a [u32],
    lut_scale: f32,
    spread: &'a [u32],
    /// Kernel mass inside the cutoff for unit variance: 2 pi (1 - exp(-c^2 / 2)).
    unit_mass: f32,
    /// `floor(2^42 / w) + 1` for the frame's width `w`: `(p * row_inv) >> 42 = p / w` exactly
    /// for `p < 2^28` and `w <= 2^14` (the frame size limit).
    row_inv: u64,
    /// [`EwaFill::plain`].
    plain: bool,
}

/// What the fill of a hole pixel takes from its anchor alone, the same for every pixel with
/// that anchor (see [`Ctx::anchored`]): the local surface of the anchor's reference sample
/// and the transfer's inverse Jacobian on it.
#[derive(Clone, Copy)]
struct Anchored<'a> {
    f: &'a Frame,
    map: &'a TransferMap,
    layer: LayerId,
    /// The reference sample's pixel centre, inverse depth and inverse-depth gradient.
    xs: f32,
    ys: f32,
    rho_s: f32,
    gx: f32,
    gy: f32,
    /// Where the sample lands in the view.
    m: Vec2,
    /// `J^-1`, view to reference.
    kinv: [f32; 4],
}

/// Why a hole pixel is not taken from the reference: no preimage there (`Outside`), or too
/// little of the kernel on the anchor's surface (`past`: a farther surface shows there).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Miss {
    Outside,
    Off { past: bool },
}

impl EwaFill {
    /// Empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Fills the intralayer holes of `frame` that `holes` found, from the references `views` the
    /// frame was transferred from by `transfer` (same order as given to
    /// [`ForwardTransfer::run`]). Only intralayer hole pixels are written; filled ones become
    /// covered with the layer of their hole.
    pub fn fill(
        &mut self,
        frame: &mut Frame,
        holes: &HoleMap,
        transfer: &ForwardTransfer,
        views: &[&ReferenceView],
        settings: &EwaSettings,
    ) -> Result<FillStats> {
        settings.validate()?;
        if views.len() != transfer.maps().len() {
            return Err(IbrError::Invalid(format!(
                "EWA fill: {} reference views given, the transfer used {}",
                views.len(),
                transfer.maps().len()
            )));
        }
        if holes.width() != frame.width() || holes.height() != frame.height() {
            return Err(IbrError::SizeMismatch {
                what: "hole map".into(),
                got_w: holes.width(),
                got_h: holes.height(),
                want_w: frame.width(),
                want_h: frame.height(),
            });
        }
        let n = frame.len();
        if transfer.target_len() != n || frame.layer.len() != n {
            return Err(IbrError::Invalid(
                "EWA fill: transfer buffers do not match the frame".into(),
            ));
        }
        if self.lut.len() != LUT_SIZE || self.lut_cutoff != settings.cutoff {
            let c2 = settings.cutoff * settings.cutoff;
            self.lut = (0..LUT_SIZE)
                .map(|k| {
                    ((-0.5 * (k as f32 + 0.5) * c2 / LUT_SIZE as f32).exp() * LUT_ONE as f32) as u32
                })
                .collect();
            self.lut_cutoff = settings.cutoff;
            self.spread = spread_weights(&self.lut, LUT_SIZE as f32 / c2);
        }
        // Only intralayer pixels are filled: listing them first keeps the exterior out of the
        // tasks, which then get equal shares of real work.
        self.todo.clear();
        self.todo.extend(
            holes
                .hole_pixels_by_row()
                .iter()
                .filter(|&&p| holes.kind(p as usize) == Some(HoleKind::Intralayer)),
        );
        let pixels = &self.todo[..];
        self.out.clear();
        self.out.resize(pixels.len(), Fill::default());
        let c2 = settings.cutoff * settings.cutoff;
        let ctx = Ctx {
            frame,
            holes,
            views,
            maps: transfer.maps(),
            transfer,
            s: *settings,
            lut: &self.lut,
            lut_scale: LUT_SIZE as f32 / c2,
            spread: &self.spread,
            unit_mass: std::f32::consts::TAU * (1.0 - (-0.5 * c2).exp()),
            row_inv: (1u64 << 42) / frame.width().max(1) as u64 + 1,
            plain: self.plain,
        };
        if !pixels.is_empty() {
            let tasks = task_count(pixels.len().div_ceil(256));
            let per = pixels.len().div_ceil(tasks);
            let ctx = &ctx;
            task_pool().scope(|scope| {
                for (out, px) in self.out.chunks_mut(per).zip(pixels.chunks(per)) {
                    scope.spawn(async move { ctx.fill_pixels(out, px) });
                }
            });
        }
        let mut stats = FillStats::default();
        for (o, &p) in self.out.iter().zip(pixels) {
            let p = p as usize;
            match o.how {
                FROM_REFERENCE | FROM_TARGET => {
                    if o.how == FROM_REFERENCE {
                        stats.filled += 1;
                    } else {
                        stats.extrapolated += 1;
                    }
                    if let (Some(c), Some(d), Some(l)) = (
                        frame.color.get_mut(p),
                        frame.depth.get_mut(p),
                        frame.layer.get_mut(p),
                    ) {
                        *c = o.color;
                        *d = o.depth;
                        *l = o.layer;
                    }
                }
                _ => stats.unfilled += 1,
            }
        }
        Ok(stats)
    }
}

/// The bilinear interpolation of reference `f` at `u` (pixel coordinates, centres at `+ 1/2`)
/// from the four taps around it, when all four are inside the image, of layer `layer` and on
/// the surface whose inverse depth at tap `(i, j)` is `rho(i, j)` (within `tol`); `None`
/// otherwise, for the Gaussian sum to handle.
#[inline(always)]
fn tent(
    f: &Frame,
    layer: LayerId,
    u: Vec2,
    rho: impl Fn(usize, usize) -> f32,
    tol: f32,
) -> Option<[u8; 4]> {
    let (gx, gy) = (u.x - 0.5, u.y - 0.5);
    let (x0, y0) = (gx.floor(), gy.floor());
    let (fx, fy) = (gx - x0, gy - y0);
    let (w, h) = (f.width() as usize, f.height() as usize);
    if !(x0 >= 0.0 && y0 >= 0.0 && x0 + 1.0 < w as f32 && y0 + 1.0 < h as f32) {
        return None;
    }
    let (x0, y0) = (x0 as usize, y0 as usize);
    let tl = y0 * w + x0;
    let (l, d, c) = (
        f.layer.get(tl..tl + w + 2)?,
        f.depth.get(tl..tl + w + 2)?,
        f.color.get(tl..tl + w + 2)?,
    );
    let mut acc = [0.0f32; 4];
    for (k, (o, wt)) in [
        (0, (1.0 - fx) * (1.0 - fy)),
        (1, fx * (1.0 - fy)),
        (w, (1.0 - fx) * fy),
        (w + 1, fx * fy),
    ]
    .into_iter()
    .enumerate()
    {
        let plane = rho(x0 + (k & 1), y0 + (k >> 1));
        if l[o] != layer || !((d[o] * plane - 1.0).abs() <= tol) {
            return None;
        }
        for (a, &v) in acc.iter_mut().zip(&c[o]) {
            *a += wt * v as f32;
        }
    }
    // The weights sum to 1: no normalisation; `as u8` saturates.
    Some(acc.map(|v| (v + 0.5) as u8))
}

impl Ctx<'_> {
    crate::cpu::dispatch! {
        /// Fills hole pixels `px` into `out`.
        fn fill_pixels / fill_pixels_wide = fill_pixels_body(&self, out: &mut [Fill], px: &[u32])
    }

    /// Hole pixels come row by row, and the pixels of a hole's run on one row mostly share
    /// their anchor: its set-up ([`Ctx::anchored`]) is reused from the pixel before then.
    #[inline(always)]
    fn fill_pixels_body(&self, out: &mut [Fill], px: &[u32]) {
        let mut last: Option<(usize, Option<Anchored<'_>>)> = None;
        for (j, (o, &p)) in out.iter_mut().zip(px).enumerate() {
            // The hole pixels are sparse in buffers larger than the caches, and each one's
            // loads depend on the one before (pixel, anchor, sample, the reference around the
            // sample): the first three are prefetched, for pixels PREFETCH, PREFETCH / 2 and
            // PREFETCH / 4 ahead.
            if let Some(&q) = px.get(j + PREFETCH) {
                self.holes.prefetch_anchor(q as usize);
            }
            if let Some(a) = px
                .get(j + PREFETCH / 2)
                .and_then(|&q| self.holes.stored_anchor(q as usize))
            {
                self.transfer.prefetch_sample(a);
                crate::cpu::prefetch(&self.frame.layer, a);
            }
            if let Some(&q) = px.get(j + PREFETCH / 4) {
                self.prefetch_reference(q as usize);
            }
            *o = self.fill_pixel(p as usize, &mut last);
        }
    }

    /// Prefetches the reference pixels that the set-up of hole pixel `p`'s anchor reads (the
    /// sample and its neighbours above and below, whose rows also hold the taps of most
    /// preimages). It changes no value.
    #[inline(always)]
    fn prefetch_reference(&self, p: usize) {
        let Some((r, s)) = self
            .holes
            .stored_anchor(p)
            .and_then(|a| self.transfer.sample(a))
        else {
            return;
        };
        let Some(view) = self.views.get(r) else {
            return;
        };
        let f = &view.frame;
        let rw = f.width() as usize;
        for i in [s.wrapping_sub(rw), s, s + rw] {
            crate::cpu::prefetch(&f.depth, i);
            crate::cpu::prefetch(&f.layer, i);
        }
        crate::cpu::prefetch(&f.color, s);
    }

    /// Fills hole pixel `p`; `last` is the anchor of the pixel before and its set-up.
    #[inline(always)]
    fn fill_pixel<'b>(
        &'b self,
        p: usize,
        last: &mut Option<(usize, Option<Anchored<'b>>)>,
    ) -> Fill {
        let none = Fill::default();
        let Some((a, dist)) = self.holes.anchor(p) else {
            return none;
        };
        if dist as u32 > self.s.max_radius {
            return none;
        }
        let anchored = match *last {
            Some((la, an)) if la == a && !self.plain => an,
            _ => {
                let an = self.anchored(a);
                *last = Some((a, an));
                an
            }
        };
        let Some(an) = anchored else {
            return none;
        };
        // `p / w` by a multiplication (see `row_inv`).
        let py = ((p as u64 * self.row_inv) >> 42) as usize;
        let px = p - py * self.frame.width() as usize;
        let x = Vec2::new(px as f32 + 0.5, py as f32 + 0.5);
        match self.sample_reference(&an, x) {
            Ok(f) => f,
            // Looking past the anchor's surface, only a farther one may fill the pixel.
            Err(Miss::Off { past }) => {
                let beyond = past.then(|| self.frame.depth[a] * (1.0 + self.s.depth_tolerance));
                self.extrapolate(p, an.layer, dist, beyond)
            }
            Err(Miss::Outside) => none,
        }
    }

    /// The set-up of the fill around anchor `a` (see [`Anchored`]); `None` where it has no
    /// sample, or the transfer there has no inverse (no hole pixel it anchors is filled).
    #[inline(always)]
    fn anchored(&self, a: usize) -> Option<Anchored<'_>> {
        let (Some((r, sx, sy)), Some(&layer)) =
            (self.transfer.sample_xy(a), self.frame.layer.get(a))
        else {
            return None;
        };
        let (Some(view), Some(map)) = (self.views.get(r), self.maps.get(r)) else {
            return None;
        };
        let (sx, sy) = (sx as usize, sy as usize);
        let f = &view.frame;
        let rw = f.width() as usize;
        let rh = f.height() as usize;
        let s = sy * rw + sx;
        let (Some(&ds), true) = (f.depth.get(s), sx < rw && sy < rh) else {
            return None;
        };
        let tol = self.s.depth_tolerance;
        let rho_s = 1.0 / ds;
        // Inverse-depth gradient from the neighbours on the same surface (central where both
        // sides are, one-sided otherwise).
        let rho_at = |ok: bool, i: usize| -> Option<f32> {
            let (d, l) = (*f.depth.get(i)?, *f.layer.get(i)?);
            (ok && l == layer && (d - ds).abs() <= tol * ds).then(|| 1.0 / d)
        };
        let grad = |lo: Option<f32>, hi: Option<f32>| match (lo, hi) {
            (Some(l), Some(h)) => 0.5 * (h - l),
            (Some(l), None) => rho_s - l,
            (None, Some(h)) => h - rho_s,
            (None, None) => 0.0,
        };
        let gx = grad(
            rho_at(sx > 0, s.wrapping_sub(1)),
            rho_at(sx + 1 < rw, s + 1),
        );
        let gy = grad(
            rho_at(sy > 0, s.wrapping_sub(rw)),
            rho_at(sy + 1 < rh, s + rw),
        );
        // Where the anchor's sample lands, and the transfer's Jacobian there on the local plane
        // rho(u) = rho_s + g . (u - x_s): with g(u) = B u + rho(u) b4 and m = g_xy / g_z,
        // dm/du_j = (c_j,xy - m c_j,z + g_j (b4_xy - m b4_z)) / g_z.
        let k = map.kernel();
        let (xs, ys) = (sx as f32 + 0.5, sy as f32 + 0.5);
        let h = k.point(k.row_start(ys), xs, ds);
        if !(h.z > 0.0) {
            return None;
        }
        let m = Vec2::new(h.x / h.z, h.y / h.z);
        // One reciprocal each for g_z and det J (divisions are the slow part of this setup).
        let igz = 1.0 / (h.z * rho_s);
        let (px, py) = (k.b4.x - m.x * k.b4.z, k.b4.y - m.y * k.b4.z);
        let j00 = (k.c0.x - m.x * k.c0.z + gx * px) * igz;
        let j10 = (k.c0.y - m.y * k.c0.z + gx * py) * igz;
        let j01 = (k.c1.x - m.x * k.c1.z + gy * px) * igz;
        let j11 = (k.c1.y - m.y * k.c1.z + gy * py) * igz;
        let det = j00 * j11 - j01 * j10;
        if !(det.abs() > 1e-12) || !det.is_finite() {
            return None;
        }
        // K = J^-1 (target to reference).
        let idet = 1.0 / det;
        let kinv = [j11 * idet, -j01 * idet, -j10 * idet, j00 * idet];
        Some(Anchored {
            f,
            map,
            layer,
            xs,
            ys,
            rho_s,
            gx,
            gy,
            m,
            kinv,
        })
    }

    /// The EWA sum over reference pixels around the preimage of `x` on the anchor's surface
    /// `an`, or why the reference cannot give it ([`Miss`]).
    #[inline(always)]
    fn sample_reference(&self, an: &Anchored<'_>, x: Vec2) -> std::result::Result<Fill, Miss> {
        let Anchored {
            f,
            map,
            layer,
            xs,
            ys,
            rho_s,
            gx,
            gy,
            m,
            kinv: [k00, k01, k10, k11],
        } = *an;
        let rw = f.width() as usize;
        let rh = f.height() as usize;
        let tol = self.s.depth_tolerance;
        let k = map.kernel();
        // The hole pixel's preimage by the affine map.
        let d = x - m;
        let u = Vec2::new(xs + k00 * d.x + k01 * d.y, ys + k10 * d.x + k11 * d.y);
        let rho_u = rho_s + gx * (u.x - xs) + gy * (u.y - ys);
        if !(rho_u > 0.0) {
            return Err(Miss::Outside);
        }
        // Target depth of the preimage on the local plane: g_z / rho with g = B u + rho b4.
        let depth_at_u = (k.c0.z * u.x + k.c1.z * u.y + k.c2.z + rho_u * k.b4.z) / rho_u;
        if !(depth_at_u > 0.0 && depth_at_u.is_finite()) {
            // The local plane passes behind the view's camera there (a surface seen edge-on):
            // no preimage that the view can show (found by tests/pipeline/invariants.rs).
            return Err(Miss::Outside);
        }
        let depth_at_u = || depth_at_u;
        let magnified = k00 * k00 + k01 * k01 <= 1.0 && k10 * k10 + k11 * k11 <= 1.0;
        if self.s.bilinear_when_magnified
            && magnified
            && let Some(color) = tent(
                f,
                layer,
                u,
                |i, j| rho_s + gx * (i as f32 + 0.5 - xs) + gy * (j as f32 + 0.5 - ys),
                tol,
            )
        {
            return Ok(Fill {
                color,
                depth: depth_at_u(),
                layer,
                how: FROM_REFERENCE,
            });
        }
        // Zwicker's resampling kernel in reference coordinates: V_r + K V_h K^T.
        let (vr, vh) = (self.s.reconstruction_variance, self.s.lowpass_variance);
        let vxx = vr + vh * (k00 * k00 + k01 * k01);
        let vxy = vh * (k00 * k10 + k01 * k11);
        let vyy = vr + vh * (k10 * k10 + k11 * k11);
        let vdet = vxx * vyy - vxy * vxy;
        if !(vdet > 0.0) || !vdet.is_finite() {
            return Err(Miss::Outside);
        }
        let inv_vdet = 1.0 / vdet;
        let (qxx, qxy, qyy) = (vyy * inv_vdet, -vxy * inv_vdet, vxx * inv_vdet);
        let c = self.s.cutoff;
        let cap = self.s.max_radius as f32;
        let rx = (c * vxx.sqrt()).min(cap);
        let ry = (c * vyy.sqrt()).min(cap);
        // Far outside the reference (or NaN): no taps.
        let limit = (rw.max(rh) as f32) * 4.0 + 64.0;
        if !(u.x.abs() < limit && u.y.abs() < limit) {
            return Err(Miss::Outside);
        }
        let inside = u.x >= 0.0 && u.y >= 0.0 && u.x <= rw as f32 && u.y <= rh as f32;
        // Computed only when the taps fail: is a farther surface than the plane at u?
        let miss = || {
            if !inside {
                return Miss::Outside;
            }
            let t = (u.y as usize).min(rh - 1) * rw + (u.x as usize).min(rw - 1);
            let past = f.layer.get(t).is_some_and(|&l| l != NO_LAYER)
                && f.depth.get(t).is_some_and(|&d| d * rho_u > 1.0 + tol);
            Miss::Off { past }
        };
        let i0 = ceil_i32(u.x - 0.5 - rx).max(0);
        let i1 = floor_i32(u.x - 0.5 + rx).min(rw as i32 - 1);
        let j0 = ceil_i32(u.y - 0.5 - ry).max(0);
        let j1 = floor_i32(u.y - 0.5 + ry).min(rh as i32 - 1);
        if !(i0 <= i1 && j0 <= j1) {
            return Err(miss());
        }
        let (i0, i1, j0, j1) = (i0 as usize, i1 as usize, j0 as usize, j1 as usize);
        let c2 = c * c;
        // Integer weights, the channels in two 32-bit lanes of a u64 each.
        let (mut lo, mut hi, mut wsum) = (0u64, 0u64, 0u32);
        for j in j0..=j1 {
            let dy = j as f32 + 0.5 - u.y;
            let row = j * rw;
            let rho_row = rho_s + gy * (j as f32 + 0.5 - ys);
            let (Some(layers), Some(depths), Some(colors)) = (
                f.layer.get(row + i0..=row + i1),
                f.depth.get(row + i0..=row + i1),
                f.color.get(row + i0..=row + i1),
            ) else {
                continue;
            };
            for (k, ((&l, &dd), col)) in layers.iter().zip(depths).zip(colors).enumerate() {
                let i = i0 + k;
                let dx = i as f32 + 0.5 - u.x;
                let q = qxx * dx * dx + 2.0 * qxy * dx * dy + qyy * dy * dy;
                let rho_plane = rho_row + gx * (i as f32 + 0.5 - xs);
                if !(q < c2) || l != layer || !((dd * rho_plane - 1.0).abs() <= tol) {
                    continue;
                }
                let wt = self
                    .lut
                    .get((q * self.lut_scale) as usize)
                    .copied()
                    .unwrap_or(0);
                let cc = u32::from_le_bytes(*col) as u64;
                lo += wt as u64 * ((cc & 0xff) | ((cc & 0xff_0000) << 16));
                hi += wt as u64 * (((cc >> 8) & 0xff) | ((cc & 0xff00_0000) << 8));
                wsum += wt;
            }
        }
        let mass = self.unit_mass * vdet.sqrt();
        if wsum == 0 || (wsum as f32) < self.s.min_support * mass * LUT_ONE as f32 {
            return Err(miss());
        }
        let t = wsum as u64;
        let r = |v: u64, sh: u32| ((((v >> sh) & 0xffff_ffff) + (t >> 1)) / t).min(255) as u8;
        Ok(Fill {
            color: [r(lo, 0), r(hi, 0), r(lo, 32), r(hi, 32)],
            depth: depth_at_u(),
            layer,
            how: FROM_REFERENCE,
        })
    }

    /// Fills from the target: the covered pixels of `layer` within the pixel's distance to the
    /// hole border (plus one, at most 4), on the farthest surface there, Gaussian-weighted by
    /// distance ([`Spread`]); with `beyond`, only those farther than it (none: left empty for
    /// completion, which sees the whole hole, when the far side is out of the window's reach).
    fn extrapolate(&self, p: usize, layer: LayerId, dist: u16, beyond: Option<f32>) -> Fill {
        let floor = beyond.unwrap_or(0.0);
        let f = self.frame;
        let w = f.width() as usize;
        let h = f.height() as usize;
        let r = (dist as usize + 1)
            .min(SPREAD_RADIUS)
            .min(self.s.max_radius as usize);
        let Some(spread) = r
            .checked_sub(1)
            .and_then(|k| self.spread.get(k * SPREAD_AREA..(k + 1) * SPREAD_AREA))
        else {
            return Fill::default();
        };
        let (px, py) = (p % w, p / w);
        let (x0, x1) = (px.saturating_sub(r), (px + r).min(w - 1));
        let (y0, y1) = (py.saturating_sub(r), (py + r).min(h - 1));
        let rows = || {
            (y0..=y1).filter_map(move |y| {
                let a = y * w + x0;
                let b = y * w + x1;
                Some((
                    y,
                    f.layer.get(a..=b)?,
                    f.depth.get(a..=b)?,
                    f.color.get(a..=b)?,
                ))
            })
        };
        let mut zmax = 0.0f32;
        for (_, layers, depths, _) in rows() {
            for (&l, &d) in layers.iter().zip(depths) {
                zmax = if l == layer && d > zmax { d } else { zmax };
            }
        }
        if !(zmax > 0.0 && zmax > floor) {
            return Fill::default();
        }
        let zmin = (zmax * (1.0 - self.s.depth_tolerance)).max(floor);
        // Integer weights, the channels in two 32-bit lanes of a u64 each (as the EWA sum).
        let (mut lo, mut hi, mut wsum) = (0u64, 0u64, 0u32);
        let mut dacc = 0.0f32;
        for (y, layers, depths, colors) in rows() {
            // Window offsets: row `y - py`, columns from `x0 - px`, both within the radius.
            let first = (y + SPREAD_RADIUS - py) * SPREAD_SIDE + x0 + SPREAD_RADIUS - px;
            let Some(weights) = spread.get(first..first + layers.len()) else {
                continue;
            };
            for (((&l, &d), col), &wt) in layers.iter().zip(depths).zip(colors).zip(weights) {
                if l != layer || d < zmin {
                    continue;
                }
                let cc = u32::from_le_bytes(*col) as u64;
                lo += wt as u64 * ((cc & 0xff) | ((cc & 0xff_0000) << 16));
                hi += wt as u64 * (((cc >> 8) & 0xff) | ((cc & 0xff00_0000) << 8));
                dacc += wt as f32 * d;
                wsum += wt;
            }
        }
        if wsum == 0 {
            return Fill::default();
        }
        let t = wsum as u64;
        let c = |v: u64, sh: u32| ((((v >> sh) & 0xffff_ffff) + (t >> 1)) / t).min(255) as u8;
        Fill {
            color: [c(lo, 0), c(hi, 0), c(lo, 32), c(hi, 32)],
            depth: dacc / wsum as f32,
            layer,
            how: FROM_TARGET,
        }
    }
}

#[cfg(test)]
mod tests;
