//! A CPU triangle rasterizer for 3-D model layers: colour, camera-space depth and layer id per
//! pixel, for any calibrated camera.
//!
//! The paper renders a 3-D layer "using conventional 3-D graphics" at its reference pose and then
//! treats the result like any image layer. Here that renderer is plain Rust, so a model can be
//! drawn straight into a background reference camera (including its skew and aspect ratio),
//! written into the same [`Frame`] the rest of the crate uses, with the same pixel-centre
//! convention.
//!
//! What it does, and why:
//! - **Vertices in camera space.** A [`DrawCall`] carries vertices already moved into the camera's
//!   frame (vision axes: +Z forward, y down), so the rasterizer only needs the intrinsics.
//! - **Clipping** against the near plane `Z = near` and a guard band around the image (four planes
//!   through the camera centre, half an image size outside each border), in camera space, before
//!   projection: what survives has positive depth and pixel coordinates small enough for exact
//!   fixed-point edge functions. An intersection is always computed from the inside endpoint of
//!   an edge toward the outside one, so two triangles sharing an edge clip it identically.
//! - **Fixed-point edge functions** (8 sub-pixel bits, 64-bit integers) evaluated at pixel centres
//!   `(i + 0.5, j + 0.5)` with the **top-left fill rule**: a pixel centre exactly on an edge belongs
//!   to the triangle only if that edge is a top or a left edge. Adjacent triangles therefore cover
//!   every pixel between them exactly once (no cracks, no double writes).
//! - **Perspective-correct interpolation**: `1/Z` and every attribute divided by `Z` are affine in
//!   the image; they are interpolated as planes and divided back per pixel. The depth written is
//!   camera-space `Z = 1 / (1/Z)`, exact for a planar triangle.
//! - **Depth test** against what the frame already holds: a pixel is written when it is uncovered
//!   ([`NO_LAYER`]) or the new sample is nearer. Draw into a cleared frame for a plain render, or
//!   into a partly filled one to fill holes (with a mask: only the masked pixels are touched).
//! - **Back-face culling** where the material allows it ([`CullMode::Back`]): front faces are the
//!   counter-clockwise ones seen from the side their right-handed normal points to (glTF's rule),
//!   decided in camera space, so it does not depend on the image's axis orientation.
//! - **Bands in parallel**: triangles are set up once, binned by the rows they touch, and bands of
//!   rows are rasterized on Bevy's compute task pool, each band owning its rows of the buffers.
//!
//! - **Textures** are sampled with the glTF sampler's wrap modes and magnification filter, and
//!   minified trilinearly from a mip chain, the level of detail coming from the analytic screen
//!   derivatives of the perspective-correct texture coordinates (a small or distant textured
//!   surface would otherwise alias, and its transferred views would disagree with direct renders).
//!
//! Colours are linear RGBA in the vertices and textures and written as sRGB8 with alpha 255: a
//! covered pixel is opaque. Alpha only decides coverage ([`AlphaMode`]).
//!
//! ```
//! use bevy_layered_ibr::camera::Intrinsics;
//! use bevy_layered_ibr::raster::{AlphaMode, CullMode, DrawCall, RasterSettings, RasterVertex, Rasterizer};
//! use bevy_layered_ibr::frame::Frame;
//! use glam::{DVec2, Vec2, Vec3, Vec4};
//!
//! // A square 2 m wide at depth 4, seen by a 64x64 camera with f = 32: it covers 16x16 pixels.
//! let v = |x: f32, y: f32| RasterVertex::new(Vec3::new(x, y, 4.0), Vec2::ZERO, Vec4::ONE);
//! let vertices = [v(-1.0, -1.0), v(1.0, -1.0), v(1.0, 1.0), v(-1.0, 1.0)];
//! let call = DrawCall {
//!     vertices: &vertices,
//!     indices: &[0, 1, 2, 0, 2, 3],
//!     texture: None,
//!     cull: CullMode::None,
//!     alpha: AlphaMode::Opaque,
//! };
//! let mut frame = Frame::new(64, 64).unwrap();
//! let k = Intrinsics::new(32.0, DVec2::new(32.0, 32.0));
//! let stats = Rasterizer::new()
//!     .draw(&mut frame, &k, &[call], 3, None, &RasterSettings::default())
//!     .unwrap();
//! assert_eq!(stats.fragments, 16 * 16);
//! assert_eq!(frame.covered_count(), 256);
//! assert_eq!(frame.depth[frame.index(32, 32)], 4.0);
//! ```

use bevy::tasks::TaskPool;
use glam::{Vec2, Vec3, Vec4};

use crate::camera::Intrinsics;
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER};

