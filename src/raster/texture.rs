//! Textures: mip levels, wrap modes and filtered lookups.

use glam::{Vec2, Vec4};

use crate::error::{IbrError, Result};

use super::*;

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
    pub(super) levels: Vec<Level>,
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
pub(super) struct Level {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) texels: Vec<Vec4>,
}

impl Level {
    /// The next smaller level: each texel averages the (up to) 2x2 texels it covers.
    pub(super) fn half(&self) -> Level {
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

    pub(super) fn level_texel(&self, level: usize, x: i32, y: i32) -> Vec4 {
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
    pub(crate) fn sample_lod(&self, uv: Vec2, lod: f32) -> Vec4 {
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

    pub(super) fn sample_level(&self, level: usize, uv: Vec2, filter: Filter) -> Vec4 {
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
    pub(crate) fn lod(&self, dx: Vec2, dy: Vec2) -> f32 {
        let size = Vec2::new(self.width() as f32, self.height() as f32);
        let (a, b) = ((dx * size).length_squared(), (dy * size).length_squared());
        0.5 * a.max(b).max(1e-12).log2()
    }
}

pub(super) fn wrap(i: i32, n: i32, mode: Wrap) -> i32 {
    match mode {
        Wrap::Repeat => i.rem_euclid(n),
        Wrap::ClampToEdge => i.clamp(0, n - 1),
        Wrap::MirroredRepeat => {
            let m = i.rem_euclid(2 * n);
            if m >= n { 2 * n - 1 - m } else { m }
        }
    }
}
