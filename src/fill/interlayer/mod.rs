//! Filling interlayer holes from the original layers (paper: "Filling interlayer holes").
//!
//! An interlayer hole is where a novel view disoccludes something that the composite hides: the
//! pixel is bordered by two or more layers, and interpolating across it would blend their
//! textures. Both methods here take each hole pixel from exactly one layer:
//!
//! - [`fill_forward`]: transfer every *unexposed* pixel of every layer (the pixels its drawings
//!   have that the composite does not show) into the view; depth is tested only at interlayer
//!   hole pixels and the nearest sample wins. Each sample covers the footprint its neighbours
//!   span in the view, so magnification leaves no cracks.
//! - [`fill_inverse`]: for each hole pixel, search the epipolar line of that pixel in each
//!   reference view, over the depth range of each layer, for a pixel of that layer that transfers
//!   onto it; among candidates of several layers the frontmost wins.
//!
//! Both read the layers' drawings into the reference viewpoints, so on exact data they agree.

use glam::{DVec2, DVec3};

use crate::camera::Camera;
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER};
use crate::parallel::{task_count, task_pool};
use crate::transfer::TransferMap;

use crate::drawing::{CachedComposite, LayerDrawing, PixelRect};

mod forward;

pub use forward::{InterlayerScratch, fill_forward, fill_forward_from, fill_forward_reference};

/// Largest footprint (in view pixels, per axis) one forward-mapped sample may cover: larger
/// stretches are depth discontinuities within the layer, not surface.
pub(super) const MAX_FOOTPRINT: f64 = 6.0;

/// Pixels filled by an interlayer method.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InterlayerStats {
    /// Interlayer hole pixels before filling.
    pub hole_pixels: usize,
    /// Of those, how many got a layer's sample.
    pub filled: usize,
    /// Samples transferred (forward) or reference pixels tested (inverse).
    pub work: usize,
}

/// A hole pixel that is already covered when the fill starts (an estimate a caller put there)
/// is replaced only by a sample nearer than its depth times `1 + CEILING_MARGIN`: a sample
/// behind that surface is hidden by it.
pub const CEILING_MARGIN: f32 = 0.05;

/// The depth a sample must be nearer than to fill hole pixel `t`.
#[inline]
fn ceiling(frame: &Frame, t: usize) -> f32 {
    if frame.layer[t] == NO_LAYER {
        f32::INFINITY
    } else {
        frame.depth[t] * (1.0 + CEILING_MARGIN)
    }
}

/// A layer sample competing for a hole pixel. Both methods keep the least by
/// `(depth, reference, layer, pixel)`, so that on exact data they pick the same sample even among
/// samples at equal depth.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Candidate {
    depth: f32,
    reference: u16,
    layer: LayerId,
    pixel: u32,
}

impl Candidate {
    const NONE: Candidate = Candidate {
        depth: f32::INFINITY,
        reference: u16::MAX,
        layer: NO_LAYER,
        pixel: u32::MAX,
    };

    #[inline]
    fn beats(&self, other: &Candidate) -> bool {
        (self.depth, self.reference, self.layer, self.pixel)
            < (other.depth, other.reference, other.layer, other.pixel)
    }
}

/// The view pixels a layer sample covers: the sample lands at `p` and spans half the distance
/// to where its right and lower neighbours of the same layer land (at least half a pixel).
/// Returns the depth in the view and the covered pixel rectangle `[x0, x1) x [y0, y1)`, not
/// clipped to the view.
#[inline]
fn footprint(map: &TransferMap, d: &LayerDrawing, x: u32, y: u32) -> Option<(f32, [i64; 4])> {
    let own = transfer_pixel(map, d, x, y)?;
    spread(
        own,
        [
            transfer_pixel(map, d, x + 1, y),
            transfer_pixel(map, d, x, y + 1),
        ],
    )
}