/// Sub-pixel precision of the snapped vertex positions (bits).
pub const SUBPIXEL_BITS: u32 = 8;
const ONE: i64 = 1 << SUBPIXEL_BITS;
const HALF: i64 = ONE / 2;

/// Number of interpolated values: 1/Z, then u, v, r, g, b, a divided by Z.
const ATTRS: usize = 7;

/// A vertex in the camera's frame (vision axes), with its texture coordinate and linear colour.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct RasterVertex {
    /// Camera-space position (+Z forward, y down).
    pub position: Vec3,
    /// Texture coordinate (glTF convention: (0, 0) is the first texel of the first row).
    pub uv: Vec2,
    /// Linear RGBA, multiplied with the texture.
    pub color: Vec4,
}

impl RasterVertex {
    /// A vertex from its parts.
    pub fn new(position: Vec3, uv: Vec2, color: Vec4) -> Self {
        RasterVertex {
            position,
            uv,
            color,
        }
    }
}

/// How texture coordinates outside `[0, 1]` are folded back (glTF sampler wrap modes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Wrap {
    /// Tiles the texture.
    #[default]
    Repeat,
    /// Repeats the border texels.
    ClampToEdge,
    /// Tiles the texture, mirrored every other tile.
    MirroredRepeat,
}

/// Texture magnification filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Filter {
    /// The texel whose area contains the sample.
    Nearest,
    /// Bilinear interpolation of the four nearest texel centres.
    #[default]
    Linear,
}

/// An RGBA texture in linear colour (straight alpha), with its sampler.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    /// Level 0 is the image; each next level halves the size (at least 1 texel), averaging 2x2
    /// texels in linear colour.
    levels: Vec<Level>,
    /// Wrap mode along u.
    pub wrap_u: Wrap,
    /// Wrap mode along v.
    pub wrap_v: Wrap,
    /// Magnification filter (and the minification filter when `mipmaps` is off).
    pub filter: Filter,
    /// Whether minified samples blend the two nearest mip levels (trilinear filtering), which
    /// keeps distant or small textured surfaces from aliasing. On by default; glTF samplers whose
    /// minification filter is plain `NEAREST` or `LINEAR` turn it off.
    pub mipmaps: bool,
}

/// One mip level.
#[derive(Clone, Debug, PartialEq)]
struct Level {
    width: u32,
    height: u32,
    texels: Vec<Vec4>,
}

impl Level {
    /// The next smaller level: each texel averages the (up to) 2x2 texels it covers.
    fn half(&self) -> Level {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let at = |x: u32, y: u32| {
            let (x, y) = (x.min(self.width - 1), y.min(self.height - 1));
            self.texels
                .get((y * self.width + x) as usize)
                .copied()
                .unwrap_or(Vec4::ZERO)
        };
        let mut texels = Vec::with_capacity((w * h) as usize);
        for y in 0..h {
            for x in 0..w {
                let (x2, y2) = (2 * x, 2 * y);
                texels.push(
                    (at(x2, y2) + at(x2 + 1, y2) + at(x2, y2 + 1) + at(x2 + 1, y2 + 1)) * 0.25,
                );
            }
        }
        Level {
            width: w,
            height: h,
            texels,
        }
    }
}

impl Texture {
    /// A texture from sRGB8 pixels (row-major, first row at v = 0), converted to linear colour;
    /// alpha is linear already.
    pub fn from_srgba8(width: u32, height: u32, pixels: &[[u8; 4]]) -> Result<Self> {
        crate::frame::check_size(width, height)?;
        if pixels.len() != width as usize * height as usize {
            return Err(IbrError::Invalid(format!(
                "a {width}x{height} texture needs {} pixels, got {}",
                width as usize * height as usize,
                pixels.len()
            )));
        }
        let lut = srgb_decode_table();
        let texels = pixels
            .iter()
            .map(|p| {
                Vec4::new(
                    lut[p[0] as usize],
                    lut[p[1] as usize],
                    lut[p[2] as usize],
                    p[3] as f32 / 255.0,
                )
            })
            .collect();
        let mut levels = vec![Level {
            width,
            height,
            texels,
        }];
        while let Some(last) = levels.last()
            && (last.width > 1 || last.height > 1)
        {
            let next = last.half();
            levels.push(next);
        }
        Ok(Texture {
            levels,
            wrap_u: Wrap::Repeat,
            wrap_v: Wrap::Repeat,
            filter: Filter::Linear,
            mipmaps: true,
        })
    }

    /// The same texture with mipmapping on or off.
    pub fn with_mipmaps(mut self, on: bool) -> Self {
        self.mipmaps = on;
        self
    }

