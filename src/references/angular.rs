//! The view-dependent merge of references that see the same surface
//! ([`ReferenceMerge::Angular`](super::ReferenceMerge::Angular)).
//!
//! After the z-test merge and the intralayer fill (whose pixels have a depth on the layer's
//! surface too), every covered pixel of the view is looked up in each selected
//! reference: its surface point (the pixel at its merged depth) is projected into the
//! reference, and the reference sees it where its own samples there (the bilinear four around
//! the projection) are of the same layer and lie within the depth tolerance of the point's
//! depth in that reference. A pixel that two or more references see takes the weighted mean of
//! their bilinear colours, each weighted by [`angular_weight`]. Depth and layer stay the
//! z-test's, so the hole classification and every fill after are unchanged; a pixel only one
//! reference sees keeps the transfer's colour. Looking the point up (instead of transferring
//! each reference alone) leaves no magnification crack in one reference that would drop it
//! from the mean in a pattern of pixels.

use glam::{DMat3, DVec2, DVec3};

use crate::camera::Camera;
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::parallel::{task_count, task_pool};

use super::angle_between;

/// The smallest angle [`angular_weight`] divides by, in radians: a reference seen along the
/// view's own ray gets a finite (overwhelming) weight.
const MIN_ANGLE: f64 = 1e-9;

/// The weight of a reference whose ray to a surface point makes `angle` (radians) with the
/// view's ray to it: `1 / angle`. Two references at angles `a` and `b` mix as `b / (a + b)`
/// and `a / (a + b)`: for a view on the line between them, about in proportion to how near it
/// is to each (`tests/pipeline/references.rs`, `angular_weighting_blends_two_references_that_see_one_surface`).
pub fn angular_weight(angle: f64) -> f64 {
    1.0 / angle.abs().max(MIN_ANGLE)
}

/// One reference as the blend reads it: the map from view rays to its image.
struct Lookup<'a> {
    frame: &'a Frame,
    /// `K_r R_r`, `K_r t_r`: a world point to the reference's homogeneous pixel.
    m: DMat3,
    m4: DVec3,
    centre: DVec3,
}

impl Lookup<'_> {
    /// The reference's colour of world point `p` of layer `l`, when it sees it (see the module
    /// docs).
    fn color(&self, p: DVec3, l: LayerId, tolerance: f32) -> Option<[f64; 4]> {
        let h = self.m * p + self.m4;
        if !(h.z > 0.0) {
            return None;
        }
        let z = h.z as f32;
        let (u, v) = (h.x / h.z - 0.5, h.y / h.z - 0.5);
        let f = self.frame;
        let (w, ht) = (f.width() as i64, f.height() as i64);
        let (x0, y0) = (u.floor(), v.floor());
        if !(x0 >= -1.0 && y0 >= -1.0 && x0 < w as f64 && y0 < ht as f64) {
            return None;
        }
        let (fx, fy) = (u - x0, v - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let (mut acc, mut total) = ([0.0f64; 4], 0.0f64);
        for (dx, dy, wt) in [
            (0, 0, (1.0 - fx) * (1.0 - fy)),
            (1, 0, fx * (1.0 - fy)),
            (0, 1, (1.0 - fx) * fy),
            (1, 1, fx * fy),
        ] {
            let (x, y) = (x0 + dx, y0 + dy);
            if x < 0 || y < 0 || x >= w || y >= ht || wt <= 0.0 {
                continue;
            }
            let i = (y * w + x) as usize;
            if f.layer[i] != l || (f.depth[i] - z).abs() > tolerance * z {
                continue;
            }
            for (a, &c) in acc.iter_mut().zip(&f.color[i]) {
                *a += wt * c as f64;
            }
            total += wt;
        }
        (total > 0.0).then(|| acc.map(|a| a / total))
    }
}

/// Blends the colour of every pixel of `frame` (the z-test merge of `references` into the view
/// from `camera`) that two or more of them see on its surface, weighting each by
/// [`angular_weight`] of the angle at the surface point between its ray and the view's (see the
/// module docs). Returns how many pixels were blended. Runs in row bands on [`task_pool`].
pub(crate) fn blend_angular(
    frame: &mut Frame,
    references: &[&ReferenceView],
    camera: &Camera,
    tolerance: f32,
) -> usize {
    if references.len() < 2 {
        return 0;
    }
    let lookups: Vec<Lookup> = references
        .iter()
        .map(|r| {
            let (m, m4) = r.camera.projection();
            Lookup {
                frame: &r.frame,
                m,
                m4,
                centre: r.camera.center(),
            }
        })
        .collect();
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let eye = camera.center();
    let kinv = camera.intrinsics.inverse_matrix();
    let to_world = camera.pose.inverse();
    let rows = h.div_ceil(task_count(h)).max(1);
    let lookups = &lookups;
    let Frame {
        color,
        depth,
        layer,
        ..
    } = frame;
    let (depth, layer) = (&*depth, &*layer);
    let counts: Vec<usize> = task_pool().scope(|scope| {
        for (band, colors) in color.chunks_mut(rows * w).enumerate() {
            scope.spawn(async move {
                let start = band * rows * w;
                let mut seen: Vec<([f64; 4], f64)> = Vec::with_capacity(lookups.len());
                let mut n = 0;
                for (k, out) in colors.iter_mut().enumerate() {
                    let i = start + k;
                    let l = layer[i];
                    if l == NO_LAYER {
                        continue;
                    }
                    let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                    let ray = kinv * DVec3::new(px.x, px.y, 1.0);
                    let p = to_world.transform_point(ray * depth[i] as f64);
                    seen.clear();
                    for r in lookups {
                        if let Some(c) = r.color(p, l, tolerance) {
                            seen.push((c, angular_weight(angle_between(r.centre - p, eye - p))));
                        }
                    }
                    if seen.len() < 2 {
                        continue;
                    }
                    let total: f64 = seen.iter().map(|s| s.1).sum();
                    let mut acc = [0.0f64; 4];
                    for (c, wt) in &seen {
                        for (a, v) in acc.iter_mut().zip(c) {
                            *a += wt * v;
                        }
                    }
                    *out = acc.map(|a| (a / total).round().clamp(0.0, 255.0) as u8);
                    n += 1;
                }
                n
            });
        }
    });
    counts.into_iter().sum()
}
