//! Reading and writing the images a layer is made of: colour (PNG, JPEG), depth or disparity
//! (16-bit grey PNG with a scale, or PFM), and the PNGs and PFMs the tools write back.
//!
//! Every reader takes the whole file into memory first, only from a regular file and never more
//! than [`Limits::file_bytes`] (a missing or unreadable file is [`IbrError::Io`], a FIFO or a
//! device [`IbrError::BadFile`]; see [`crate::limits::read_regular_file`]), and then decodes it
//! with checks that run before any large allocation, so arbitrary bytes give
//! [`IbrError::BadFile`] or [`IbrError::Limit`] naming the file, never a panic or a
//! multi-gigabyte buffer: the header's size is checked ([`probe_image`]) against
//! [`MAX_DIMENSION`] per side, [`Limits::image_pixels`] and [`Limits::image_bytes`] (counted at
//! the bit depth the decoder produces, palette and 1-bit PNGs expanded), a PFM's data length must
//! match its header exactly, and a PNG whose header claims more pixels than its compressed size
//! could possibly hold is refused. The functions without a [`Limits`] argument use
//! [`Limits::default`].
//!
//! # Middlebury conventions
//!
//! The Middlebury stereo datasets (and the bundled `assets/motorcycle`) store disparity as PFM:
//! - header `Pf` (one channel; `PF` is three channels), then `width height`, then a scale whose
//!   *sign* gives the byte order (negative: little endian, positive: big endian); its magnitude is
//!   not a multiplier and is ignored here;
//! - 32-bit floats, rows stored **bottom to top** (the first row in the file is the bottom row of
//!   the image); [`decode_pfm`] returns rows top to bottom like every other image in the crate;
//! - invalid pixels (no ground truth, occluded in the other view) are `+inf`; any non-finite
//!   value is treated as invalid here;
//! - the disparity `d` of left pixel `(x, y)` says it matches right pixel `(x - d, y)`; the two
//!   cameras are rectified, the right one displaced by the baseline `b` along the left camera's x
//!   axis, with principal points differing by `doffs = cx_right - cx_left`. The depth (left
//!   camera Z) is then `Z = f * b / (d + doffs)` in the units of `b`
//!   ([`disparity_to_depth`]).
//!
//! 16-bit PNG depth maps (Kinect, TUM, many renderers) store an integer per pixel; the metric
//! value is `raw * scale`, and one raw value (0 by default) marks "no measurement".
//!
//! Scalar maps ([`ScalarMap`]) mark invalid pixels with `+inf` (any non-finite value read from a
//! file becomes `+inf`), so an invalid pixel can never be mistaken for a measurement.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageError, ImageFormat, ImageReader};

use crate::error::{IbrError, Result};
use crate::frame::{Frame, MAX_DIMENSION, NO_LAYER, check_size};
use crate::limits::{Limits, read_regular_file};

mod pfm;

pub use pfm::{
    decode_pfm, decode_pfm_with, encode_pfm, load_pfm, load_pfm_map, load_pfm_with, write_pfm,
};
use pfm::{pfm_header, pfm_to_map};

/// Zlib (and so PNG) cannot expand data by much more than this factor; a PNG header claiming a
/// larger image than `factor * file size` raw bytes cannot be genuine.
const PNG_MAX_EXPANSION: u64 = 1100;

/// An RGBA8 image, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct ColorImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Straight (not premultiplied) RGBA, row-major, `width * height` entries.
    pub pixels: Vec<[u8; 4]>,
}

impl ColorImage {
    /// An image from its pixels; fails if the size is out of range or the pixel count is wrong.
    pub fn new(width: u32, height: u32, pixels: Vec<[u8; 4]>) -> Result<Self> {
        check_size(width, height)?;
        if pixels.len() != width as usize * height as usize {
            return Err(IbrError::Invalid(format!(
                "colour image of {width}x{height} needs {} pixels, got {}",
                width as usize * height as usize,
                pixels.len()
            )));
        }
        Ok(ColorImage {
            width,
            height,
            pixels,
        })
    }

