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

use bevy_tasks::TaskPool;
use glam::{Vec2, Vec3, Vec4};

use crate::camera::Intrinsics;
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER};

mod band;
mod clip;
mod setup;
mod srgb;
mod texture;

use band::*;
use clip::*;
use setup::*;
pub use srgb::*;
pub use texture::*;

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
