//! Soft cut-out edges: a cut-out's partly covered pixels kept as a thin matte beside its opaque
//! drawing and composited over each novel view by coverage.
//!
//! A matte's alpha is the fraction of each pixel the cut-out covers. Drawn by a threshold, as in
//! the paper, its outline snaps to whole pixels twice on the way to a novel view (into the
//! composite's reference viewpoints, then into the view), so the silhouette is aliased and may
//! sit up to a pixel off. Blending the edge into the composite instead would bake the colour the
//! *reference* camera saw behind the edge into it: once parallax moves the cut-out over other
//! background, that colour shows as a halo. So the edge is kept apart:
//!
//! - **Split** ([`CutOut::reference_view_and_edge`]): the cut-out's opaque pixels farther than
//!   [`EDGE_RING`](crate::layer::cutout::EDGE_RING) pixels from any partly covered one are its
//!   reference view, drawn into the composite like any layer; there the composite shows the
//!   surface behind the edge, as the reference cameras see it. The rest of the covered pixels
//!   are the edge: a sparse list of cut-out pixels with their depths ([`EdgeSample`]), in
//!   proportion to the outline's length. A matte without partly covered pixels (0 or 255
//!   everywhere) has no edge, and renders exactly as the hard threshold renders it.
//! - **Composite** ([`MatteCompositor::composite`]), after every fill of the view: each edge
//!   sample is projected into the view from the placed cut-out camera and marks the view pixels
//!   around it (a footprint sized by the local magnification). For each marked pixel the ray
//!   through its centre is cut with the cut-out's surface there (the plane at the sample's
//!   depth, parallel to the cut-out's image: exact for a flat cut-out, first order for a
//!   profile that varies), the hit is mapped into the cut-out image, and the cut-out's
//!   premultiplied colour and coverage are sampled bilinearly at it: each pixel's coverage is
//!   the cut-out's, resampled at that pixel's own preimage, so the silhouette's half-coverage
//!   line lands where the cut-out's does, to a fraction of a pixel (measured by
//!   `a_soft_disc_lands_within_half_a_pixel` in `tests/pipeline/soft_edges.rs`). The result is
//!   blended over the filled frame, `premultiplied + (1 - coverage) x behind`, with the z-test: a pixel whose surface is nearer than the edge (beyond the depth tolerance) keeps
//!   it. Where the edge covers at least half a pixel, the pixel takes the edge's layer id and
//!   depth. The edges of several layers are composited farthest first.
//!
//! Colours blend in the 8-bit encoded values of the image, as a matte made from those values
//! expects. A pixel nothing covers (completion off) takes the edge's straight colour where the
//! edge covers at least half of it, and is left empty otherwise: there is no colour behind it to
//! blend with.

use std::sync::Arc;

use glam::{DVec2, DVec3};

use crate::camera::Camera;
use crate::frame::{Frame, LayerId, NO_LAYER};
use crate::layer::cutout::{CutOut, EdgeSample};

/// A placed cut-out's soft edge: what [`MatteCompositor::composite`] draws over a view.
#[derive(Clone, Debug)]
pub struct Matte {
    cutout: Arc<CutOut>,
    camera: Camera,
    layer: LayerId,
    samples: Vec<EdgeSample>,
}

impl Matte {
    /// The edge `samples` of `cutout` (depths along the axis of `camera`, the cut-out's camera
    /// placed in the world, as the layer's placed view has them) for layer `layer`.
    pub fn new(
        cutout: Arc<CutOut>,
        camera: Camera,
        layer: LayerId,
        samples: Vec<EdgeSample>,
    ) -> Self {
        Matte {
            cutout,
            camera,
            layer,
            samples,
        }
    }

    /// The edge samples.
    pub fn samples(&self) -> &[EdgeSample] {
        &self.samples
    }

    /// The layer the edge belongs to.
    pub fn layer(&self) -> LayerId {
        self.layer
    }

    /// The placed cut-out camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The cut-out's premultiplied colour (0..=255 per channel) and coverage (0..=1) at image
    /// position `u` (pixel centres at `i + 0.5`), by bilinear interpolation of the premultiplied
    /// pixels; nothing is covered beyond the image.
    fn sample(&self, u: DVec2) -> ([f32; 3], f32) {
        let c = &self.cutout;
        let (w, h) = (c.width as i64, c.height as i64);
        let (fx, fy) = (u.x - 0.5, u.y - 0.5);
        let (x0, y0) = (fx.floor(), fy.floor());
        let (tx, ty) = ((fx - x0) as f32, (fy - y0) as f32);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let mut rgb = [0.0f32; 3];
        let mut alpha = 0.0f32;
        for (dy, wy) in [(0, 1.0 - ty), (1, ty)] {
            let y = y0 + dy;
            if y < 0 || y >= h || wy == 0.0 {
                continue;
            }
            for (dx, wx) in [(0, 1.0 - tx), (1, tx)] {
                let x = x0 + dx;
                if x < 0 || x >= w || wx == 0.0 {
                    continue;
                }
                let p = c.pixels[(y * w + x) as usize];
                let a = wx * wy * p[3] as f32 / 255.0;
                alpha += a;
                for k in 0..3 {
                    rgb[k] += a * p[k] as f32;
                }
            }
        }
        (rgb, alpha)
    }
}

/// Composites soft edges over rendered views, reusing its buffer from view to view.
#[derive(Clone, Debug, Default)]
pub struct MatteCompositor {
    /// Per view pixel, the pass that last visited it (so each edge decides a pixel once).
    stamp: Vec<u32>,
    pass: u32,
}

