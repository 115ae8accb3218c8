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
use crate::error::Result;
use crate::render::frame::{Frame, LayerId, NO_LAYER};
use crate::render::transfer::TransferMap;

use super::composite::{CachedComposite, LayerDrawing};

/// Largest footprint (in view pixels, per axis) one forward-mapped sample may cover: larger
/// stretches are depth discontinuities within the layer, not surface.
const MAX_FOOTPRINT: f64 = 6.0;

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

/// Reusable buffers for interlayer filling.
#[derive(Clone, Debug, Default)]
pub struct InterlayerScratch {
    best: Vec<f32>,
}

/// Forward mapping. `hole[i]` marks the interlayer hole pixels of `frame`; those that a layer
/// covers get that layer's colour, depth and id (nearest wins).
pub fn fill_forward(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
    scratch: &mut InterlayerScratch,
) -> Result<InterlayerStats> {
    let mut stats = InterlayerStats {
        hole_pixels: hole.iter().filter(|&&h| h).count(),
        ..Default::default()
    };
    if stats.hole_pixels == 0 {
        return Ok(stats);
    }
    scratch.best.clear();
    scratch.best.resize(frame.len(), f32::INFINITY);
    let (fw, fh) = (frame.width() as i64, frame.height() as i64);
    for (k, reference) in composite.views.iter().enumerate() {
        let map = TransferMap::new(&reference.camera, camera)?;
        let rw = reference.frame.width() as usize;
        for (layer, lists) in composite.unexposed.iter().enumerate() {
            let (Some(list), Some(drawing)) =
                (lists.get(k), drawings.get(layer).and_then(|d| d.get(k)))
            else {
                continue;
            };
            let src = &drawing.frame;
            for &idx in list {
                let i = idx as usize;
                let (x, y) = (i % rw, i / rw);
                stats.work += 1;
                let Some((p, z)) = transfer_pixel(&map, src, x, y) else {
                    continue;
                };
                // The footprint: where the right and lower neighbours of the same layer land.
                let mut half = DVec2::splat(0.5);
                for (dx, dy) in [(1usize, 0usize), (0, 1)] {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx >= rw || ny >= src.height() as usize {
                        continue;
                    }
                    if src.layer[ny * rw + nx] != src.layer[i] {
                        continue;
                    }
                    if let Some((q, _)) = transfer_pixel(&map, src, nx, ny) {
                        let d = (q - p).abs();
                        if d.x < MAX_FOOTPRINT && d.y < MAX_FOOTPRINT {
                            half = half.max(d * 0.5 + DVec2::splat(0.05));
                        }
                    }
                }
                let x0 = ((p.x - half.x).round() as i64).max(0);
                let x1 = ((p.x + half.x).round() as i64).min(fw);
                let y0 = ((p.y - half.y).round() as i64).max(0);
                let y1 = ((p.y + half.y).round() as i64).min(fh);
                let zf = z as f32;
                for ty in y0..y1 {
                    for tx in x0..x1 {
                        let t = (ty * fw + tx) as usize;
                        if hole[t] && zf < scratch.best[t] {
                            scratch.best[t] = zf;
                            frame.color[t] = src.color[i];
                            frame.depth[t] = zf;
                            frame.layer[t] = src.layer[i];
                        }
                    }
                }
            }
        }
    }
    stats.filled = hole
        .iter()
        .zip(&frame.layer)
        .filter(|&(&h, &l)| h && l != NO_LAYER)
        .count();
    Ok(stats)
}