/// [`footprint`] from the transfers of the sample and of its right and lower neighbours.
#[inline]
fn spread((p, z): (DVec2, f64), neighbours: [Option<(DVec2, f64)>; 2]) -> Option<(f32, [i64; 4])> {
    let mut half = DVec2::splat(0.5);
    for (q, _) in neighbours.into_iter().flatten() {
        let dq = (q - p).abs();
        if dq.x < MAX_FOOTPRINT && dq.y < MAX_FOOTPRINT {
            half = half.max(dq * 0.5 + DVec2::splat(0.05));
        }
    }
    Some((
        z as f32,
        [
            (p.x - half.x).round() as i64,
            (p.x + half.x).round() as i64,
            (p.y - half.y).round() as i64,
            (p.y + half.y).round() as i64,
        ],
    ))
}

/// Inverse mapping. For each interlayer hole pixel, walk its epipolar line in every reference
/// view over each layer's depth range, test the layer's unexposed samples beside the line, and
/// keep the frontmost whose footprint (as [`fill_forward`] spreads it) covers the pixel.
///
/// `tolerance` (view pixels, at least 0.5) widens every footprint's half extent to at least
/// that much: 0.5 is the forward method's own footprint, larger values accept samples that land
/// a little off (inexact geometry).
///
/// Cost: per hole pixel, the stretch of each epipolar line that passes within a pixel of the
/// rectangle holding the layer's unexposed samples in that reference (layers that hide nothing
/// there are skipped); hole pixels are searched in parallel bands on the task pool. The walk
/// visits the same line pixels as a walk over the layer's whole drawing, so the result is the
/// same ([`fill_inverse_unrestricted`], `tests/pipeline/environment.rs`).
pub fn fill_inverse(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
    tolerance: f64,
) -> Result<InterlayerStats> {
    let all: Vec<usize> = (0..composite.views.len()).collect();
    inverse(
        frame, hole, camera, composite, drawings, &all, tolerance, true,
    )
}

/// [`fill_inverse`] searching the composite's reference views `references` only (indices into
/// `composite.views`; the others are skipped), as [`fill_forward_from`] does.
pub fn fill_inverse_from(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
    references: &[usize],
    tolerance: f64,
) -> Result<InterlayerStats> {
    inverse(
        frame, hole, camera, composite, drawings, references, tolerance, true,
    )
}

/// [`fill_inverse`] walking every epipolar line over the whole of each layer's drawing: the
/// plain reference the restricted walk is tested against.
#[doc(hidden)]
pub fn fill_inverse_unrestricted(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
    tolerance: f64,
) -> Result<InterlayerStats> {
    let all: Vec<usize> = (0..composite.views.len()).collect();
    inverse(
        frame, hole, camera, composite, drawings, &all, tolerance, false,
    )
}

/// Side of the square tiles of [`Hidden`], as a shift.
const TILE_SHIFT: u32 = 3;

/// Where one layer hides samples in one reference: the rectangle around them and, on tiles of
/// `1 << TILE_SHIFT` pixels, which tiles a line pixel may be in for the one-pixel ring the walk
/// tests around it to reach one of them (the tiles holding one, grown by a tile).
struct Hidden {
    /// The samples' rectangle grown by the ring, for clipping the walk.
    rect: PixelRect,
    /// Tiles per row of the reference.
    columns: usize,
    rows: usize,
    /// Per tile, whether a line pixel there may reach an unexposed sample (all `true` for the
    /// unrestricted walk).
    reach: Vec<bool>,
}

impl Hidden {
    /// Whether the ring around line pixel `(x, y)` may hold an unexposed sample. Pixels beyond
    /// the reference are clamped to it: their ring reaches at most its border tiles.
    #[inline]
    fn reaches(&self, x: i64, y: i64) -> bool {
        let size = 1i64 << TILE_SHIFT;
        let tx = (x.clamp(0, self.columns as i64 * size - 1) >> TILE_SHIFT) as usize;
        let ty = (y.clamp(0, self.rows as i64 * size - 1) >> TILE_SHIFT) as usize;
        self.reach[ty * self.columns + tx]
    }