    /// The pixel at `(x, y)`, or `None` outside the image.
    pub fn get(&self, x: u32, y: u32) -> Option<[u8; 4]> {
        if x < self.width && y < self.height {
            self.pixels
                .get(y as usize * self.width as usize + x as usize)
                .copied()
        } else {
            None
        }
    }
}

/// A float image with one or three interleaved channels, rows top to bottom (what a PFM holds).
#[derive(Clone, Debug, PartialEq)]
pub struct FloatImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Channels per pixel: 1 (`Pf`) or 3 (`PF`).
    pub channels: usize,
    /// `width * height * channels` values, row-major, channels interleaved. Non-finite values
    /// are kept as read.
    pub data: Vec<f32>,
}

impl FloatImage {
    /// An image from its values; fails if the size, channel count or value count is wrong.
    pub fn new(width: u32, height: u32, channels: usize, data: Vec<f32>) -> Result<Self> {
        check_size(width, height)?;
        if channels != 1 && channels != 3 {
            return Err(IbrError::Invalid(format!(
                "a float image has 1 or 3 channels, not {channels}"
            )));
        }
        let n = width as usize * height as usize * channels;
        if data.len() != n {
            return Err(IbrError::Invalid(format!(
                "float image of {width}x{height}x{channels} needs {n} values, got {}",
                data.len()
            )));
        }
        Ok(FloatImage {
            width,
            height,
            channels,
            data,
        })
    }

    /// The channels of pixel `(x, y)`, or `None` outside the image.
    pub fn pixel(&self, x: u32, y: u32) -> Option<&[f32]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * self.channels;
        self.data.get(i..i + self.channels)
    }
}

/// One value per pixel (depth or disparity), rows top to bottom; `+inf` marks invalid pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct ScalarMap {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major values; every non-finite value means "invalid".
    pub values: Vec<f32>,
}

impl ScalarMap {
    /// A map from its values (non-finite values become `+inf`); fails if the size or the value
    /// count is wrong.
    pub fn new(width: u32, height: u32, mut values: Vec<f32>) -> Result<Self> {
        check_size(width, height)?;
        if values.len() != width as usize * height as usize {
            return Err(IbrError::Invalid(format!(
                "scalar map of {width}x{height} needs {} values, got {}",
                width as usize * height as usize,
                values.len()
            )));
        }
        for v in &mut values {
            if !v.is_finite() {
                *v = f32::INFINITY;
            }
        }
        Ok(ScalarMap {
            width,
            height,
            values,
        })
    }

    /// The valid value at `(x, y)`, or `None` where it is invalid or outside the map.
    pub fn get(&self, x: u32, y: u32) -> Option<f32> {
        if x >= self.width || y >= self.height {
            return None;
        }
        self.values
            .get(y as usize * self.width as usize + x as usize)
            .copied()
            .filter(|v| v.is_finite())
    }

    /// Number of valid (finite) values.
    pub fn valid_count(&self) -> usize {
        self.values.iter().filter(|v| v.is_finite()).count()
    }

    /// Smallest and largest valid value, or `None` if nothing is valid.
    pub fn valid_range(&self) -> Option<(f32, f32)> {
        self.values
            .iter()
            .filter(|v| v.is_finite())
            .fold(None, |acc, &v| match acc {
                None => Some((v, v)),
                Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
            })
    }

    /// The map as a one-channel float image (for [`write_pfm`]); invalid pixels are `+inf`.
    pub fn to_float_image(&self) -> FloatImage {
        FloatImage {
            width: self.width,
            height: self.height,
            channels: 1,
            data: self.values.clone(),
        }
    }
}

/// How the integers of a grey PNG become values: `raw * scale`, with `invalid` marking pixels
/// without a measurement. PFM files take `scale` too (their header's scale only gives the byte
/// order).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapEncoding {
    /// Multiplier from stored value to metric value (or to disparity pixels); finite and > 0.
    pub scale: f64,
    /// The raw PNG value that means "invalid" (`None`: every value is a measurement).
    pub invalid: Option<u16>,
}

impl Default for MapEncoding {
    fn default() -> Self {
        MapEncoding {
            scale: 1.0,
            invalid: Some(0),
        }
    }
}