/// Coverage below which an edge pixel is left alone: it would change no 8-bit channel.
const MIN_COVERAGE: f32 = 0.5 / 255.0;

impl MatteCompositor {
    /// A compositor with an empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Blends the edges `mattes` over `frame`, the filled view from `camera`, farthest first
    /// (see the [module documentation](self)); `depth_tolerance` is the relative depth
    /// difference within which a pixel's surface counts as the edge's. Returns the number of
    /// view pixels an edge changed. The work is in proportion to the edge samples and the view
    /// pixels they land on.
    pub fn composite(
        &mut self,
        frame: &mut Frame,
        camera: &Camera,
        mattes: &[&Matte],
        depth_tolerance: f32,
    ) -> usize {
        if mattes.iter().all(|m| m.samples.is_empty()) {
            return 0;
        }
        if self.stamp.len() != frame.len() {
            self.stamp.clear();
            self.stamp.resize(frame.len(), 0);
            self.pass = 0;
        }
        // Farthest first, by the depth in the view of each edge's middle sample.
        let mut order: Vec<(f64, &Matte)> = mattes
            .iter()
            .filter_map(|m| {
                let s = m.samples.get(m.samples.len() / 2)?;
                let world = m.camera.back_project(m.centre(s), s.depth as f64);
                Some((camera.depth_of(world), *m))
            })
            .collect();
        order.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut changed = 0;
        for (_, m) in order {
            if self.pass == u32::MAX {
                self.stamp.fill(0);
                self.pass = 0;
            }
            self.pass += 1;
            changed += self.composite_one(frame, camera, m, depth_tolerance);
        }
        changed
    }

    fn composite_one(
        &mut self,
        frame: &mut Frame,
        camera: &Camera,
        m: &Matte,
        depth_tolerance: f32,
    ) -> usize {
        let (w, h) = (frame.width() as i64, frame.height() as i64);
        // The point at view depth t on the ray through view pixel p is, in the cut-out camera's
        // coordinates, `origin + t * rays * (p, 1)`: its cut with the plane at cut-out depth d
        // is at t = (d - origin.z) / (rays * (p, 1)).z.
        let origin = m.camera.pose.transform_point(camera.center());
        let rays = m.camera.pose.rotation
            * camera.pose.rotation.transpose()
            * camera.intrinsics.inverse_matrix();
        let k = m.camera.intrinsics.matrix();
        let ratio = camera.intrinsics.focal / m.camera.intrinsics.focal;
        let mut changed = 0;
        for s in &m.samples {
            let world = m.camera.back_project(m.centre(s), s.depth as f64);
            let z = camera.depth_of(world);
            let Some(q) = camera.project(world).filter(|_| z > 0.0) else {
                continue;
            };
            // View pixels per cut-out pixel here; every view pixel whose preimage lies within
            // the edge is within 0.71 of them from some sample's landing point.
            let scale = ratio * s.depth as f64 / z;
            let reach = 0.75 * scale + 0.5;
            let x0 = ((q.x - reach).floor() as i64).max(0);
            let x1 = ((q.x + reach).floor() as i64).min(w - 1);
            let y0 = ((q.y - reach).floor() as i64).max(0);
            let y1 = ((q.y + reach).floor() as i64).min(h - 1);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let i = (y * w + x) as usize;
                    if self.stamp[i] == self.pass {
                        continue;
                    }
                    self.stamp[i] = self.pass;
                    let ray = rays * DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0);
                    // View depth of the ray's cut with the plane at the sample's depth.
                    let t = (s.depth as f64 - origin.z) / ray.z;
                    if !(ray.z > 0.0 && t > 0.0) {
                        continue;
                    }
                    let hit = k * (origin + ray * t);
                    let u = DVec2::new(hit.x / hit.z, hit.y / hit.z);
                    let (rgb, alpha) = m.sample(u);
                    if alpha < MIN_COVERAGE {
                        continue;
                    }
                    if blend(frame, i, m.layer, rgb, alpha, t as f32, depth_tolerance) {
                        changed += 1;
                    }
                }
            }
        }
        changed
    }
}

impl Matte {
    /// The centre of an edge sample's pixel in the cut-out image.
    fn centre(&self, s: &EdgeSample) -> DVec2 {
        let w = self.cutout.width;
        DVec2::new((s.index % w) as f64 + 0.5, (s.index / w) as f64 + 0.5)
    }
}

/// Blends premultiplied `rgb` with coverage `alpha` at view depth `z` over pixel `i`, unless a
/// surface nearer than the edge (beyond `tolerance`) is there. Returns whether the pixel
/// changed.
fn blend(
    frame: &mut Frame,
    i: usize,
    layer: LayerId,
    rgb: [f32; 3],
    alpha: f32,
    z: f32,
    tolerance: f32,
) -> bool {
    let behind = frame.layer[i];
    if behind == NO_LAYER {
        if alpha < 0.5 {
            return false;
        }
        let c = &mut frame.color[i];
        for k in 0..3 {
            c[k] = (rgb[k] / alpha).round().clamp(0.0, 255.0) as u8;
        }
        c[3] = 255;
    } else {
        if behind != layer && frame.depth[i] < z * (1.0 - tolerance) {
            return false;
        }
        let c = &mut frame.color[i];
        for k in 0..3 {
            c[k] = (rgb[k] + (1.0 - alpha) * c[k] as f32)
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
    if alpha >= 0.5 {
        frame.layer[i] = layer;
        frame.depth[i] = z;
    }
    true
}
