//! Forward mapping of a depth grid into another camera, with a Z-test.
//!
//! A layer that knows the depth of its first reference image gets the depth of its second one by
//! carrying every sample over: the pixel centres of view 1, lifted to 3-D with their depth and
//! projected into view 2. Points alone leave cracks wherever view 2 sees the surface larger, so
//! the grid is drawn as a mesh: each 2x2 block of neighbouring samples gives two triangles,
//! rasterised at view 2's pixel centres with `1/Z` interpolated linearly in the image (exact for
//! planar pieces). A triangle is drawn only if it joins samples of one surface: its depths agree
//! within [`MeshSettings::max_depth_ratio`], its edges in view 2 are at most
//! [`MeshSettings::max_edge_px`] long, and it keeps its orientation (a flipped triangle is seen
//! from behind, so hidden). Everything else, the parts of view 2 that view 1 does not see, stays
//! uncovered; each sample is also drawn as a single pixel so that thin structures survive.

use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER};
use crate::io::{ColorImage, MAX_DEPTH};

/// When neighbouring samples count as one surface (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[serde(default)]
pub struct MeshSettings {
    /// Largest ratio between the depths of a triangle's corners (> 1).
    pub max_depth_ratio: f64,
    /// Longest edge a triangle may have in the target image, in pixels.
    pub max_edge_px: f64,
    /// Whether the pixels that have colour but no depth (invalid in the map, or not seen by the
    /// view the depth is carried from) get one by the stereo occlusion rule
    /// ([`crate::layer::occlusion`]), so that their colour reaches the view. Off leaves them
    /// uncovered.
    pub occlusion_fill: bool,
}

impl Default for MeshSettings {
    fn default() -> Self {
        MeshSettings {
            max_depth_ratio: 1.05,
            max_edge_px: 2.5,
            occlusion_fill: true,
        }
    }
}

impl MeshSettings {
    /// Fails unless the ratio is finite and above 1 and the edge length finite and positive.
    pub fn validate(&self) -> Result<()> {
        if !(self.max_depth_ratio.is_finite() && self.max_depth_ratio > 1.0) {
            return Err(IbrError::Invalid(format!(
                "mesh max_depth_ratio must be finite and above 1, got {}",
                self.max_depth_ratio
            )));
        }
        if !(self.max_edge_px.is_finite() && self.max_edge_px > 0.0) {
            return Err(IbrError::Invalid(format!(
                "mesh max_edge_px must be finite and positive, got {}",
                self.max_edge_px
            )));
        }
        Ok(())
    }
}

/// A frame of `color` covered where `depth` is finite and positive and the pixel is not fully
/// transparent, every covered pixel tagged `id`, depths beyond [`MAX_DEPTH`] drawn at it.
/// `depth` must have one value per pixel.
pub(crate) fn covered_frame(color: &ColorImage, depth: &[f32], id: LayerId) -> Result<Frame> {
    if id == NO_LAYER {
        return Err(IbrError::Invalid(format!(
            "layer id {id} is reserved for \"no layer\""
        )));
    }
    let mut frame = Frame::new(color.width, color.height)?;
    for (i, (&c, &z)) in color.pixels.iter().zip(depth).enumerate() {
        if z.is_finite() && z > 0.0 && c[3] > 0 {
            frame.color[i] = c;
            // Farther is at infinity, and would overflow the transfer's f32 products.
            frame.depth[i] = z.min(MAX_DEPTH);
            frame.layer[i] = id;
        }
    }
    Ok(frame)
}

/// The depth of a `tw` x `th` view seen by `target`, forward-mapped from the depth of a view
/// (`color1` gives its size and, by alpha 0, its pixels outside the layer) seen by `source`;
/// `+inf` where the source does not see the target's pixel.
pub(crate) fn forward_depth(
    source: &Camera,
    color1: &ColorImage,
    depth1: &[f32],
    target: &Camera,
    tw: u32,
    th: u32,
    mesh: &MeshSettings,
) -> Result<Vec<f32>> {
    mesh.validate()?;
    let visible: Vec<f32> = depth1
        .iter()
        .zip(&color1.pixels)
        .map(|(&z, c)| if c[3] > 0 { z } else { f32::INFINITY })
        .collect();
    let carried = carry(source, color1.width, color1.height, &visible, target);
    Ok(splat(color1.width, color1.height, &carried, tw, th, mesh))
}

/// A source sample carried into the target image: its position there and its target depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Carried {
    pub pos: DVec2,
    pub depth: f64,
}