impl MapEncoding {
    /// Fails unless the scale is finite and positive.
    pub fn validate(&self) -> Result<()> {
        if !self.scale.is_finite() || self.scale <= 0.0 {
            return Err(IbrError::Invalid(format!(
                "depth/disparity scale must be finite and positive, got {}",
                self.scale
            )));
        }
        Ok(())
    }
}

/// Depths (camera Z) beyond this are at infinity for the renderer, which draws them at this
/// depth: the transfer multiplies each depth in `f32` (largest finite value 3.4e38) by
/// image-plane terms of up to about 1.6e16 (16384 pixels times the widest focal-length ratio
/// the scene checks allow, 1e9 / 1e-3 pixels), so a larger depth would overflow and the sample
/// would land nowhere.
pub const MAX_DEPTH: f32 = 1e20;

/// Fails with [`IbrError::BadFile`] naming `file` (the depth or disparity map of `view`) when
/// `frame` covers some pixel and every covered pixel is at or beyond [`MAX_DEPTH`]: such a view
/// has no parallax and no position, and a layer of it would draw one flat card of colour.
pub fn check_not_at_infinity(frame: &Frame, file: &Path, view: &str) -> Result<()> {
    let mut covered = frame
        .depth
        .iter()
        .zip(&frame.layer)
        .filter(|(_, l)| **l != NO_LAYER)
        .peekable();
    if covered.peek().is_some() && covered.all(|(d, _)| *d >= MAX_DEPTH) {
        return Err(IbrError::bad_file(
            file,
            format!(
                "{view}: every usable pixel of the {}x{} map gives a depth of {MAX_DEPTH:e} or \
                 more (at infinity): the layer would have no parallax and no position",
                frame.width(),
                frame.height()
            ),
        ));
    }
    Ok(())
}

/// Depth (camera Z, in the units of `baseline`) of a rectified-stereo disparity:
/// `focal * baseline / (disparity + doffs)`, or `None` if the disparity is not finite or the
/// point would be at or beyond infinity (`disparity + doffs <= 0`).
pub fn disparity_to_depth(disparity: f64, focal: f64, baseline: f64, doffs: f64) -> Option<f64> {
    let denom = disparity + doffs;
    let z = focal * baseline / denom;
    (disparity.is_finite() && denom > 0.0 && z.is_finite() && z > 0.0).then_some(z)
}

fn read_file(path: &Path, limits: &Limits) -> Result<Vec<u8>> {
    read_regular_file(path, limits.file_bytes)
}

/// What an image's header says, once checked against the limits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageHeader {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes the decoding takes at its peak: the decoder's own buffer (at the bit depth it
    /// produces) plus the converted copy the crate keeps.
    pub decoded_bytes: u64,
}

impl ImageHeader {
    /// Width times height.
    pub fn pixels(&self) -> u64 {
        self.width as u64 * self.height as u64
    }
}

/// Bytes per pixel the `image` crate's PNG decoder produces for an IHDR colour type and bit
/// depth: bit depths below 8 and palettes are expanded to 8 bits per channel (a palette to RGBA
/// when it may carry transparency, counted so here), 16 bits stay 16.
fn png_decoded_bytes_per_pixel(color_type: u8, bit_depth: u8) -> Option<u64> {
    let channels = match color_type {
        0 => 1,
        2 => 3,
        3 => 4,
        4 => 2,
        6 => 4,
        _ => return None,
    };
    let per_channel = if bit_depth == 16 { 2 } else { 1 };
    Some(channels * per_channel)
}

/// The kept copy: RGBA8 for a colour image or one f32 for a map, whichever is larger (4 bytes),
/// and the intermediate 8-bit RGBA conversion (4 more).
const KEPT_BYTES_PER_PIXEL: u64 = 8;

