//! Triangle setup: projected vertices, edge functions and bounds, in parallel chunks.

use glam::Vec3;

use super::*;

/// Triangles per setup task.
pub(super) const SETUP_CHUNK: usize = 4096;
/// Vertices per projection task.
pub(super) const PROJECT_CHUNK: usize = 8192;

/// A vertex projected once per draw: its outcode and, when it is inside every clipping plane,
/// its snapped position and the values interpolated across triangles (1/Z, attributes / Z).
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Projected {
    pub(super) code: u8,
    pub(super) x: i64,
    pub(super) y: i64,
    pub(super) q: [f64; ATTRS],
}

impl Projected {
    pub(super) fn new(proj: &Projector, p: Vec3, a: [f32; 6]) -> Self {
        let (x, y) = proj.snap(p);
        let iz = 1.0 / p.z as f64;
        let mut q = [iz; ATTRS];
        for (o, a) in q[1..].iter_mut().zip(a) {
            *o = a as f64 * iz;
        }
        Projected { code: 0, x, y, q }
    }
}

/// Triangles `start..end` of one draw call.
#[derive(Clone, Copy, Debug)]
pub(super) struct Range {
    pub(super) call: usize,
    pub(super) start: usize,
    pub(super) end: usize,
}

/// Everything one draw shares between its tasks.
#[derive(Clone, Copy, Debug)]
pub(super) struct Geometry {
    pub(super) planes: ClipPlanes,
    pub(super) proj: Projector,
    pub(super) bounds: Bounds,
    pub(super) bands: usize,
    pub(super) rows: usize,
}

/// One setup task: its triangles, set up and binned by band in submission order.
#[derive(Debug, Default)]
pub(super) struct SetupChunk {
    pub(super) ranges: Vec<Range>,
    pub(super) tris: Vec<SetupTri>,
    pub(super) bins: Vec<Vec<u32>>,
    pub(super) stats: RasterStats,
    pub(super) poly: Vec<ClipVertex>,
    pub(super) tmp: Vec<ClipVertex>,
}

impl SetupChunk {
    pub(super) fn run(
        &mut self,
        calls: &[DrawCall<'_>],
        projected: &[Vec<Projected>],
        g: &Geometry,
    ) {
        self.tris.clear();
        self.stats = RasterStats::default();
        self.bins.resize_with(g.bands, Vec::new);
        for b in &mut self.bins {
            b.clear();
        }
        let ranges = std::mem::take(&mut self.ranges);
        for r in &ranges {
            let (Some(call), Some(pv)) = (calls.get(r.call), projected.get(r.call)) else {
                continue;
            };
            for t in r.start..r.end {
                if let Some(tri) = call.indices.get(3 * t..3 * t + 3) {
                    self.triangle(call, pv, [tri[0], tri[1], tri[2]], r.call as u32, g);
                }
            }
        }
        self.ranges = ranges;
    }

    pub(super) fn triangle(
        &mut self,
        call: &DrawCall<'_>,
        pv: &[Projected],
        idx: [u32; 3],
        c: u32,
        g: &Geometry,
    ) {
        self.stats.triangles += 1;
        // Indices were checked against the vertex count before the draw started.
        let v = idx.map(|i| &call.vertices[i as usize]);
        let (p0, p1, p2) = (v[0].position, v[1].position, v[2].position);
        if call.cull == CullMode::Back {
            // The camera is at the origin: a front face's normal points toward it.
            let facing = p0.dot((p1 - p0).cross(p2 - p0));
            if !(facing < 0.0) {
                self.stats.culled += 1;
                return;
            }
        }
        let pr = idx.map(|i| &pv[i as usize]);
        let codes = [pr[0].code, pr[1].code, pr[2].code];
        if codes[0] & codes[1] & codes[2] != 0
            || !(p0.is_finite() && p1.is_finite() && p2.is_finite())
        {
            self.stats.rejected += 1;
            return;
        }
        let any = codes[0] | codes[1] | codes[2];
        if any == 0 {
            self.push(setup_triangle([pr[0], pr[1], pr[2]], g.bounds, c), g);
            return;
        }
        self.stats.clipped += 1;
        self.poly.clear();
        self.poly
            .extend(v.iter().map(|v| ClipVertex::from_vertex(v)));
        clip_polygon(&g.planes, any, &mut self.poly, &mut self.tmp);
        for i in 1..self.poly.len().saturating_sub(1) {
            let t = [self.poly[0], self.poly[i], self.poly[i + 1]]
                .map(|v| Projected::new(&g.proj, v.p, v.a));
            self.push(setup_triangle([&t[0], &t[1], &t[2]], g.bounds, c), g);
        }
    }

    pub(super) fn push(&mut self, s: Setup, g: &Geometry) {
        match s {
            Setup::Ready(tri) => {
                let index = self.tris.len() as u32;
                let (b0, b1) = (tri.y0 as usize / g.rows, tri.y1 as usize / g.rows);
                for bin in self.bins.iter_mut().take(b1 + 1).skip(b0) {
                    bin.push(index);
                }
                self.tris.push(tri);
            }
            Setup::Degenerate => self.stats.degenerate += 1,
            Setup::Empty => {}
        }
    }
}

/// The pixel bounds of the set flags of a mask, or `None` if none is set.
pub(super) fn mask_bounds(mask: &[bool], w: usize) -> Option<Bounds> {
    let mut b: Option<Bounds> = None;
    for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
        let (x, y) = ((i % w) as u32, (i / w) as u32);
        b = Some(match b {
            None => Bounds {
                x0: x,
                x1: x,
                y0: y,
                y1: y,
            },
            Some(b) => Bounds {
                x0: b.x0.min(x),
                x1: b.x1.max(x),
                y0: b.y0.min(y),
                y1: b.y1.max(y),
            },
        });
    }
    b
}

