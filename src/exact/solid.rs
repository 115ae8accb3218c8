//! Exact scenes of solid shapes: planes of any orientation, rectangles and axis-aligned boxes,
//! each with a solid texture (a colour as a function of the world position, so every face of a
//! box and every tilt of a plane is textured without a parameterisation), ray-cast from any
//! camera. The pipeline tests of single views (transfer, hole classification, the fills) compare
//! the renderer with these views; they share no code with the code under test beyond the camera
//! model. [`oracle`] is the resampling ceiling of one reference view, decided by surface index.

use glam::{DVec2, DVec3};

use crate::camera::{Camera, Intrinsics, Pose};
use crate::error::Result;
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};

/// A solid texture: a base colour modulated by sinusoids of the world position.
#[derive(Clone, Copy, Debug)]
pub struct Texture {
    /// Mean colour.
    pub base: [f64; 3],
    /// Modulation amplitude (0..=127).
    pub amplitude: f64,
    /// Period of the pattern in world units.
    pub period: f64,
}

impl Texture {
    /// The colour at world point `p` (opaque).
    pub fn color(&self, p: DVec3) -> [u8; 4] {
        let w = std::f64::consts::TAU / self.period;
        let a = (w * p.x).sin() * (w * 0.8 * p.y).cos();
        let b = (w * 0.6 * (p.x + p.y) + 1.0).sin() * (w * 0.7 * p.z).cos();
        let c = (w * 1.3 * (p.y - 0.5 * p.x) + 2.0).sin();
        let v = [a, b, c];
        let mut out = [0u8; 4];
        for ch in 0..3 {
            out[ch] = (self.base[ch] + self.amplitude * v[ch])
                .round()
                .clamp(0.0, 255.0) as u8;
        }
        out[3] = 255;
        out
    }
}

/// A surface's geometry, in world coordinates.
#[derive(Clone, Copy, Debug)]
pub enum Shape {
    /// `n . X = d`.
    Plane {
        /// The normal.
        n: DVec3,
        /// The offset along the normal.
        d: f64,
    },
    /// An axis-aligned box.
    Box {
        /// The corner of least coordinates.
        min: DVec3,
        /// The corner of greatest coordinates.
        max: DVec3,
    },
    /// A rectangle: centre, two orthonormal in-plane axes and half sizes.
    Rect {
        /// The centre.
        center: DVec3,
        /// The first in-plane axis (unit).
        u: DVec3,
        /// The second in-plane axis (unit, orthogonal to `u`).
        v: DVec3,
        /// Half sizes along `u` and `v`.
        half: DVec2,
    },
}

/// A shape with the layer id its pixels carry and its texture.
#[derive(Clone, Copy, Debug)]
pub struct Surface {
    /// Its geometry.
    pub shape: Shape,
    /// The layer id of the pixels that see it.
    pub layer: LayerId,
    /// Its texture.
    pub texture: Texture,
}

/// Surfaces; a ray sees the nearest.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// The surfaces, indexed by [`Render::surface`].
    pub surfaces: Vec<Surface>,
}

/// A ray-cast image with the surface seen at each pixel.
pub struct Render {
    /// Colour, camera-space depth and layer id per pixel.
    pub frame: Frame,
    /// Index of the surface hit, `usize::MAX` for none.
    pub surface: Vec<usize>,
    /// The world point hit.
    pub point: Vec<DVec3>,
}

impl Scene {
    /// The scene with one more surface.
    pub fn with(mut self, shape: Shape, layer: LayerId, texture: Texture) -> Self {
        self.surfaces.push(Surface {
            shape,
            layer,
            texture,
        });
        self
    }

    /// Nearest hit along `origin + t dir`, `t > 1e-9`.
    pub fn hit(&self, origin: DVec3, dir: DVec3) -> Option<(f64, usize)> {
        let mut best: Option<(f64, usize)> = None;
        for (i, s) in self.surfaces.iter().enumerate() {
            let t = match s.shape {
                Shape::Plane { n, d } => {
                    let den = n.dot(dir);
                    if den.abs() < 1e-15 {
                        continue;
                    }
                    (d - n.dot(origin)) / den
                }
                Shape::Rect { center, u, v, half } => {
                    let n = u.cross(v);
                    let den = n.dot(dir);
                    if den.abs() < 1e-15 {
                        continue;
                    }
                    let t = n.dot(center - origin) / den;
                    let p = origin + t * dir - center;
                    if p.dot(u).abs() > half.x || p.dot(v).abs() > half.y {
                        continue;
                    }
                    t
                }
                Shape::Box { min, max } => {
                    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                    for a in 0..3 {
                        if dir[a].abs() < 1e-15 {
                            if origin[a] < min[a] || origin[a] > max[a] {
                                t0 = f64::INFINITY;
                            }
                            continue;
                        }
                        let ta = (min[a] - origin[a]) / dir[a];
                        let tb = (max[a] - origin[a]) / dir[a];
                        t0 = t0.max(ta.min(tb));
                        t1 = t1.min(ta.max(tb));
                    }
                    if t0 > t1 {
                        continue;
                    }
                    if t0 > 1e-9 { t0 } else { t1 }
                }
            };
            if t > 1e-9 && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, i));
            }
        }
        best
    }

    /// The exact image from `camera`: the scene point at each pixel centre. Fails for a size
    /// [`Frame::new`] refuses.
    pub fn render(&self, camera: &Camera, w: u32, h: u32) -> Result<Render> {
        let mut frame = Frame::new(w, h)?;
        let n = frame.len();
        let mut surface = vec![usize::MAX; n];
        let mut point = vec![DVec3::ZERO; n];
        let kinv = camera.intrinsics.inverse_matrix();
        let rt = camera.pose.rotation.transpose();
        let c = camera.center();
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                // Camera-space direction with z = 1: the ray parameter is the depth.
                let d = kinv * DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0);
                if let Some((t, s)) = self.hit(c, rt * d) {
                    let p = c + t * (rt * d);
                    let sf = &self.surfaces[s];
                    frame.color[i] = sf.texture.color(p);
                    frame.depth[i] = t as f32;
                    frame.layer[i] = sf.layer;
                    surface[i] = s;
                    point[i] = p;
                }
            }
        }
        Ok(Render {
            frame,
            surface,
            point,
        })
    }

    /// The exact view from `camera` as a reference view, with the surface index per pixel.
    pub fn reference(
        &self,
        camera: &Camera,
        w: u32,
        h: u32,
    ) -> Result<(ReferenceView, Vec<usize>)> {
        let r = self.render(camera, w, h)?;
        Ok((ReferenceView::new(*camera, r.frame)?, r.surface))
    }
}