/// Carries every valid sample of a `width` x `height` depth grid seen by `source` into `target`.
/// Samples that are invalid, non-positive, or behind the target give `None`.
pub(crate) fn carry(
    source: &Camera,
    width: u32,
    height: u32,
    depth: &[f32],
    target: &Camera,
) -> Vec<Option<Carried>> {
    let w = width as usize;
    depth
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            if !(z.is_finite() && z > 0.0) {
                return None;
            }
            let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let world = source.back_project(px, z as f64);
            let h = target.project_homogeneous(world);
            let pos = DVec2::new(h.x / h.z, h.y / h.z);
            (h.z > 0.0 && pos.is_finite()).then_some(Carried { pos, depth: h.z })
        })
        .take(w * height as usize)
        .collect()
}

/// Draws carried samples (a `width` x `height` grid, row-major) into a target depth buffer of
/// `tw` x `th` pixels; uncovered target pixels are `+inf`.
pub(crate) fn splat(
    width: u32,
    height: u32,
    samples: &[Option<Carried>],
    tw: u32,
    th: u32,
    settings: &MeshSettings,
) -> Vec<f32> {
    let (w, h) = (width as usize, height as usize);
    let mut zbuf = vec![f64::INFINITY; tw as usize * th as usize];
    if samples.len() != w * h {
        return zbuf.into_iter().map(|z| z as f32).collect();
    }
    // Whether a sample is a corner of a drawn triangle; the others are drawn as points.
    let mut used = vec![false; w * h];
    for j in 0..h.saturating_sub(1) {
        for i in 0..w.saturating_sub(1) {
            // Corners in the source: a b / c d.
            let idx = [
                j * w + i,
                j * w + i + 1,
                (j + 1) * w + i,
                (j + 1) * w + i + 1,
            ];
            let [a, b, c, d] = idx.map(|k| samples[k]);
            // Split along the diagonal whose ends agree better in depth, so that a fold across
            // the block is not bridged.
            let tris: [Option<[usize; 3]>; 2] = match (a, b, c, d) {
                (Some(a), Some(b), Some(c), Some(d)) => {
                    if (a.depth / d.depth).ln().abs() <= (b.depth / c.depth).ln().abs() {
                        [Some([0, 1, 3]), Some([0, 3, 2])]
                    } else {
                        [Some([0, 1, 2]), Some([1, 3, 2])]
                    }
                }
                (Some(_), Some(_), None, Some(_)) => [Some([0, 1, 3]), None],
                (Some(_), None, Some(_), Some(_)) => [Some([0, 3, 2]), None],
                (Some(_), Some(_), Some(_), None) => [Some([0, 1, 2]), None],
                (None, Some(_), Some(_), Some(_)) => [Some([1, 3, 2]), None],
                _ => [None, None],
            };
            for t in tris.into_iter().flatten() {
                let corners = t.map(|k| samples[idx[k]]);
                if let [Some(p), Some(q), Some(r)] = corners
                    && triangle(&mut zbuf, tw, th, [p, q, r], settings)
                {
                    t.iter().for_each(|&k| used[idx[k]] = true);
                }
            }
        }
    }
    for (s, _) in samples.iter().zip(&used).filter(|(_, u)| !**u) {
        let Some(s) = s else { continue };
        let (x, y) = (s.pos.x.floor(), s.pos.y.floor());
        if x >= 0.0 && y >= 0.0 && x < tw as f64 && y < th as f64 {
            let i = y as usize * tw as usize + x as usize;
            if s.depth < zbuf[i] {
                zbuf[i] = s.depth;
            }
        }
    }
    zbuf.into_iter().map(|z| z as f32).collect()
}