    /// The tiles of the unexposed samples `list` (indices into a `width x height` reference,
    /// increasing), grown by one tile.
    fn new(list: &[u32], width: u32, height: u32) -> Option<Hidden> {
        let (first, last) = (*list.first()? as usize, *list.last()? as usize);
        let rw = width as usize;
        let columns = rw.div_ceil(1 << TILE_SHIFT);
        let rows = (height as usize).div_ceil(1 << TILE_SHIFT);
        let mut has = vec![false; columns * rows];
        let (mut x0, mut x1) = (usize::MAX, 0);
        for &i in list {
            let (x, y) = (i as usize % rw, i as usize / rw);
            x0 = x0.min(x);
            x1 = x1.max(x);
            has[(y >> TILE_SHIFT) * columns + (x >> TILE_SHIFT)] = true;
        }
        let mut reach = vec![false; columns * rows];
        for ty in 0..rows {
            for tx in 0..columns {
                if has[ty * columns + tx] {
                    for y in ty.saturating_sub(1)..(ty + 2).min(rows) {
                        for x in tx.saturating_sub(1)..(tx + 2).min(columns) {
                            reach[y * columns + x] = true;
                        }
                    }
                }
            }
        }
        let grow = |v: usize| v.saturating_sub(1) as u32;
        Some(Hidden {
            rect: PixelRect {
                x0: grow(x0),
                y0: grow(first / rw),
                x1: (x1 + 2) as u32,
                y1: (last / rw + 2) as u32,
            },
            columns,
            rows,
            reach,
        })
    }

    /// Everywhere in `bounds` (the unrestricted walk).
    fn everywhere(bounds: PixelRect) -> Hidden {
        Hidden {
            rect: bounds,
            columns: 1,
            rows: 1,
            reach: vec![true],
        }
    }
}

/// What the search of one hole pixel reads.
struct Search<'a> {
    composite: &'a CachedComposite,
    drawings: &'a [&'a [LayerDrawing]],
    maps: Vec<(TransferMap, glam::DMat3)>,
    /// `hidden[k][layer]`: where the layer has unexposed samples in reference `k` (`None`: it
    /// hides nothing there). With `restrict` off, everywhere in the drawing's bounds.
    hidden: Vec<Vec<Option<Hidden>>>,
    /// `rho[k][layer]`: the range of inverse view depth the layer's drawing in reference `k`
    /// can land at ([`view_rho_range`]).
    rho: Vec<Vec<Option<(f64, f64)>>>,
    widen: f64,
    fw: usize,
}

#[allow(clippy::too_many_arguments)]
fn inverse(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
    references: &[usize],
    tolerance: f64,
    restrict: bool,
) -> Result<InterlayerStats> {
    check_mask(frame, hole)?;
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(IbrError::Invalid(format!(
            "inverse mapping tolerance {tolerance} must be finite and not negative"
        )));
    }
    let mut stats = InterlayerStats {
        hole_pixels: hole.iter().filter(|&&h| h).count(),
        ..Default::default()
    };
    if stats.hole_pixels == 0 {
        return Ok(stats);
    }
    let maps: Vec<(TransferMap, glam::DMat3)> = composite
        .views
        .iter()
        .map(|r| {
            let m = TransferMap::new(&r.camera, camera)?;
            Ok((m, m.b().inverse()))
        })
        .collect::<Result<_>>()?;
    let hidden = composite
        .views
        .iter()
        .enumerate()
        .map(|(k, view)| {
            drawings
                .iter()
                .enumerate()
                .map(|(layer, d)| {
                    // A reference not searched hides nothing.
                    if !references.contains(&k) {
                        return None;
                    }
                    let bounds = d.get(k)?.bounds?;
                    if !restrict {
                        return Some(Hidden::everywhere(bounds));
                    }
                    let list = composite.unexposed.get(layer)?.get(k)?;
                    Hidden::new(list, view.frame.width(), view.frame.height())
                })
                .collect()
        })
        .collect();
    let rho = composite
        .views
        .iter()
        .enumerate()
        .map(|(k, _)| {
            drawings
                .iter()
                .map(|d| view_rho_range(&maps.get(k)?.0, d.get(k)?))
                .collect()
        })
        .collect();
    let search = Search {
        composite,
        drawings,
        maps,
        hidden,
        rho,
        widen: (tolerance - 0.5).max(0.0),
        fw: frame.width() as usize,
    };
    let (work, filled) = in_row_bands(frame, hole, |first, hole, c, d, l| {
        search.band(first, hole, c, d, l)
    });
    stats.work += work;
    stats.filled += filled;
    Ok(stats)
}

