//! Triangle edges, clipping against the view frustum, projection to the pixel grid.

use glam::Vec3;

use crate::camera::Intrinsics;

use super::*;

/// One edge function `E(i, j) = e00 + i * step_x + j * step_y` at pixel centres, with the fill
/// rule's bias folded into `e00` (inside: `E >= 0`).
#[derive(Clone, Copy, Debug)]
pub(super) struct Edge {
    pub(super) e00: i64,
    pub(super) step_x: i64,
    pub(super) step_y: i64,
}

/// A triangle ready to scan: edges, pixel bounds and attribute planes.
#[derive(Clone, Copy, Debug)]
pub(super) struct SetupTri {
    pub(super) edges: [Edge; 3],
    pub(super) x0: u32,
    pub(super) x1: u32,
    pub(super) y0: u32,
    pub(super) y1: u32,
    pub(super) call: u32,
    /// Attribute planes: `value(x, y) = base + gx * x + gy * y` at pixel-centre coordinates.
    pub(super) base: [f32; ATTRS],
    pub(super) gx: [f32; ATTRS],
    pub(super) gy: [f32; ATTRS],
}

/// A clip-space vertex: camera-space position and the six attributes (uv, rgba).
#[derive(Clone, Copy, Debug)]
pub(super) struct ClipVertex {
    pub(super) p: Vec3,
    pub(super) a: [f32; 6],
}

impl ClipVertex {
    pub(super) fn from_vertex(v: &RasterVertex) -> Self {
        ClipVertex {
            p: v.position,
            a: [v.uv.x, v.uv.y, v.color.x, v.color.y, v.color.z, v.color.w],
        }
    }

    pub(super) fn lerp(&self, other: &ClipVertex, t: f32) -> Self {
        let mut a = self.a;
        for (x, y) in a.iter_mut().zip(other.a) {
            *x += (y - *x) * t;
        }
        ClipVertex {
            p: self.p + (other.p - self.p) * t,
            a,
        }
    }
}

/// The five clipping planes, as `d(P) = n . P + w >= 0` inside.
#[derive(Clone, Copy, Debug)]
pub(super) struct ClipPlanes {
    pub(super) planes: [(Vec3, f32); 5],
}

impl ClipPlanes {
    pub(super) fn new(k: &Intrinsics, width: u32, height: u32, near: f32) -> Self {
        let fx = k.focal as f32;
        let fy = (k.aspect * k.focal) as f32;
        let s = k.skew as f32;
        let (cx, cy) = (k.principal.x as f32, k.principal.y as f32);
        // Half an image beyond each border: big enough that clipping there is rare, small
        // enough that snapped coordinates stay far from any overflow.
        let g = 0.5 * width.max(height) as f32 + 16.0;
        let (w, h) = (width as f32, height as f32);
        ClipPlanes {
            planes: [
                (Vec3::Z, -near),
                (Vec3::new(fx, s, cx + g), 0.0),
                (Vec3::new(-fx, -s, w + g - cx), 0.0),
                (Vec3::new(0.0, fy, cy + g), 0.0),
                (Vec3::new(0.0, -fy, h + g - cy), 0.0),
            ],
        }
    }

    pub(super) fn distance(&self, plane: usize, p: Vec3) -> f32 {
        let (n, w) = self.planes[plane];
        n.dot(p) + w
    }

    /// Bit `k` set where `p` is outside plane `k`.
    pub(super) fn outcode(&self, p: Vec3) -> u8 {
        let mut code = 0;
        for k in 0..5 {
            // `!(d >= 0)` also marks NaN positions as outside.
            if !(self.distance(k, p) >= 0.0) {
                code |= 1 << k;
            }
        }
        code
    }
}

/// Clips the polygon in `poly` against every plane in `mask`, using `tmp` as scratch.
pub(super) fn clip_polygon(
    planes: &ClipPlanes,
    mask: u8,
    poly: &mut Vec<ClipVertex>,
    tmp: &mut Vec<ClipVertex>,
) {
    for k in 0..5 {
        if mask & (1 << k) == 0 {
            continue;
        }
        tmp.clear();
        let n = poly.len();
        for i in 0..n {
            let a = poly[i];
            let b = poly[(i + 1) % n];
            let da = planes.distance(k, a.p);
            let db = planes.distance(k, b.p);
            let (ina, inb) = (da >= 0.0, db >= 0.0);
            if ina {
                tmp.push(a);
            }
            if ina != inb {
                // From the inside endpoint toward the outside one: the neighbour sharing this
                // edge computes exactly the same point.
                let (inside, outside, di, dout) = if ina { (a, b, da, db) } else { (b, a, db, da) };
                let t = di / (di - dout);
                tmp.push(inside.lerp(&outside, t));
            }
        }
        std::mem::swap(poly, tmp);
        if poly.len() < 3 {
            poly.clear();
            return;
        }
    }
}

/// Projects a camera-space point to pixel coordinates.
#[derive(Clone, Copy, Debug)]
pub(super) struct Projector {
    pub(super) fx: f64,
    pub(super) fy: f64,
    pub(super) s: f64,
    pub(super) cx: f64,
    pub(super) cy: f64,
    /// Snapped coordinates are clamped to this range (sub-pixel units), a little beyond the
    /// guard band, so rounding noise cannot push them anywhere dangerous.
    pub(super) limit: f64,
}

impl Projector {
    pub(super) fn new(k: &Intrinsics, width: u32, height: u32) -> Self {
        Projector {
            fx: k.focal,
            fy: k.aspect * k.focal,
            s: k.skew,
            cx: k.principal.x,
            cy: k.principal.y,
            limit: 4.0 * (width.max(height) as f64 + 64.0) * ONE as f64,
        }
    }

    /// Pixel coordinates in sub-pixel fixed point.
    pub(super) fn snap(&self, p: Vec3) -> (i64, i64) {
        let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
        let px = (self.fx * x + self.s * y) / z + self.cx;
        let py = self.fy * y / z + self.cy;
        let q = |v: f64| (v * ONE as f64).round().clamp(-self.limit, self.limit) as i64;
        (q(px), q(py))
    }
}

/// Whether the directed edge `d` is a top or a left edge of a triangle with positive area
/// (`(x1-x0)(y2-y0) - (y1-y0)(x2-x0) > 0`, clockwise on screen with y down): left edges go up,
/// top edges are horizontal and go right. For every non-zero `d`, exactly one of `d` and `-d`
/// qualifies, which is what makes shared edges covered once.
pub(super) fn is_top_left(dx: i64, dy: i64) -> bool {
    dy < 0 || (dy == 0 && dx > 0)
}

/// Pixel bounds that one draw may touch.
#[derive(Clone, Copy, Debug)]
pub(super) struct Bounds {
    pub(super) x0: u32,
    pub(super) x1: u32,
    pub(super) y0: u32,
    pub(super) y1: u32,
}

/// Ceil of `a / b` for `b > 0`.
pub(super) fn ceil_div(a: i64, b: i64) -> i64 {
    let q = a.div_euclid(b);
    if a.rem_euclid(b) != 0 { q + 1 } else { q }
}