/// Reads the header of PNG, JPEG or PFM bytes and checks its size against [`MAX_DIMENSION`] and
/// the image limits, without decoding the pixels.
pub fn probe_image(bytes: &[u8], path: impl AsRef<Path>, limits: &Limits) -> Result<ImageHeader> {
    let path = path.as_ref();
    let (width, height, per_pixel) = if bytes.starts_with(b"Pf") || bytes.starts_with(b"PF") {
        let h = pfm_header(bytes, path)?;
        (h.width, h.height, h.channels as u64 * 4 + 4)
    } else {
        let format = image_format(bytes, path)?;
        let (w, h) = header_dimensions(bytes, path, format)?;
        let native = match format {
            // IHDR: 8-byte signature, chunk length and type, width, height, bit depth, colour type.
            ImageFormat::Png => match (bytes.get(24), bytes.get(25)) {
                (Some(&depth), Some(&ct)) => {
                    png_decoded_bytes_per_pixel(ct, depth).ok_or_else(|| {
                        IbrError::bad_file(path, format!("PNG header: bad colour type {ct}"))
                    })?
                }
                _ => return Err(IbrError::bad_file(path, "truncated PNG header")),
            },
            // Grey, RGB or CMYK (converted to RGB): at most 4 bytes a pixel.
            _ => 4,
        };
        (w, h, native + KEPT_BYTES_PER_PIXEL)
    };
    let header = ImageHeader {
        width,
        height,
        decoded_bytes: width as u64 * height as u64 * per_pixel,
    };
    Limits::check(
        path,
        format!("the decoded image ({width}x{height} pixels)"),
        "image_pixels",
        header.pixels(),
        limits.image_pixels,
    )?;
    Limits::check(
        path,
        format!("the memory to decode the {width}x{height} image, in bytes,"),
        "image_bytes",
        header.decoded_bytes,
        limits.image_bytes,
    )?;
    Ok(header)
}

fn image_error(path: &Path, e: ImageError) -> IbrError {
    match e {
        // The bytes are already in memory, so an I/O error while decoding is a short file.
        ImageError::IoError(io) => {
            IbrError::bad_file(path, format!("truncated or corrupt image: {io}"))
        }
        ImageError::Limits(l) => IbrError::bad_file(
            path,
            format!("image too large (at most {MAX_DIMENSION} pixels per side): {l}"),
        ),
        ImageError::Unsupported(u) => IbrError::bad_file(path, format!("unsupported image: {u}")),
        other => IbrError::bad_file(path, format!("corrupt image: {other}")),
    }
}

fn image_format(bytes: &[u8], path: &Path) -> Result<ImageFormat> {
    let reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| IbrError::bad_file(path, format!("cannot detect image format: {e}")))?;
    let format = reader.format().ok_or_else(|| {
        IbrError::bad_file(path, "not a PNG or JPEG image (unrecognised signature)")
    })?;
    if format != ImageFormat::Png && format != ImageFormat::Jpeg {
        return Err(IbrError::bad_file(
            path,
            format!("unsupported image format {format:?} (use PNG or JPEG)"),
        ));
    }
    Ok(format)
}

fn decoder_limits(max_alloc: Option<u64>) -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_DIMENSION);
    limits.max_image_height = Some(MAX_DIMENSION);
    limits.max_alloc = max_alloc;
    limits
}

/// Width and height from a PNG or JPEG header, within [`MAX_DIMENSION`], and for a PNG no more
/// pixels than its compressed size could hold.
fn header_dimensions(bytes: &[u8], path: &Path, format: ImageFormat) -> Result<(u32, u32)> {
    let mut probe = ImageReader::with_format(Cursor::new(bytes), format);
    probe.limits(decoder_limits(None));
    let (w, h) = probe.into_dimensions().map_err(|e| image_error(path, e))?;
    check_size(w, h).map_err(|e| IbrError::bad_file(path, e.to_string()))?;
    // Even a 1-bit image needs w*h/8 raw bytes, and deflate cannot expand beyond ~1032:1.
    if format == ImageFormat::Png
        && (w as u64 * h as u64) / 8 > PNG_MAX_EXPANSION * bytes.len() as u64
    {
        return Err(IbrError::bad_file(
            path,
            format!(
                "PNG header claims {w}x{h} pixels, more than a {}-byte file can hold",
                bytes.len()
            ),
        ));
    }
    Ok((w, h))
}