/// Runs `band` over bands of whole rows of `frame` on the task pool: each call gets the index of
/// its first pixel, its part of `hole` and its rows' colour, depth and layer slices (it owns
/// those rows and reads only them), and returns (samples tested, pixels filled), summed here.
/// Shared by the inverse fills.
pub(super) fn in_row_bands<F>(frame: &mut Frame, hole: &[bool], band: F) -> (usize, usize)
where
    F: Fn(usize, &[bool], &mut [[u8; 4]], &mut [f32], &mut [LayerId]) -> (usize, usize) + Sync,
{
    let fw = frame.width() as usize;
    let rows = frame.height() as usize;
    let per = (rows.div_ceil(task_count(rows)) * fw).max(1);
    let band = &band;
    let (color, depth, layer) = (&mut frame.color, &mut frame.depth, &mut frame.layer);
    let results = task_pool().scope(|scope| {
        for (k, ((c, d), l)) in color
            .chunks_mut(per)
            .zip(depth.chunks_mut(per))
            .zip(layer.chunks_mut(per))
            .enumerate()
        {
            let first = k * per;
            let hole = &hole[first..first + c.len()];
            scope.spawn(async move { band(first, hole, c, d, l) });
        }
    });
    results
        .into_iter()
        .fold((0, 0), |(w, f), (dw, df)| (w + dw, f + df))
}