    /// The same texture with another sampler.
    pub fn with_sampler(mut self, wrap_u: Wrap, wrap_v: Wrap, filter: Filter) -> Self {
        self.wrap_u = wrap_u;
        self.wrap_v = wrap_v;
        self.filter = filter;
        self
    }

    /// Width in texels.
    pub fn width(&self) -> u32 {
        self.levels[0].width
    }

    /// Height in texels.
    pub fn height(&self) -> u32 {
        self.levels[0].height
    }

    /// Number of mip levels (1 for a 1x1 texture).
    pub fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// The linear colour of texel `(x, y)` of level 0 (wrapped like a sample).
    pub fn texel(&self, x: i32, y: i32) -> Vec4 {
        self.level_texel(0, x, y)
    }

    fn level_texel(&self, level: usize, x: i32, y: i32) -> Vec4 {
        let Some(l) = self.levels.get(level) else {
            return Vec4::ZERO;
        };
        let xi = wrap(x, l.width as i32, self.wrap_u);
        let yi = wrap(y, l.height as i32, self.wrap_v);
        l.texels
            .get(yi as usize * l.width as usize + xi as usize)
            .copied()
            .unwrap_or(Vec4::ZERO)
    }

    /// Samples level 0 at texture coordinate `uv` with the magnification filter (texel `(x, y)`
    /// covers `[x, x+1) / width` by `[y, y+1) / height`; its centre is at `(x + 0.5) / width`).
    pub fn sample(&self, uv: Vec2) -> Vec4 {
        self.sample_level(0, uv, self.filter)
    }

    /// Samples with a level of detail `lod = log2(texels per pixel)`: the magnification filter
    /// at `lod <= 0` (or without mipmaps), otherwise bilinear in the two nearest levels,
    /// blended.
    pub fn sample_lod(&self, uv: Vec2, lod: f32) -> Vec4 {
        if !self.mipmaps || !(lod > 0.0) {
            return self.sample(uv);
        }
        let top = (self.levels.len() - 1) as f32;
        let lod = lod.min(top);
        let l0 = lod.floor();
        let t = lod - l0;
        let a = self.sample_level(l0 as usize, uv, Filter::Linear);
        if t <= 0.0 || l0 >= top {
            return a;
        }
        let b = self.sample_level(l0 as usize + 1, uv, Filter::Linear);
        a + (b - a) * t
    }

    fn sample_level(&self, level: usize, uv: Vec2, filter: Filter) -> Vec4 {
        let Some(l) = self.levels.get(level) else {
            return Vec4::ZERO;
        };
        let x = uv.x * l.width as f32;
        let y = uv.y * l.height as f32;
        match filter {
            // Float-to-int casts saturate (NaN gives 0), so any coordinate is safe.
            Filter::Nearest => self.level_texel(level, x.floor() as i32, y.floor() as i32),
            Filter::Linear => {
                let (x, y) = (x - 0.5, y - 0.5);
                let (fx, fy) = (x.floor(), y.floor());
                let (tx, ty) = (x - fx, y - fy);
                let (ix, iy) = (fx as i32, fy as i32);
                let a = self.level_texel(level, ix, iy);
                let b = self.level_texel(level, ix.saturating_add(1), iy);
                let c = self.level_texel(level, ix, iy.saturating_add(1));
                let d = self.level_texel(level, ix.saturating_add(1), iy.saturating_add(1));
                let top = a + (b - a) * tx;
                let bottom = c + (d - c) * tx;
                top + (bottom - top) * ty
            }
        }
    }

    /// The level of detail of a sample whose texture coordinates change by `(du/dx, dv/dx)`
    /// and `(du/dy, dv/dy)` per pixel: log2 of the longer footprint side, in texels.
    pub fn lod(&self, dx: Vec2, dy: Vec2) -> f32 {
        let size = Vec2::new(self.width() as f32, self.height() as f32);
        let (a, b) = ((dx * size).length_squared(), (dy * size).length_squared());
        0.5 * a.max(b).max(1e-12).log2()
    }
}

fn wrap(i: i32, n: i32, mode: Wrap) -> i32 {
    match mode {
        Wrap::Repeat => i.rem_euclid(n),
        Wrap::ClampToEdge => i.clamp(0, n - 1),
        Wrap::MirroredRepeat => {
            let m = i.rem_euclid(2 * n);
            if m >= n { 2 * n - 1 - m } else { m }
        }
    }
}

/// Which triangles are skipped by orientation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CullMode {
    /// Both sides are drawn (glTF `doubleSided: true`).
    None,
    /// Triangles seen from behind are skipped (glTF's default).
    #[default]
    Back,
}

