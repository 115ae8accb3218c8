//! Inverse mapping into the layers' own data (paper: "Inverse mapping").
//!
//! The paper's inverse mapping is "a kind of backprojection from a desired pixel in the output
//! image to a layer in the model": for each interlayer hole pixel, the epipolar line of that
//! pixel is searched in every layer's own reference views (its images with their depth, placed
//! in the environment), each reference pixel on it is checked for being a corresponding point
//! (its own depth carries it onto the hole pixel), and among the candidates of all layers the
//! frontmost is kept.
//!
//! [`fill_inverse`](super::interlayer::fill_inverse) searches the same lines in the layers'
//! *drawings* into the composite's reference viewpoints, the data the forward fill transfers,
//! so the two agree by construction. This search reads what the layer itself holds: a cut-out's
//! image at its own resolution with its depth profile, a depth image's or image pair's own views.
//! It never sees the resampling that drew the layer into the composite, so its pixels may differ
//! from the forward fill's by that resampling, and it carries every error of the layer's own
//! depth or correspondence straight into the hole (the paper's "blur edges or produce an offset
//! of texture").
//!
//! Cost: per hole pixel and per view of every layer, the stretch of the pixel's epipolar line
//! between the view's nearest and farthest depth, clipped to the rectangle of its covered
//! pixels, with the one-pixel ring around each line pixel tested. Hole pixels are searched in
//! parallel row bands on the task pool; each pixel's search is independent of the others, so
//! the result does not depend on the number of threads.

use glam::{DMat3, DVec2};

use super::interlayer::{
    CEILING_MARGIN, InterlayerStats, MAX_FOOTPRINT, check_mask, clip_params, epipolar_segment,
    in_row_bands,
};
use crate::camera::Camera;
use crate::drawing::PixelRect;
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::transfer::TransferMap;

/// The widest ring (pixels either side of an epipolar line pixel) the walk tests: a tolerance
/// above `MAX_RING - 0.5` pixels is searched that far from the line only.
const MAX_RING: i64 = 8;

/// One reference view of one layer, prepared for the search of a view.
struct Source<'a> {
    frame: &'a Frame,
    /// Which view of the whole list this is (ties between equal depths go to the lower one).
    order: u16,
    map: TransferMap,
    /// `B^-1`: view pixels back to the reference at infinite depth.
    b_inv: DMat3,
    /// The covered pixels' rectangle `[x0, x1) x [y0, y1)`.
    rect: PixelRect,
    /// Inverse *view* depths of the farthest and nearest covered pixels in front of the view:
    /// the reference points that land on a view pixel `p` are `B^-1 p - rho B^-1 b4` with
    /// `rho` the inverse of their depth in the view (not in the reference), so this bounds
    /// the stretch of the epipolar line that can hold the layer.
    rho: (f64, f64),
}

/// Inverse mapping into the layers' own views. `hole[i]` marks the interlayer hole pixels of
/// `frame`; `layers[id]` are layer `id`'s own reference views placed in the environment (as
/// [`Environment::placed_views`](crate::composite::Environment::placed_views) gives them; empty
/// for an absent or failed layer). A hole pixel takes the frontmost layer sample on its
/// epipolar lines whose footprint covers it; one already covered keeps its sample unless a
/// sample nearer than its depth times `1 + CEILING_MARGIN` arrives, as with the other fills.
///
/// A sample's footprint is the one the forward fill gives it: it spans half the distance to
/// where its right and lower neighbours in its own view land, at least half a pixel, counting
/// only stretches under 6 pixels (the forward fill's bound: longer ones are depth steps).
/// `tolerance` (view pixels, at least 0.5) widens every footprint's half extent to at least
/// that much, to accept samples that land a little off; the walk then tests
/// `ceil(tolerance - 0.5)` pixels more either side of each line pixel (at most 8 in all).
pub fn fill_inverse_layers(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    layers: &[&[ReferenceView]],
    tolerance: f64,
) -> Result<InterlayerStats> {
    inverse(frame, hole, camera, layers, tolerance, true)
}

/// [`fill_inverse_layers`] testing every covered sample of every view for every hole pixel
/// instead of walking the epipolar lines: the plain reference the walk is tested against
/// (`tests/pipeline/environment.rs`).
#[doc(hidden)]
pub fn fill_inverse_layers_everywhere(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    layers: &[&[ReferenceView]],
    tolerance: f64,
) -> Result<InterlayerStats> {
    inverse(frame, hole, camera, layers, tolerance, false)
}

fn inverse(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    layers: &[&[ReferenceView]],
    tolerance: f64,
    walk: bool,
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
    let mut sources = Vec::new();
    for view in layers.iter().flat_map(|views| views.iter()) {
        let order = sources.len() as u16;
        if let Some(s) = Source::new(view, camera, order)? {
            sources.push(s);
        }
    }
    let search = Search {
        sources,
        widen: (tolerance - 0.5).max(0.0),
        fw: frame.width() as usize,
        walk,
    };
    let (work, filled) = in_row_bands(frame, hole, |first, hole, c, d, l| {
        search.band(first, hole, c, d, l)
    });
    stats.work += work;
    stats.filled += filled;
    Ok(stats)
}