impl Search<'_> {
    /// Fills the hole pixels `first..first + hole.len()` of the frame, whose colour, depth and
    /// layer are the slices given; returns (samples tested, pixels filled).
    fn band(
        &self,
        first: usize,
        hole: &[bool],
        color: &mut [[u8; 4]],
        depth: &mut [f32],
        layer: &mut [LayerId],
    ) -> (usize, usize) {
        let (mut work, mut filled) = (0, 0);
        for j in 0..hole.len() {
            if !hole[j] {
                continue;
            }
            let t = first + j;
            let ceiling = if layer[j] == NO_LAYER {
                f32::INFINITY
            } else {
                depth[j] * (1.0 + CEILING_MARGIN)
            };
            if let Some((best, c)) = self.pixel(t, ceiling, &mut work) {
                color[j] = c;
                depth[j] = best.depth;
                layer[j] = best.layer;
                filled += 1;
            }
        }
        (work, filled)
    }

    /// The frontmost unexposed sample whose footprint covers hole pixel `t`, nearer than
    /// `ceiling`, and its colour.
    fn pixel(&self, t: usize, ceiling: f32, work: &mut usize) -> Option<(Candidate, [u8; 4])> {
        let (tx, ty) = ((t % self.fw) as i64, (t / self.fw) as i64);
        let p = DVec2::new(tx as f64 + 0.5, ty as f64 + 0.5);
        let mut best = Candidate {
            depth: ceiling,
            ..Candidate::NONE
        };
        let mut color = [0u8; 4];
        let composite = self.composite;
        for (k, (map, b_inv)) in self.maps.iter().enumerate() {
            let Some(comp) = composite.views.get(k) else {
                continue;
            };
            let rw = comp.frame.width();
            // Reference points that land on p: x(rho) ~ B^-1 p - rho B^-1 b4.
            let at_infinity = *b_inv * p.extend(1.0);
            let toward_centre = *b_inv * map.b4();
            for (li, layer_drawings) in self.drawings.iter().enumerate() {
                let Some(drawing) = layer_drawings.get(k) else {
                    continue;
                };
                let (Some(bounds), Some(Some((rho0, rho1)))) =
                    (drawing.bounds, self.rho.get(k).and_then(|r| r.get(li)))
                else {
                    continue;
                };
                let Some(Some(hidden)) = self.hidden.get(k).and_then(|h| h.get(li)) else {
                    continue;
                };
                let Some((a, b)) = epipolar_segment(at_infinity, toward_centre, *rho0, *rho1)
                else {
                    continue;
                };
                // One pixel more at both ends: samples at the ends of the depth range may land
                // within their footprint of p from just beyond them.
                let dir = (b - a).normalize_or_zero();
                let Some((a, b)) = clip_segment(a - dir, b + dir, bounds) else {
                    continue;
                };
                let steps = ((b - a).abs().max_element().ceil() as usize).max(1);
                // The steps whose pixel (or the ring around it) can reach the hidden
                // rectangle: the same points of the line as the whole walk, fewer of them.
                let Some((t0, t1)) = clip_params(a, b, hidden.rect) else {
                    continue;
                };
                let s0 = ((t0 * steps as f64).floor() as usize).saturating_sub(1);
                let s1 = ((t1 * steps as f64).ceil() as usize + 1).min(steps);
                let mut last = (i64::MIN, i64::MIN);
                for s in s0..=s1 {
                    let q = a + (b - a) * (s as f64 / steps as f64);
                    let (qx, qy) = (q.x.floor() as i64, q.y.floor() as i64);
                    if (qx, qy) == last {
                        continue;
                    }
                    last = (qx, qy);
                    if !hidden.reaches(qx, qy) {
                        continue;
                    }
                    // The line is only known to pixel precision: test its pixel and the ring
                    // around it.
                    for oy in -1..=1i64 {
                        for ox in -1..=1i64 {
                            let (x, y) = (qx + ox, qy + oy);
                            if x < bounds.x0 as i64
                                || y < bounds.y0 as i64
                                || x >= bounds.x1 as i64
                                || y >= bounds.y1 as i64
                            {
                                continue;
                            }
                            let (x, y) = (x as u32, y as u32);
                            let Some(s) = drawing.local_index(x, y) else {
                                continue;
                            };
                            let l = drawing.frame.layer[s];
                            let i = y as usize * rw as usize + x as usize;
                            if l == NO_LAYER || !composite.is_unexposed(k, i, l) {
                                continue;
                            }
                            *work += 1;
                            let Some((z, [x0, x1, y0, y1])) = footprint(map, drawing, x, y) else {
                                continue;
                            };
                            let inside = if self.widen > 0.0 {
                                let c = DVec2::new((x0 + x1) as f64 * 0.5, (y0 + y1) as f64 * 0.5);
                                let h = DVec2::new(
                                    (x1 - x0) as f64 * 0.5 + self.widen,
                                    (y1 - y0) as f64 * 0.5 + self.widen,
                                );
                                (p - c).abs().cmple(h).all()
                            } else {
                                tx >= x0 && tx < x1 && ty >= y0 && ty < y1
                            };
                            let cand = Candidate {
                                depth: z,
                                reference: k as u16,
                                layer: l,
                                pixel: i as u32,
                            };
                            if inside && cand.beats(&best) {
                                best = cand;
                                color = drawing.frame.color[s];
                            }
                        }
                    }
                }
            }
        }
        (best.layer != NO_LAYER).then_some((best, color))
    }
}