/// How a fragment's alpha (vertex alpha times texture alpha) decides whether it covers its
/// pixel. Covered pixels are always written opaque.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum AlphaMode {
    /// Alpha is ignored.
    #[default]
    Opaque,
    /// Covered where alpha >= `cutoff` (glTF `MASK`).
    Mask {
        /// The threshold.
        cutoff: f32,
    },
    /// Covered where alpha >= 0.5: a frame has no room for partial coverage, so glTF `BLEND`
    /// materials are drawn as their opaque half.
    Blend,
}

impl AlphaMode {
    fn threshold(self) -> Option<f32> {
        match self {
            AlphaMode::Opaque => None,
            AlphaMode::Mask { cutoff } => Some(cutoff),
            AlphaMode::Blend => Some(0.5),
        }
    }
}

/// One batch of triangles sharing a texture and material flags.
#[derive(Clone, Copy, Debug)]
pub struct DrawCall<'a> {
    /// Vertices in camera space.
    pub vertices: &'a [RasterVertex],
    /// Three indices per triangle into `vertices`.
    pub indices: &'a [u32],
    /// The texture multiplied with the vertex colour, if any.
    pub texture: Option<&'a Texture>,
    /// Culling.
    pub cull: CullMode,
    /// Coverage by alpha.
    pub alpha: AlphaMode,
}

/// Rasterizer parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterSettings {
    /// Camera-space depth of the near clipping plane, in scene units; finite and > 0.
    pub near: f32,
}

impl Default for RasterSettings {
    fn default() -> Self {
        RasterSettings { near: 1e-3 }
    }
}

/// What one draw did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RasterStats {
    /// Triangles submitted.
    pub triangles: usize,
    /// Skipped as back faces.
    pub culled: usize,
    /// Entirely behind the near plane or outside the guard band (or with non-finite vertices).
    pub rejected: usize,
    /// Cut by a clipping plane (they may still be drawn in part).
    pub clipped: usize,
    /// Triangles (after clipping) whose snapped area is zero.
    pub degenerate: usize,
    /// Pixels written (passed the depth test, the alpha test and the mask).
    pub fragments: usize,
}

impl std::ops::AddAssign for RasterStats {
    fn add_assign(&mut self, o: Self) {
        self.triangles += o.triangles;
        self.culled += o.culled;
        self.rejected += o.rejected;
        self.clipped += o.clipped;
        self.degenerate += o.degenerate;
        self.fragments += o.fragments;
    }
}

/// One edge function `E(i, j) = e00 + i * step_x + j * step_y` at pixel centres, with the fill
/// rule's bias folded into `e00` (inside: `E >= 0`).
#[derive(Clone, Copy, Debug)]
struct Edge {
    e00: i64,
    step_x: i64,
    step_y: i64,
}

/// A triangle ready to scan: edges, pixel bounds and attribute planes.
#[derive(Clone, Copy, Debug)]
struct SetupTri {
    edges: [Edge; 3],
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
    call: u32,
    /// Attribute planes: `value(x, y) = base + gx * x + gy * y` at pixel-centre coordinates.
    base: [f32; ATTRS],
    gx: [f32; ATTRS],
    gy: [f32; ATTRS],
}

/// A clip-space vertex: camera-space position and the six attributes (uv, rgba).
#[derive(Clone, Copy, Debug)]
struct ClipVertex {
    p: Vec3,
    a: [f32; 6],
}

impl ClipVertex {
    fn from_vertex(v: &RasterVertex) -> Self {
        ClipVertex {
            p: v.position,
            a: [v.uv.x, v.uv.y, v.color.x, v.color.y, v.color.z, v.color.w],
        }
    }