pub(super) enum Setup {
    Ready(SetupTri),
    Degenerate,
    Empty,
}

pub(super) fn setup_triangle(v: [&Projected; 3], bounds: Bounds, call: u32) -> Setup {
    let mut v = v;
    let area = (v[1].x - v[0].x) * (v[2].y - v[0].y) - (v[1].y - v[0].y) * (v[2].x - v[0].x);
    if area == 0 {
        return Setup::Degenerate;
    }
    if area < 0 {
        v.swap(1, 2);
    }
    // Pixel columns whose centre `i * ONE + HALF` lies within the snapped extent.
    let min_x = v[0].x.min(v[1].x).min(v[2].x);
    let max_x = v[0].x.max(v[1].x).max(v[2].x);
    let min_y = v[0].y.min(v[1].y).min(v[2].y);
    let max_y = v[0].y.max(v[1].y).max(v[2].y);
    let x0 = ceil_div(min_x - HALF, ONE).max(bounds.x0 as i64);
    let x1 = (max_x - HALF).div_euclid(ONE).min(bounds.x1 as i64);
    let y0 = ceil_div(min_y - HALF, ONE).max(bounds.y0 as i64);
    let y1 = (max_y - HALF).div_euclid(ONE).min(bounds.y1 as i64);
    if x0 > x1 || y0 > y1 {
        return Setup::Empty;
    }
    let mut edges = [Edge {
        e00: 0,
        step_x: 0,
        step_y: 0,
    }; 3];
    for (e, edge) in edges.iter_mut().enumerate() {
        let (a, b) = (v[e], v[(e + 1) % 3]);
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        // E(p) = dx (p.y - a.y) - dy (p.x - a.x), positive inside; at pixel (0, 0) p = HALF.
        let bias = if is_top_left(dx, dy) { 0 } else { -1 };
        *edge = Edge {
            e00: dx * (HALF - a.y) - dy * (HALF - a.x) + bias,
            step_x: -dy * ONE,
            step_y: dx * ONE,
        };
    }
    // Attribute planes through the snapped vertices, in pixel units; the determinant is the
    // exact integer area.
    let unit = ONE as f64;
    let (q0x, q0y) = (v[0].x as f64 / unit, v[0].y as f64 / unit);
    let (d1x, d1y) = (
        (v[1].x - v[0].x) as f64 / unit,
        (v[1].y - v[0].y) as f64 / unit,
    );
    let (d2x, d2y) = (
        (v[2].x - v[0].x) as f64 / unit,
        (v[2].y - v[0].y) as f64 / unit,
    );
    let inv_det = (unit * unit) / area.abs() as f64;
    let mut base = [0f32; ATTRS];
    let mut gx = [0f32; ATTRS];
    let mut gy = [0f32; ATTRS];
    for k in 0..ATTRS {
        let (a1, a2) = (v[1].q[k] - v[0].q[k], v[2].q[k] - v[0].q[k]);
        let gxk = (a1 * d2y - a2 * d1y) * inv_det;
        let gyk = (a2 * d1x - a1 * d2x) * inv_det;
        gx[k] = gxk as f32;
        gy[k] = gyk as f32;
        base[k] = (v[0].q[k] - gxk * q0x - gyk * q0y) as f32;
    }
    Setup::Ready(SetupTri {
        edges,
        x0: x0 as u32,
        x1: x1 as u32,
        y0: y0 as u32,
        y1: y1 as u32,
        call,
        base,
        gx,
        gy,
    })
}