impl<'a> Source<'a> {
    /// The view prepared for the search, or `None` when it has no covered pixel with a usable
    /// depth.
    fn new(view: &'a ReferenceView, camera: &Camera, order: u16) -> Result<Option<Source<'a>>> {
        let map = TransferMap::new(&view.camera, camera)?;
        let (b, b4z) = (map.b(), map.b4().z);
        // The third row of B: a sample at pixel x with depth z lands at view depth
        // z (B x).z + b4.z.
        let row = glam::DVec3::new(b.x_axis.z, b.y_axis.z, b.z_axis.z);
        let f = &view.frame;
        let w = f.width() as usize;
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        let (mut zmin, mut zmax) = (f64::INFINITY, 0.0f64);
        for (i, (&l, &z)) in f.layer.iter().zip(&f.depth).enumerate() {
            if l == NO_LAYER || !(z > 0.0 && z.is_finite()) {
                continue;
            }
            let (x, y) = (i % w, i / w);
            let zv =
                z as f64 * row.dot(glam::DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0)) + b4z;
            if !(zv > 0.0) {
                // Behind the view: it lands nowhere.
                continue;
            }
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
            zmin = zmin.min(zv);
            zmax = zmax.max(zv);
        }
        if x0 > x1 {
            return Ok(None);
        }
        Ok(Some(Source {
            frame: f,
            order,
            map,
            b_inv: b.inverse(),
            rect: PixelRect {
                x0: x0 as u32,
                y0: y0 as u32,
                x1: x1 as u32 + 1,
                y1: y1 as u32 + 1,
            },
            rho: (1.0 / zmax, 1.0 / zmin),
        }))
    }

    /// Where the sample at `(x, y)` lands in the view, and its depth there.
    #[inline]
    fn land(&self, x: u32, y: u32) -> Option<(DVec2, f64)> {
        let f = self.frame;
        if x >= f.width() || y >= f.height() {
            return None;
        }
        let i = f.index(x, y);
        let z = f.depth[i] as f64;
        if f.layer[i] == NO_LAYER || !(z > 0.0 && z.is_finite()) {
            return None;
        }
        self.map
            .apply(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), 1.0 / z)
    }

    /// The view pixels `[x0, x1) x [y0, y1)` the sample at `(x, y)`, landed at `p`, covers.
    fn footprint(&self, p: DVec2, x: u32, y: u32) -> [i64; 4] {
        let mut half = DVec2::splat(0.5);
        for (nx, ny) in [(x + 1, y), (x, y + 1)] {
            if let Some((q, _)) = self.land(nx, ny) {
                let dq = (q - p).abs();
                if dq.x < MAX_FOOTPRINT && dq.y < MAX_FOOTPRINT {
                    half = half.max(dq * 0.5 + DVec2::splat(0.05));
                }
            }
        }
        [
            (p.x - half.x).round() as i64,
            (p.x + half.x).round() as i64,
            (p.y - half.y).round() as i64,
            (p.y + half.y).round() as i64,
        ]
    }
}

/// The frontmost sample found so far for one hole pixel: `(depth, view, pixel)` order.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Best {
    depth: f64,
    order: u16,
    pixel: u32,
    color: [u8; 4],
    layer: LayerId,
}

impl Best {
    #[inline]
    fn beats(&self, other: &Best) -> bool {
        (self.depth, self.order, self.pixel) < (other.depth, other.order, other.pixel)
    }
}