/// The oracle: exact geometry, then bilinear resampling of the reference. For each target pixel
/// whose scene point the reference sees (inside it, not occluded, all four bilinear taps on the
/// same surface), the reference sampled bilinearly at the point's exact projection. Returns the
/// colours, that "commonly visible" mask and the exact view from `target`.
pub fn oracle(
    scene: &Scene,
    reference: &ReferenceView,
    ref_surface: &[usize],
    target: &Camera,
    w: u32,
    h: u32,
) -> Result<(Vec<[u8; 4]>, Vec<bool>, Render)> {
    let truth = scene.render(target, w, h)?;
    let rf = &reference.frame;
    let (rw, rh) = (rf.width() as usize, rf.height() as usize);
    let mut out = vec![[0u8; 4]; truth.frame.len()];
    let mut mask = vec![false; truth.frame.len()];
    for i in 0..truth.frame.len() {
        let s = truth.surface[i];
        if s == usize::MAX {
            continue;
        }
        let p = truth.point[i];
        let Some(q) = reference.camera.project(p) else {
            continue;
        };
        let (fx, fy) = (q.x - 0.5, q.y - 0.5);
        if fx < 0.0 || fy < 0.0 || fx >= (rw - 1) as f64 || fy >= (rh - 1) as f64 {
            continue;
        }
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
        let z = reference.camera.depth_of(p);
        let taps = [(x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)];
        let visible = taps.iter().all(|&(x, y)| {
            let j = y * rw + x;
            ref_surface[j] == s && ((rf.depth[j] as f64 - z).abs() < 0.02 * z)
        });
        if !visible {
            continue;
        }
        let wts = [
            (1.0 - ax) * (1.0 - ay),
            ax * (1.0 - ay),
            (1.0 - ax) * ay,
            ax * ay,
        ];
        let mut c = [0.0f64; 4];
        for (&(x, y), wt) in taps.iter().zip(wts) {
            let col = rf.color[y * rw + x];
            for ch in 0..4 {
                c[ch] += wt * col[ch] as f64;
            }
        }
        out[i] = c.map(|v| v.round().clamp(0.0, 255.0) as u8);
        mask[i] = true;
    }
    Ok((out, mask, truth))
}

/// A frame's colours with uncovered pixels black.
pub fn colors(frame: &Frame) -> Vec<[u8; 4]> {
    frame
        .color
        .iter()
        .zip(&frame.layer)
        .map(|(&c, &l)| if l == NO_LAYER { [0, 0, 0, 255] } else { c })
        .collect()
}

/// A camera of `w x h` with focal `f` and the principal point at the centre, at `pose`.
pub fn camera(f: f64, w: u32, h: u32, pose: Pose) -> Camera {
    Camera::new(
        Intrinsics::new(f, DVec2::new(w as f64 / 2.0, h as f64 / 2.0)),
        pose,
    )
}

/// A camera at `center` with the world's axes (looking along +Z).
pub fn at(f: f64, w: u32, h: u32, center: DVec3) -> Camera {
    camera(f, w, h, Pose::from_center(glam::DMat3::IDENTITY, center))
}

/// A smooth texture of long period.
pub const SMOOTH: Texture = Texture {
    base: [128.0, 120.0, 110.0],
    amplitude: 90.0,
    period: 0.35,
};
/// A busy texture of short period.
pub const BUSY: Texture = Texture {
    base: [90.0, 140.0, 200.0],
    amplitude: 60.0,
    period: 0.15,
};
/// A box's texture: saturated, of very short period.
pub const BOX: Texture = Texture {
    base: [220.0, 90.0, 40.0],
    amplitude: 35.0,
    period: 0.06,
};

/// A textured wall at depth `z` facing the camera.
pub fn wall(z: f64) -> Shape {
    Shape::Plane { n: DVec3::Z, d: z }
}