/// Decodes PNG or JPEG bytes once their header passes [`probe_image`].
fn decode_image(bytes: &[u8], path: &Path, limits: &Limits) -> Result<DynamicImage> {
    let format = image_format(bytes, path)?;
    probe_image(bytes, path, limits)?;
    let mut reader = ImageReader::with_format(Cursor::new(bytes), format);
    reader.limits(decoder_limits(Some(limits.image_bytes)));
    // A decoder can panic on a corrupt stream (zune-jpeg 0.5, image's JPEG decoder, unwraps in
    // its AVX2 IDCT: found by the fuzz target `jpeg`, kept in tests/fuzz_regressions/jpeg/).
    // That is this file's error, not the application's; the reader is dropped with it.
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || reader.decode())) {
        Ok(decoded) => decoded.map_err(|e| image_error(path, e)),
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            Err(IbrError::bad_file(
                path,
                format!("the {format:?} decoder failed on this corrupt file (it panicked: {what})"),
            ))
        }
    }
}

/// Reads a colour PNG or JPEG (any bit depth, grey or colour, with or without alpha) as RGBA8.
pub fn load_color(path: impl AsRef<Path>) -> Result<ColorImage> {
    load_color_with(path, &Limits::default())
}

/// [`load_color`] under `limits`.
pub fn load_color_with(path: impl AsRef<Path>, limits: &Limits) -> Result<ColorImage> {
    let path = path.as_ref();
    decode_color_with(&read_file(path, limits)?, path, limits)
}

/// Decodes colour PNG or JPEG bytes as RGBA8; `path` only names the source in errors.
pub fn decode_color(bytes: &[u8], path: impl AsRef<Path>) -> Result<ColorImage> {
    decode_color_with(bytes, path, &Limits::default())
}

/// [`decode_color`] under `limits`.
pub fn decode_color_with(
    bytes: &[u8],
    path: impl AsRef<Path>,
    limits: &Limits,
) -> Result<ColorImage> {
    let path = path.as_ref();
    let img = decode_image(bytes, path, limits)?.into_rgba8();
    let (width, height) = img.dimensions();
    let pixels = img
        .into_raw()
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    ColorImage::new(width, height, pixels)
}

/// Reads a greyscale PNG (16 or 8 bits per pixel) as a scalar map: `raw * scale`, and the
/// `invalid` raw value becomes `+inf`. Colour or grey-with-alpha PNGs are refused.
pub fn load_gray_png(path: impl AsRef<Path>, encoding: &MapEncoding) -> Result<ScalarMap> {
    let path = path.as_ref();
    let limits = Limits::default();
    decode_gray_png_with(&read_file(path, &limits)?, path, encoding, &limits)
}

/// Decodes greyscale PNG bytes as a scalar map (see [`load_gray_png`]).
pub fn decode_gray_png(
    bytes: &[u8],
    path: impl AsRef<Path>,
    encoding: &MapEncoding,
) -> Result<ScalarMap> {
    decode_gray_png_with(bytes, path, encoding, &Limits::default())
}

/// [`decode_gray_png`] under `limits`.
pub fn decode_gray_png_with(
    bytes: &[u8],
    path: impl AsRef<Path>,
    encoding: &MapEncoding,
    limits: &Limits,
) -> Result<ScalarMap> {
    let path = path.as_ref();
    encoding.validate()?;
    let img = decode_image(bytes, path, limits)?;
    let (width, height) = (img.width(), img.height());
    let convert = |raw: u16| -> f32 {
        if encoding.invalid == Some(raw) {
            f32::INFINITY
        } else {
            (raw as f64 * encoding.scale) as f32
        }
    };
    let values: Vec<f32> = match img {
        DynamicImage::ImageLuma16(buf) => buf.into_raw().into_iter().map(convert).collect(),
        DynamicImage::ImageLuma8(buf) => buf
            .into_raw()
            .into_iter()
            .map(|v| convert(v as u16))
            .collect(),
        other => {
            return Err(IbrError::bad_file(
                path,
                format!(
                    "a depth/disparity PNG must have one grey channel, this one is {:?} ({} channels)",
                    other.color(),
                    other.color().channel_count()
                ),
            ));
        }
    };
    ScalarMap::new(width, height, values).map_err(|e| IbrError::bad_file(path, e.to_string()))
}