    fn lerp(&self, other: &ClipVertex, t: f32) -> Self {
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
struct ClipPlanes {
    planes: [(Vec3, f32); 5],
}

impl ClipPlanes {
    fn new(k: &Intrinsics, width: u32, height: u32, near: f32) -> Self {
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

    fn distance(&self, plane: usize, p: Vec3) -> f32 {
        let (n, w) = self.planes[plane];
        n.dot(p) + w
    }

    /// Bit `k` set where `p` is outside plane `k`.
    fn outcode(&self, p: Vec3) -> u8 {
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
fn clip_polygon(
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
struct Projector {
    fx: f64,
    fy: f64,
    s: f64,
    cx: f64,
    cy: f64,
    /// Snapped coordinates are clamped to this range (sub-pixel units), a little beyond the
    /// guard band, so rounding noise cannot push them anywhere dangerous.
    limit: f64,
}

impl Projector {
    fn new(k: &Intrinsics, width: u32, height: u32) -> Self {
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
    fn snap(&self, p: Vec3) -> (i64, i64) {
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
fn is_top_left(dx: i64, dy: i64) -> bool {
    dy < 0 || (dy == 0 && dx > 0)
}

/// Pixel bounds that one draw may touch.
#[derive(Clone, Copy, Debug)]
struct Bounds {
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
}

/// Ceil of `a / b` for `b > 0`.
fn ceil_div(a: i64, b: i64) -> i64 {
    let q = a.div_euclid(b);
    if a.rem_euclid(b) != 0 { q + 1 } else { q }
}

/// Triangles per setup task.
const SETUP_CHUNK: usize = 4096;
/// Vertices per projection task.
const PROJECT_CHUNK: usize = 8192;

/// A vertex projected once per draw: its outcode and, when it is inside every clipping plane,
/// its snapped position and the values interpolated across triangles (1/Z, attributes / Z).
#[derive(Clone, Copy, Debug, Default)]
struct Projected {
    code: u8,
    x: i64,
    y: i64,
    q: [f64; ATTRS],
}

impl Projected {
    fn new(proj: &Projector, p: Vec3, a: [f32; 6]) -> Self {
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
struct Range {
    call: usize,
    start: usize,
    end: usize,
}

/// Everything one draw shares between its tasks.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    planes: ClipPlanes,
    proj: Projector,
    bounds: Bounds,
    bands: usize,
    rows: usize,
}

/// One setup task: its triangles, set up and binned by band in submission order.
#[derive(Debug, Default)]
struct SetupChunk {
    ranges: Vec<Range>,
    tris: Vec<SetupTri>,
    bins: Vec<Vec<u32>>,
    stats: RasterStats,
    poly: Vec<ClipVertex>,
    tmp: Vec<ClipVertex>,
}

impl SetupChunk {
    fn run(&mut self, calls: &[DrawCall<'_>], projected: &[Vec<Projected>], g: &Geometry) {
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

    fn triangle(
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

    fn push(&mut self, s: Setup, g: &Geometry) {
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

/// Triangle setup and band rasterization, reusing its buffers from draw to draw.
#[derive(Debug, Default)]
pub struct Rasterizer {
    projected: Vec<Vec<Projected>>,
    chunks: Vec<SetupChunk>,
}

impl Rasterizer {
    /// A rasterizer with empty buffers.
    pub fn new() -> Self {
        Rasterizer::default()
    }

    /// Draws `calls` into `frame` seen through `intrinsics`, tagging written pixels `layer`.
    ///
    /// Pixels are depth-tested against the frame's current content (uncovered pixels are
    /// infinitely far). With `mask` (one flag per pixel), only pixels whose flag is set are
    /// touched. Fails for invalid intrinsics or settings, a mask of the wrong length, an index
    /// out of range or a triangle list whose length is not a multiple of 3, naming the call.
    pub fn draw(
        &mut self,
        frame: &mut Frame,
        intrinsics: &Intrinsics,
        calls: &[DrawCall<'_>],
        layer: LayerId,
        mask: Option<&[bool]>,
        settings: &RasterSettings,
    ) -> Result<RasterStats> {
        intrinsics.validate()?;
        if !(settings.near.is_finite() && settings.near > 0.0) {
            return Err(IbrError::Invalid(format!(
                "near plane must be finite and positive, got {}",
                settings.near
            )));
        }
        if layer == NO_LAYER {
            return Err(IbrError::Invalid(
                "layer id NO_LAYER cannot be drawn (it marks empty pixels)".into(),
            ));
        }
        let (w, h) = (frame.width(), frame.height());
        if let Some(m) = mask
            && m.len() != frame.len()
        {
            return Err(IbrError::SizeMismatch {
                what: "raster mask (pixels)".into(),
                got_w: m.len() as u32,
                got_h: 1,
                want_w: frame.len() as u32,
                want_h: 1,
            });
        }
        for (c, call) in calls.iter().enumerate() {
            if !call.indices.len().is_multiple_of(3) {
                return Err(IbrError::Invalid(format!(
                    "draw call {c}: {} indices is not a whole number of triangles",
                    call.indices.len()
                )));
            }
            if let Some(&bad) = call
                .indices
                .iter()
                .find(|&&i| i as usize >= call.vertices.len())
            {
                return Err(IbrError::Invalid(format!(
                    "draw call {c}: index {bad} out of range ({} vertices)",
                    call.vertices.len()
                )));
            }
        }
        let bounds = match mask {
            Some(m) => match mask_bounds(m, w as usize) {
                Some(b) => b,
                None => return Ok(RasterStats::default()),
            },
            None => Bounds {
                x0: 0,
                x1: w - 1,
                y0: 0,
                y1: h - 1,
            },
        };
        let pool = crate::parallel::task_pool();
        let threads = pool.thread_num().max(1);
        let triangles: usize = calls.iter().map(|c| c.indices.len() / 3).sum();
        // Several bands per thread balance uneven triangle density; a band of at least 8 rows
        // keeps the cost of walking each band's triangle lists small.
        let bands = if threads == 1 || triangles < 64 {
            1
        } else {
            (threads * 4).min((h as usize).div_ceil(8)).max(1)
        };
        let g = Geometry {
            planes: ClipPlanes::new(intrinsics, w, h, settings.near),
            proj: Projector::new(intrinsics, w, h),
            bounds,
            bands,
            rows: (h as usize).div_ceil(bands),
        };
        self.project(pool, calls, &g);
        self.setup(pool, calls, &g);
        let mut stats = RasterStats::default();
        for c in &self.chunks {
            stats += c.stats;
        }
        stats.fragments = self.raster(pool, frame, calls, layer, mask, &g);
        Ok(stats)
    }

    /// Projects every vertex once (shared vertices are not projected per triangle).
    fn project(&mut self, pool: &TaskPool, calls: &[DrawCall<'_>], g: &Geometry) {
        self.projected.resize_with(calls.len(), Vec::new);
        let total: usize = calls.iter().map(|c| c.vertices.len()).sum();
        let project = |out: &mut [Projected], vertices: &[RasterVertex]| {
            for (o, v) in out.iter_mut().zip(vertices) {
                let code = g.planes.outcode(v.position);
                *o = if code == 0 {
                    Projected::new(&g.proj, v.position, ClipVertex::from_vertex(v).a)
                } else {
                    Projected {
                        code,
                        ..Projected::default()
                    }
                };
            }
        };
        for (out, call) in self.projected.iter_mut().zip(calls) {
            out.clear();
            out.resize(call.vertices.len(), Projected::default());
        }
        if total <= PROJECT_CHUNK || pool.thread_num() <= 1 {
            for (out, call) in self.projected.iter_mut().zip(calls) {
                project(out, call.vertices);
            }
            return;
        }
        let project = &project;
        pool.scope(|scope| {
            for (out, call) in self.projected.iter_mut().zip(calls) {
                for (o, v) in out
                    .chunks_mut(PROJECT_CHUNK)
                    .zip(call.vertices.chunks(PROJECT_CHUNK))
                {
                    scope.spawn(async move { project(o, v) });
                }
            }
        });
    }

    /// Sets up and bins the triangles, in chunks of about [`SETUP_CHUNK`] in parallel.
    fn setup(&mut self, pool: &TaskPool, calls: &[DrawCall<'_>], g: &Geometry) {
        let mut used = 0;
        let mut filled = SETUP_CHUNK;
        for (c, call) in calls.iter().enumerate() {
            let n = call.indices.len() / 3;
            let mut start = 0;
            while start < n {
                if filled == SETUP_CHUNK {
                    if self.chunks.len() == used {
                        self.chunks.push(SetupChunk::default());
                    }
                    self.chunks[used].ranges.clear();
                    used += 1;
                    filled = 0;
                }
                let end = n.min(start + SETUP_CHUNK - filled);
                self.chunks[used - 1].ranges.push(Range {
                    call: c,
                    start,
                    end,
                });
                filled += end - start;
                start = end;
            }
        }
        // Chunks beyond `used` keep their buffers but are emptied.
        for c in &mut self.chunks[used..] {
            c.ranges.clear();
            c.tris.clear();
            c.stats = RasterStats::default();
            for b in &mut c.bins {
                b.clear();
            }
        }
        let projected = &self.projected;
        if used <= 1 || pool.thread_num() <= 1 {
            for c in &mut self.chunks[..used] {
                c.run(calls, projected, g);
            }
            return;
        }
        pool.scope(|scope| {
            for c in &mut self.chunks[..used] {
                scope.spawn(async move { c.run(calls, projected, g) });
            }
        });
    }

    fn raster(
        &mut self,
        pool: &TaskPool,
        frame: &mut Frame,
        calls: &[DrawCall<'_>],
        layer: LayerId,
        mask: Option<&[bool]>,
        g: &Geometry,
    ) -> usize {
        let chunks = &self.chunks;
        if chunks.iter().all(|c| c.tris.is_empty()) {
            return 0;
        }
        let w = frame.width() as usize;
        let lut = srgb_encode_table();
        if g.bands == 1 {
            let band = Band {
                index: 0,
                y0: 0,
                width: w,
                color: &mut frame.color,
                depth: &mut frame.depth,
                layer: &mut frame.layer,
                mask,
            };
            return band.run(chunks, calls, layer, lut);
        }
        let band_len = g.rows * w;
        let counts = pool.scope(|scope| {
            for (b, ((color, depth), ids)) in frame
                .color
                .chunks_mut(band_len)
                .zip(frame.depth.chunks_mut(band_len))
                .zip(frame.layer.chunks_mut(band_len))
                .enumerate()
            {
                if chunks
                    .iter()
                    .all(|c| c.bins.get(b).is_none_or(|bin| bin.is_empty()))
                {
                    continue;
                }
                let start = b * band_len;
                // The mask has the frame's length (checked), so the band's part exists.
                let band_mask = mask.map(|m| m.get(start..start + color.len()).unwrap_or(&[]));
                let band = Band {
                    index: b,
                    y0: b * g.rows,
                    width: w,
                    color,
                    depth,
                    layer: ids,
                    mask: band_mask,
                };
                scope.spawn(async move { band.run(chunks, calls, layer, lut) });
            }
        });
        counts.into_iter().sum()
    }
}

/// The pixel bounds of the set flags of a mask, or `None` if none is set.
fn mask_bounds(mask: &[bool], w: usize) -> Option<Bounds> {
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

enum Setup {
    Ready(SetupTri),
    Degenerate,
    Empty,
}

fn setup_triangle(v: [&Projected; 3], bounds: Bounds, call: u32) -> Setup {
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

/// The rows of the frame one task writes.
struct Band<'a> {
    index: usize,
    y0: usize,
    width: usize,
    color: &'a mut [[u8; 4]],
    depth: &'a mut [f32],
    layer: &'a mut [LayerId],
    mask: Option<&'a [bool]>,
}

impl Band<'_> {
    fn run(
        self,
        chunks: &[SetupChunk],
        calls: &[DrawCall<'_>],
        layer: LayerId,
        lut: &[u8; ENCODE_SIZE],
    ) -> usize {
        let Band {
            index,
            y0,
            width,
            color,
            depth,
            layer: ids,
            mask,
        } = self;
        let rows = color.len() / width.max(1);
        let band_y1 = y0 + rows; // exclusive
        let mut written = 0;
        let in_order = chunks.iter().flat_map(|c| {
            c.bins
                .get(index)
                .into_iter()
                .flatten()
                .filter_map(|&t| c.tris.get(t as usize))
        });
        for tri in in_order {
            let Some(call) = calls.get(tri.call as usize) else {
                continue;
            };
            let threshold = call.alpha.threshold();
            let inv = tri.edges.map(|e| {
                if e.step_x != 0 {
                    1.0 / e.step_x as f64
                } else {
                    0.0
                }
            });
            let ty0 = (tri.y0 as usize).max(y0);
            let ty1 = (tri.y1 as usize + 1).min(band_y1);
            for y in ty0..ty1 {
                let (lo, hi) = span(tri, &inv, y as i64);
                if lo > hi {
                    continue;
                }
                let py = y as f32 + 0.5;
                let mut row = [0f32; ATTRS];
                for k in 0..ATTRS {
                    row[k] = tri.base[k] + tri.gy[k] * py;
                }
                let row_start = (y - y0) * width;
                for x in lo as usize..=hi as usize {
                    let i = row_start + x;
                    if let Some(m) = mask
                        && !m.get(i).copied().unwrap_or(false)
                    {
                        continue;
                    }
                    let px = x as f32 + 0.5;
                    let inv_z = row[0] + tri.gx[0] * px;
                    let z = 1.0 / inv_z;
                    if !(z > 0.0 && z.is_finite()) {
                        continue;
                    }
                    let (Some(d), Some(id)) = (depth.get(i), ids.get(i)) else {
                        continue;
                    };
                    if *id != NO_LAYER && !(z < *d) {
                        continue;
                    }
                    let mut a = [0f32; 6];
                    for k in 0..6 {
                        a[k] = (row[k + 1] + tri.gx[k + 1] * px) * z;
                    }
                    let mut c = Vec4::new(a[2], a[3], a[4], a[5]);
                    if let Some(tex) = call.texture {
                        let uv = Vec2::new(a[0], a[1]);
                        c *= if tex.mipmaps {
                            // u = U / W with U and W affine in the image: du/dx = (dU/dx - u
                            // dW/dx) / W, and the same for v and y.
                            let d = |k: usize, g: &[f32; ATTRS]| (g[k] - a[k - 1] * g[0]) * z;
                            let dx = Vec2::new(d(1, &tri.gx), d(2, &tri.gx));
                            let dy = Vec2::new(d(1, &tri.gy), d(2, &tri.gy));
                            tex.sample_lod(uv, tex.lod(dx, dy))
                        } else {
                            tex.sample(uv)
                        };
                    }
                    if let Some(th) = threshold
                        && !(c.w >= th)
                    {
                        continue;
                    }
                    if let (Some(out), Some(d), Some(id)) =
                        (color.get_mut(i), depth.get_mut(i), ids.get_mut(i))
                    {
                        *out = [encode(lut, c.x), encode(lut, c.y), encode(lut, c.z), 255];
                        *d = z;
                        *id = layer;
                        written += 1;
                    }
                }
            }
        }
        written
    }
}

/// The columns of row `y` whose centres all three edge functions put inside (`lo > hi`: none);
/// `inv` holds `1 / step_x` of each edge. Each edge's bound is estimated in floating point and
/// then corrected with the exact integer edge function, so the span is exact without integer
/// divisions (thin triangles have many rows of one or two pixels: the per-row cost matters).
#[inline]
fn span(tri: &SetupTri, inv: &[f64; 3], y: i64) -> (i64, i64) {
    let (mut lo, mut hi) = (tri.x0 as i64, tri.x1 as i64);
    for (e, &inv) in tri.edges.iter().zip(inv) {
        let f = e.e00 + e.step_y * y;
        let inside = |x: i64| f + e.step_x * x >= 0;
        // Need f + step_x * x >= 0.
        if e.step_x > 0 {
            // Truncation is within one of the bound; the loops below make it exact.
            let mut x = (-f as f64 * inv) as i64;
            while !inside(x) {
                x += 1;
            }
            while inside(x - 1) {
                x -= 1;
            }
            lo = lo.max(x);
        } else if e.step_x < 0 {
            let mut x = (-f as f64 * inv) as i64;
            while !inside(x) {
                x -= 1;
            }
            while inside(x + 1) {
                x += 1;
            }
            hi = hi.min(x);
        } else if f < 0 {
            return (lo, lo - 1);
        }
    }
    (lo, hi)
}

const ENCODE_SIZE: usize = 4096;

#[inline]
fn encode(lut: &[u8; ENCODE_SIZE], v: f32) -> u8 {
    // NaN clamps to 0 through the saturating cast.
    let i = (v.clamp(0.0, 1.0) * (ENCODE_SIZE - 1) as f32 + 0.5) as usize;
    lut[i.min(ENCODE_SIZE - 1)]
}

/// The sRGB transfer function, linear to encoded, both in `[0, 1]`.
pub fn linear_to_srgb(v: f32) -> f32 {
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// The inverse sRGB transfer function, encoded to linear, both in `[0, 1]`.
pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.040_45 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear value (a colour channel in `[0, 1]`) to sRGB8, as the rasterizer writes it.
pub fn encode_srgb8(v: f32) -> u8 {
    encode(srgb_encode_table(), v)
}

fn srgb_encode_table() -> &'static [u8; ENCODE_SIZE] {
    static TABLE: std::sync::OnceLock<[u8; ENCODE_SIZE]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = [0u8; ENCODE_SIZE];
        for (i, e) in t.iter_mut().enumerate() {
            let v = linear_to_srgb(i as f32 / (ENCODE_SIZE - 1) as f32);
            *e = (v * 255.0 + 0.5).clamp(0.0, 255.0) as u8;
        }
        t
    })
}

/// sRGB8 to linear, per channel value.
pub fn srgb_decode_table() -> &'static [f32; 256] {
    static TABLE: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = [0f32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            *e = srgb_to_linear(i as f32 / 255.0);
        }
        t
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_round_trip_is_exact_for_every_byte() {
        let dec = srgb_decode_table();
        for v in 0..=255u8 {
            assert_eq!(encode_srgb8(dec[v as usize]), v, "byte {v}");
        }
    }

    #[test]
    fn fill_rule_gives_each_direction_exactly_one_owner() {
        for (dx, dy) in [(1, 0), (0, 1), (3, -2), (-5, 7), (0, -1), (-1, 0)] {
            assert_ne!(is_top_left(dx, dy), is_top_left(-dx, -dy), "({dx}, {dy})");
        }
    }

    #[test]
    fn wrap_modes_fold_indices() {
        assert_eq!(wrap(-1, 4, Wrap::Repeat), 3);
        assert_eq!(wrap(5, 4, Wrap::Repeat), 1);
        assert_eq!(wrap(-1, 4, Wrap::ClampToEdge), 0);
        assert_eq!(wrap(9, 4, Wrap::ClampToEdge), 3);
        assert_eq!(wrap(4, 4, Wrap::MirroredRepeat), 3);
        assert_eq!(wrap(-1, 4, Wrap::MirroredRepeat), 0);
        assert_eq!(wrap(8, 4, Wrap::MirroredRepeat), 0);
    }

    #[test]
    fn ceil_div_rounds_up_for_negative_numerators() {
        assert_eq!(ceil_div(7, 2), 4);
        assert_eq!(ceil_div(-7, 2), -3);
        assert_eq!(ceil_div(-8, 2), -4);
        assert_eq!(ceil_div(0, 3), 0);
    }
}