/// The range of the line parameter `rho` over which a drawing's samples can land in the view.
///
/// The parameter of [`epipolar_segment`] is the inverse depth *in the view* (`h(rho)` is the
/// reference point whose transfer lands on the hole pixel at view depth `1 / rho`), so the
/// drawing's depths in its reference bound it only when the view has about the reference's
/// depths: a view moved along its optical axis would cut off the near or far part of the line.
/// A sample's view depth, `Z_ref (B x)_3 + b4_3`, is affine in the reference pixel and linear
/// in the reference depth, so over the drawing's rectangle and depth range its extremes lie at
/// the eight corners of that box: a conservative range, the same for the restricted walk and
/// its plain reference. `None` when the whole box is behind the view.
fn view_rho_range(map: &TransferMap, d: &LayerDrawing) -> Option<(f64, f64)> {
    let (bounds, (zmin, zmax)) = (d.bounds?, d.depth_range?);
    let (b3, b4z) = (map.b().row(2), map.b4().z);
    let (mut near, mut far) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in [bounds.x0, bounds.x1] {
        for y in [bounds.y0, bounds.y1] {
            let along = b3.dot(glam::DVec3::new(x as f64, y as f64, 1.0));
            for z in [zmin as f64, zmax as f64] {
                let zv = z * along + b4z;
                near = near.min(zv);
                far = far.max(zv);
            }
        }
    }
    if !(far > 0.0) || !near.is_finite() || !far.is_finite() {
        return None;
    }
    // Samples may come arbitrarily close to the view's camera plane when the box straddles it:
    // walk up to a depth a millionth of the farthest (the segment is clipped to the drawing).
    let near = near.max(far * 1e-6);
    Some((1.0 / far, 1.0 / near))
}

pub(super) fn check_mask(frame: &Frame, hole: &[bool]) -> Result<()> {
    if hole.len() != frame.len() {
        return Err(IbrError::Invalid(format!(
            "interlayer hole mask has {} entries for a frame of {} pixels",
            hole.len(),
            frame.len()
        )));
    }
    Ok(())
}

/// The reference points `h(rho) = at_infinity - rho toward_centre` for `rho` in
/// `[rho0, rho1]` that are in front of the reference (third coordinate positive), as the image
/// segment between its ends.
pub(super) fn epipolar_segment(
    at_infinity: DVec3,
    toward_centre: DVec3,
    rho0: f64,
    rho1: f64,
) -> Option<(DVec2, DVec2)> {
    let (mut r0, mut r1) = (rho0.min(rho1), rho0.max(rho1));
    let (a, c) = (at_infinity.z, toward_centre.z);
    // h.z = a - rho c > 0, with a small margin so that the ends stay finite.
    let eps = 1e-9 * (a.abs() + c.abs() * r1.abs()).max(1e-300);
    if c > 0.0 {
        r1 = r1.min((a - eps) / c);
    } else if c < 0.0 {
        r0 = r0.max((a - eps) / c);
    } else if !(a > 0.0) {
        return None;
    }
    if !(r0 <= r1) {
        return None;
    }
    let point = |rho: f64| {
        let h = at_infinity - rho * toward_centre;
        DVec2::new(h.x / h.z, h.y / h.z)
    };
    let (p, q) = (point(r0), point(r1));
    (p.is_finite() && q.is_finite()).then_some((p, q))
}

/// A drawing's sample at reference pixel `(x, y)`: where it lands in the view and its depth
/// there.
#[inline]
fn transfer_pixel(map: &TransferMap, d: &LayerDrawing, x: u32, y: u32) -> Option<(DVec2, f64)> {
    let i = d.local_index(x, y)?;
    let z = d.frame.depth[i] as f64;
    if d.frame.layer[i] == NO_LAYER || !(z > 0.0) {
        return None;
    }
    map.apply(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), 1.0 / z)
}

/// Clips the segment `a`-`b` to a pixel rectangle (Liang–Barsky), or `None` if it misses.
fn clip_segment(a: DVec2, b: DVec2, r: PixelRect) -> Option<(DVec2, DVec2)> {
    let (t0, t1) = clip_params(a, b, r)?;
    let d = b - a;
    Some((a + d * t0, a + d * t1))
}

/// The parameters `0 <= t0 <= t1 <= 1` of the part of `a + t (b - a)` inside a pixel rectangle
/// (Liang–Barsky), or `None` if it misses.
pub(super) fn clip_params(a: DVec2, b: DVec2, r: PixelRect) -> Option<(f64, f64)> {
    let d = b - a;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let lo = DVec2::new(r.x0 as f64, r.y0 as f64);
    let hi = DVec2::new(r.x1 as f64, r.y1 as f64);
    for (p, q) in [
        (-d.x, a.x - lo.x),
        (d.x, hi.x - a.x),
        (-d.y, a.y - lo.y),
        (d.y, hi.y - a.y),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some((t0, t1))
}