/// Rasterises one triangle whose corners are listed in the source's clockwise-on-screen order
/// (y down), keeping the nearest depth per pixel. Returns whether the triangle joins one surface
/// (whether or not it covered a pixel centre).
fn triangle(zbuf: &mut [f64], tw: u32, th: u32, v: [Carried; 3], settings: &MeshSettings) -> bool {
    let (zmin, zmax) = v.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), s| {
        (lo.min(s.depth), hi.max(s.depth))
    });
    if zmax > zmin * settings.max_depth_ratio {
        return false;
    }
    let max_edge2 = settings.max_edge_px * settings.max_edge_px;
    if (v[0].pos - v[1].pos).length_squared() > max_edge2
        || (v[1].pos - v[2].pos).length_squared() > max_edge2
        || (v[2].pos - v[0].pos).length_squared() > max_edge2
    {
        return false;
    }
    let (p0, p1, p2) = (v[0].pos, v[1].pos, v[2].pos);
    // The source corners a, b, d (and a, d, c, ...) run clockwise on a y-down screen, which is a
    // positive signed area in these coordinates; a negative one means the surface turned away.
    let area = (p1 - p0).perp_dot(p2 - p0);
    if area <= 1e-12 {
        return false;
    }
    let inv = [1.0 / v[0].depth, 1.0 / v[1].depth, 1.0 / v[2].depth];
    let lo = p0.min(p1).min(p2);
    let hi = p0.max(p1).max(p2);
    // Pixel (i, j) has its centre at (i + 0.5, j + 0.5).
    let x0 = (lo.x - 0.5).ceil().max(0.0);
    let y0 = (lo.y - 0.5).ceil().max(0.0);
    let x1 = (hi.x - 0.5).floor().min(tw as f64 - 1.0);
    let y1 = (hi.y - 0.5).floor().min(th as f64 - 1.0);
    if x0 > x1 || y0 > y1 {
        return true;
    }
    // Inclusive edges (with a hair of slack) so neighbouring triangles leave no seam.
    let eps = -1e-9 * area;
    for y in y0 as usize..=y1 as usize {
        for x in x0 as usize..=x1 as usize {
            let p = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            let w0 = (p2 - p1).perp_dot(p - p1);
            let w1 = (p0 - p2).perp_dot(p - p2);
            let w2 = (p1 - p0).perp_dot(p - p0);
            if w0 < eps || w1 < eps || w2 < eps {
                continue;
            }
            let z = area / (w0 * inv[0] + w1 * inv[1] + w2 * inv[2]);
            let i = y * tw as usize + x;
            if z < zbuf[i] {
                zbuf[i] = z;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use glam::{DMat3, DVec3};

    #[test]
    fn a_plane_is_carried_without_cracks_and_with_exact_depth() {
        // A plane Z = 4 + 0.01 x (x in pixels), seen by a camera and by one moved closer, so
        // view 2 sees it magnified: points alone would leave cracks.
        let k = Intrinsics::new(50.0, DVec2::new(16.0, 12.0));
        let src = Camera::new(k, Pose::IDENTITY);
        let dst = Camera::new(k, Pose::new(DMat3::IDENTITY, DVec3::new(0.0, 0.0, -1.0)));
        let (w, h) = (32u32, 24u32);
        // Depth of a plane n.X = 1 along the ray of each pixel: Z = 1 / (n . K^-1 x).
        let n = DVec3::new(0.02, 0.0, 0.25);
        let depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let ray = k.inverse_matrix()
                    * DVec3::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5, 1.0);
                (1.0 / n.dot(ray)) as f32
            })
            .collect();
        let carried = carry(&src, w, h, &depth, &dst);
        let out = splat(w, h, &carried, w, h, &MeshSettings::default());
        // The centre of view 2 shows the plane (it is magnified 4/3 about the principal point).
        for y in 4..20u32 {
            for x in 6..26u32 {
                let z = out[(y * w + x) as usize] as f64;
                let ray = k.inverse_matrix() * DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0);
                // In view 2's frame the plane is n.(X + (0,0,1)) = 1.
                let want = (1.0 - n.z) / n.dot(ray);
                assert!((z - want).abs() < 1e-5 * want, "({x},{y}): {z} vs {want}");
            }
        }
    }

    #[test]
    fn a_step_is_not_bridged() {
        // Left half at depth 2, right half at depth 4, the camera moves right: the gap between
        // them in view 2 must stay uncovered.
        let k = Intrinsics::new(40.0, DVec2::new(10.0, 5.0));
        let src = Camera::new(k, Pose::IDENTITY);
        let dst = Camera::new(k, Pose::new(DMat3::IDENTITY, DVec3::new(-0.5, 0.0, 0.0)));
        let (w, h) = (20u32, 10u32);
        let depth: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 10 { 2.0 } else { 4.0 })
            .collect();
        let out = splat(
            w,
            h,
            &carry(&src, w, h, &depth, &dst),
            w,
            h,
            &MeshSettings::default(),
        );
        // Shifts: 40 * 0.5 / 2 = 10 px for the near half, 5 px for the far one. Near pixels end
        // at x = 10 - 10 = 0; far ones start at 10 - 5 = 5: columns 0..5 hold nothing.
        for y in 0..h {
            for x in 0..5 {
                assert!(out[(y * w + x) as usize].is_infinite(), "({x},{y})");
            }
            assert!((out[(y * w + 6) as usize] - 4.0).abs() < 1e-5);
        }
    }
}