/// Inverse mapping. For each interlayer hole pixel, walk its epipolar line in every reference
/// view over each layer's depth range and keep the frontmost layer pixel that transfers within
/// `tolerance` pixels of it.
pub fn fill_inverse(
    frame: &mut Frame,
    hole: &[bool],
    camera: &Camera,
    composite: &CachedComposite,
    drawings: &[&[LayerDrawing]],
    tolerance: f64,
) -> Result<InterlayerStats> {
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
    let fw = frame.width() as usize;
    let tol2 = tolerance * tolerance;
    for t in 0..frame.len() {
        if !hole[t] {
            continue;
        }
        let p = DVec2::new((t % fw) as f64 + 0.5, (t / fw) as f64 + 0.5);
        // (depth in the view, colour, layer, match error)
        let mut best: Option<(f64, [u8; 4], LayerId, f64)> = None;
        for (k, (map, b_inv)) in maps.iter().enumerate() {
            // Reference points that land on p: x(rho) ~ B^-1 p - rho B^-1 b4.
            let at_infinity = *b_inv * p.extend(1.0);
            let toward_centre = *b_inv * map.b4();
            for layer_drawings in drawings.iter() {
                let Some(drawing) = layer_drawings.get(k) else {
                    continue;
                };
                let (Some(bounds), Some((zmin, zmax))) = (drawing.bounds, drawing.depth_range)
                else {
                    continue;
                };
                let src = &drawing.frame;
                let point = |rho: f64| -> Option<DVec2> {
                    let h: DVec3 = at_infinity - rho * toward_centre;
                    (h.z > 0.0).then(|| DVec2::new(h.x / h.z, h.y / h.z))
                };
                // The segment of the line that this layer's depths can reach.
                let (Some(a), Some(b)) = (point(1.0 / zmax as f64), point(1.0 / zmin as f64))
                else {
                    continue;
                };
                let Some((a, b)) = clip_segment(a, b, bounds) else {
                    continue;
                };
                let steps = ((b - a).abs().max_element().ceil() as usize).max(1);
                let rw = src.width() as usize;
                for s in 0..=steps {
                    let q = a + (b - a) * (s as f64 / steps as f64);
                    // Test the pixel the line passes through and its neighbours across the line,
                    // since the line is only known to pixel precision.
                    let (qx, qy) = (q.x.floor() as i64, q.y.floor() as i64);
                    for (ox, oy) in [(0i64, 0i64), (1, 0), (-1, 0), (0, 1), (0, -1)] {
                        let (x, y) = (qx + ox, qy + oy);
                        if x < bounds.x0 as i64
                            || y < bounds.y0 as i64
                            || x >= bounds.x1 as i64
                            || y >= bounds.y1 as i64
                        {
                            continue;
                        }
                        let i = y as usize * rw + x as usize;
                        if src.layer[i] == NO_LAYER {
                            continue;
                        }
                        stats.work += 1;
                        let Some((landed, z)) = transfer_pixel(map, src, x as usize, y as usize)
                        else {
                            continue;
                        };
                        let err = (landed - p).length_squared();
                        if err <= tol2
                            && best.is_none_or(|(bz, _, _, be)| {
                                z < bz - 1e-6 * bz || (z <= bz && err < be)
                            })
                        {
                            best = Some((z, src.color[i], src.layer[i], err));
                        }
                    }
                }
            }
        }
        if let Some((z, c, l, _)) = best {
            frame.color[t] = c;
            frame.depth[t] = z as f32;
            frame.layer[t] = l;
            stats.filled += 1;
        }
    }
    Ok(stats)
}

fn transfer_pixel(map: &TransferMap, src: &Frame, x: usize, y: usize) -> Option<(DVec2, f64)> {
    let i = y * src.width() as usize + x;
    let d = src.depth[i] as f64;
    if src.layer[i] == NO_LAYER || !(d > 0.0) {
        return None;
    }
    map.apply(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), 1.0 / d)
}

/// Clips the segment `a`-`b` to a pixel rectangle (Liang–Barsky), or `None` if it misses.
fn clip_segment(a: DVec2, b: DVec2, r: super::composite::PixelRect) -> Option<(DVec2, DVec2)> {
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
    (t0 <= t1).then(|| (a + d * t0, a + d * t1))
}