/// Reads a depth or disparity map from a PFM or a grey PNG, recognised by its first bytes (not
/// its extension).
pub fn load_scalar_map(path: impl AsRef<Path>, encoding: &MapEncoding) -> Result<ScalarMap> {
    load_scalar_map_with(path, encoding, &Limits::default())
}

/// [`load_scalar_map`] under `limits`.
pub fn load_scalar_map_with(
    path: impl AsRef<Path>,
    encoding: &MapEncoding,
    limits: &Limits,
) -> Result<ScalarMap> {
    let path = path.as_ref();
    decode_scalar_map_with(&read_file(path, limits)?, path, encoding, limits)
}

/// Decodes a PFM or grey PNG as a scalar map (see [`load_scalar_map`]).
pub fn decode_scalar_map(
    bytes: &[u8],
    path: impl AsRef<Path>,
    encoding: &MapEncoding,
) -> Result<ScalarMap> {
    decode_scalar_map_with(bytes, path, encoding, &Limits::default())
}

/// [`decode_scalar_map`] under `limits`.
pub fn decode_scalar_map_with(
    bytes: &[u8],
    path: impl AsRef<Path>,
    encoding: &MapEncoding,
    limits: &Limits,
) -> Result<ScalarMap> {
    let path = path.as_ref();
    if bytes.starts_with(b"Pf") || bytes.starts_with(b"PF") {
        pfm_to_map(decode_pfm_with(bytes, path, limits)?, path, encoding)
    } else {
        decode_gray_png_with(bytes, path, encoding, limits)
    }
}

fn save_png(path: &Path, result: image::ImageResult<()>) -> Result<()> {
    result.map_err(|e| match e {
        ImageError::IoError(io) => IbrError::io(path, io),
        other => IbrError::bad_file(path, format!("cannot write PNG: {other}")),
    })
}

/// Writes RGBA8 pixels as a PNG.
pub fn write_png_rgba(
    path: impl AsRef<Path>,
    width: u32,
    height: u32,
    pixels: &[[u8; 4]],
) -> Result<()> {
    let path = path.as_ref();
    check_size(width, height)?;
    if pixels.len() != width as usize * height as usize {
        return Err(IbrError::Invalid(format!(
            "{}: {width}x{height} PNG needs {} pixels, got {}",
            path.display(),
            width as usize * height as usize,
            pixels.len()
        )));
    }
    // The same bytes, packed, without a copy.
    write_png_rgba_bytes(path, width, height, pixels.as_flattened())
}

/// Writes packed RGBA8 bytes (`4 * width * height` of them) as a PNG.
pub fn write_png_rgba_bytes(
    path: impl AsRef<Path>,
    width: u32,
    height: u32,
    bytes: &[u8],
) -> Result<()> {
    let path = path.as_ref();
    check_size(width, height)?;
    if bytes.len() != width as usize * height as usize * 4 {
        return Err(IbrError::Invalid(format!(
            "{}: {width}x{height} RGBA PNG needs {} bytes, got {}",
            path.display(),
            width as usize * height as usize * 4,
            bytes.len()
        )));
    }
    save_png(
        path,
        image::save_buffer_with_format(
            path,
            bytes,
            width,
            height,
            image::ExtendedColorType::Rgba8,
            ImageFormat::Png,
        ),
    )
}

/// Writes 16-bit grey values as a PNG (e.g. a depth map in millimetres).
pub fn write_png_gray16(
    path: impl AsRef<Path>,
    width: u32,
    height: u32,
    values: &[u16],
) -> Result<()> {
    let path = path.as_ref();
    check_size(width, height)?;
    let buf =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(width, height, values.to_vec())
            .ok_or_else(|| {
                IbrError::Invalid(format!(
                    "{}: {width}x{height} PNG needs {} values, got {}",
                    path.display(),
                    width as usize * height as usize,
                    values.len()
                ))
            })?;
    save_png(path, buf.save_with_format(path, ImageFormat::Png))
}