/// What the search of one hole pixel reads.
struct Search<'a> {
    sources: Vec<Source<'a>>,
    widen: f64,
    fw: usize,
    /// Walk the epipolar lines (`false`: test every covered sample, the plain reference).
    walk: bool,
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
            let ceiling = if layer[j] == NO_LAYER {
                f64::INFINITY
            } else {
                depth[j] as f64 * (1.0 + CEILING_MARGIN as f64)
            };
            if let Some(best) = self.pixel(first + j, ceiling, &mut work) {
                color[j] = best.color;
                depth[j] = best.depth as f32;
                layer[j] = best.layer;
                filled += 1;
            }
        }
        (work, filled)
    }

    /// Offers the sample at `(x, y)` of `src` to hole pixel centre `p`: it replaces `best` when
    /// its footprint covers `p` and it is in front. `reach` bounds how far from `p` a sample
    /// covering it can land.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn test(
        &self,
        src: &Source,
        x: u32,
        y: u32,
        p: DVec2,
        reach: f64,
        best: &mut Best,
        work: &mut usize,
    ) {
        let Some((land, z)) = src.land(x, y) else {
            return;
        };
        *work += 1;
        if (land - p).abs().max_element() > reach || z > best.depth {
            return;
        }
        let [x0, x1, y0, y1] = src.footprint(land, x, y);
        let inside = if self.widen > 0.0 {
            let c = DVec2::new((x0 + x1) as f64 * 0.5, (y0 + y1) as f64 * 0.5);
            let h = DVec2::new(
                (x1 - x0) as f64 * 0.5 + self.widen,
                (y1 - y0) as f64 * 0.5 + self.widen,
            );
            (p - c).abs().cmple(h).all()
        } else {
            let (tx, ty) = (p.x.floor() as i64, p.y.floor() as i64);
            tx >= x0 && tx < x1 && ty >= y0 && ty < y1
        };
        if !inside {
            return;
        }
        let i = src.frame.index(x, y);
        let cand = Best {
            depth: z,
            order: src.order,
            pixel: i as u32,
            color: src.frame.color[i],
            layer: src.frame.layer[i],
        };
        if cand.beats(best) {
            *best = cand;
        }
    }

    /// The frontmost layer sample whose footprint covers hole pixel `t`, nearer than `ceiling`.
    fn pixel(&self, t: usize, ceiling: f64, work: &mut usize) -> Option<Best> {
        let (tx, ty) = (t % self.fw, t / self.fw);
        let p = DVec2::new(tx as f64 + 0.5, ty as f64 + 0.5);
        let mut best = Best {
            depth: ceiling,
            order: u16::MAX,
            pixel: u32::MAX,
            color: [0; 4],
            layer: NO_LAYER,
        };
        // A sample landing farther than this from `p` (per axis) cannot cover it: its footprint
        // is at most MAX_FOOTPRINT / 2 + 0.05 each side, rounded to whole pixels, then widened.
        // The plain reference computes every footprint.
        let reach = if self.walk {
            MAX_FOOTPRINT * 0.5 + 1.1 + self.widen
        } else {
            f64::INFINITY
        };
        // A sample landing off `p` by up to the widening lies about as far off the line.
        let ring = 1 + self.widen.min(MAX_RING as f64 - 1.0).ceil() as i64;
        // The line pixels whose ring reaches the covered rectangle, shifted so that the grown
        // rectangle has no negative coordinate.
        let shift = ring as u32 + 1;
        let offset = DVec2::splat(shift as f64);
        for src in &self.sources {
            if !self.walk {
                let (w, h) = (src.frame.width(), src.frame.height());
                for y in 0..h {
                    for x in 0..w {
                        self.test(src, x, y, p, reach, &mut best, work);
                    }
                }
                continue;
            }
            // Reference points that land on p: x(rho) ~ B^-1 p - rho B^-1 b4.
            let at_infinity = src.b_inv * p.extend(1.0);
            let toward_centre = src.b_inv * src.map.b4();
            let Some((a, b)) = epipolar_segment(at_infinity, toward_centre, src.rho.0, src.rho.1)
            else {
                continue;
            };
            // One pixel more at both ends: samples at the ends of the depth range may land
            // within their footprint of p from just beyond them.
            let dir = (b - a).normalize_or_zero();
            let (a, b) = (a - dir, b + dir);
            let r = src.rect;
            let grown = PixelRect {
                x0: r.x0 + shift - ring as u32,
                y0: r.y0 + shift - ring as u32,
                x1: r.x1 + shift + ring as u32,
                y1: r.y1 + shift + ring as u32,
            };
            let Some((t0, t1)) = clip_params(a + offset, b + offset, grown) else {
                continue;
            };
            let (a, b) = (a + (b - a) * t0, a + (b - a) * t1);
            let steps = ((b - a).abs().max_element().ceil() as usize).max(1);
            // Far from any pixel, and far enough from overflow for the ring test below.
            let mut last = (i64::MIN / 4, i64::MIN / 4);
            for s in 0..=steps {
                let q = a + (b - a) * (s as f64 / steps as f64);
                let (qx, qy) = (q.x.floor() as i64, q.y.floor() as i64);
                if (qx, qy) == last {
                    continue;
                }
                // The line is only known to pixel precision: test its pixel and the ring
                // around it, less the part of the ring around the line pixel before. The line
                // moves monotonically in x and in y, so a pixel of an earlier ring that is in
                // this one is in the ring before too: every sample near the line is tested
                // once.
                let (px, py) = last;
                for oy in -ring..=ring {
                    for ox in -ring..=ring {
                        let (x, y) = (qx + ox, qy + oy);
                        let tested = (x - px).abs() <= ring && (y - py).abs() <= ring;
                        if x >= 0 && y >= 0 && !tested {
                            self.test(src, x as u32, y as u32, p, reach, &mut best, work);
                        }
                    }
                }
                last = (qx, qy);
            }
        }
        (best.layer != NO_LAYER).then_some(best)
    }
}
