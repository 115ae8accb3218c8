//! Per-pixel buffers: [`Frame`] (a view being rendered) and [`ReferenceView`] (a frame tied to
//! the calibrated camera it was seen or rendered from).

use crate::camera::Camera;
use crate::error::{IbrError, Result};

/// Identifies the layer a pixel came from. Layer 0 is the background.
pub type LayerId = u16;

/// The layer id of a pixel that holds no sample.
pub const NO_LAYER: LayerId = LayerId::MAX;

/// Largest width or height the library accepts, so that `width * height` and pixel indices fit
/// comfortably in `u32` and a frame's buffers stay under a few gigabytes.
pub const MAX_DIMENSION: u32 = 16384;

/// The pixels of one view: colour, depth and layer id per pixel.
///
/// A pixel is *covered* when its layer id is not [`NO_LAYER`]; colour and depth of uncovered
/// pixels are meaningless (kept at zero). Depth is the camera-space Z of the view the frame is
/// rendered for. Colour is straight (not premultiplied) RGBA8.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    width: u32,
    height: u32,
    /// RGBA8 colour, row-major.
    pub color: Vec<[u8; 4]>,
    /// Camera-space depth, row-major.
    pub depth: Vec<f32>,
    /// Layer id per pixel, [`NO_LAYER`] where nothing was drawn.
    pub layer: Vec<LayerId>,
}

impl Frame {
    /// An empty frame (nothing covered).
    pub fn new(width: u32, height: u32) -> Result<Self> {
        check_size(width, height)?;
        let n = width as usize * height as usize;
        Ok(Frame {
            width,
            height,
            color: vec![[0; 4]; n],
            depth: vec![0.0; n],
            layer: vec![NO_LAYER; n],
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.color.len()
    }

    /// Whether the frame has no pixels (never true for a frame built by [`Frame::new`]).
    pub fn is_empty(&self) -> bool {
        self.color.is_empty()
    }

    /// Index of pixel `(x, y)` in the buffers.
    #[inline]
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    /// Whether pixel index `i` holds a sample.
    #[inline]
    pub fn is_covered(&self, i: usize) -> bool {
        self.layer[i] != NO_LAYER
    }

    /// Marks every pixel uncovered, keeping the allocations.
    pub fn clear(&mut self) {
        self.color.fill([0; 4]);
        self.depth.fill(0.0);
        self.layer.fill(NO_LAYER);
    }

    /// Changes the size, reusing the allocations where they are large enough, and clears.
    pub fn resize(&mut self, width: u32, height: u32) -> Result<()> {
        check_size(width, height)?;
        let n = width as usize * height as usize;
        self.width = width;
        self.height = height;
        self.color.resize(n, [0; 4]);
        self.depth.resize(n, 0.0);
        self.layer.resize(n, NO_LAYER);
        self.clear();
        Ok(())
    }

    /// Number of covered pixels.
    pub fn covered_count(&self) -> usize {
        self.layer.iter().filter(|&&l| l != NO_LAYER).count()
    }

    /// The colour as packed RGBA8 bytes, with uncovered pixels set to `background`.
    pub fn to_rgba8(&self, background: [u8; 4]) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.len() * 4);
        for (c, &l) in self.color.iter().zip(&self.layer) {
            out.extend_from_slice(if l == NO_LAYER { &background } else { c });
        }
        out
    }

    /// Writes the colour into `out` (RGBA8, `4 * len` bytes) in place; uncovered pixels get
    /// `background`. Fails if `out` has the wrong length.
    pub fn write_rgba8(&self, out: &mut [u8], background: [u8; 4]) -> Result<()> {
        if out.len() != self.len() * 4 {
            return Err(IbrError::Invalid(format!(
                "output buffer has {} bytes, the frame needs {}",
                out.len(),
                self.len() * 4
            )));
        }
        for ((dst, c), &l) in out.chunks_exact_mut(4).zip(&self.color).zip(&self.layer) {
            dst.copy_from_slice(if l == NO_LAYER { &background } else { c });
        }
        Ok(())
    }
}

/// Fails unless `width` and `height` are in `1..=MAX_DIMENSION`.
pub fn check_size(width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 || width > MAX_DIMENSION || height > MAX_DIMENSION {
        return Err(IbrError::Invalid(format!(
            "image size {width}x{height} is outside 1..={MAX_DIMENSION} per side"
        )));
    }
    Ok(())
}

/// A frame seen from (or rendered for) a calibrated camera: what a layer hands to the renderer,
/// and what the cached composite keeps for each of the background's two reference viewpoints.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceView {
    /// The camera the pixels were seen from.
    pub camera: Camera,
    /// The pixels; `frame.depth` is depth along this camera's Z axis.
    pub frame: Frame,
}

impl ReferenceView {
    /// Bundles a camera and its pixels, checking that the camera is valid and that covered depths
    /// are finite and positive.
    pub fn new(camera: Camera, frame: Frame) -> Result<Self> {
        camera.validate()?;
        for (i, (&d, &l)) in frame.depth.iter().zip(&frame.layer).enumerate() {
            if l != NO_LAYER && !(d.is_finite() && d > 0.0) {
                let w = frame.width() as usize;
                return Err(IbrError::NonFinite(format!(
                    "depth {d} at pixel ({}, {}) of a reference view (depths must be finite and positive)",
                    i % w,
                    i / w
                )));
            }
        }
        Ok(ReferenceView { camera, frame })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_checked() {
        assert!(Frame::new(0, 10).is_err());
        assert!(Frame::new(10, MAX_DIMENSION + 1).is_err());
        let mut f = Frame::new(4, 3).unwrap();
        assert_eq!(f.len(), 12);
        f.layer[5] = 0;
        assert_eq!(f.covered_count(), 1);
        f.resize(2, 2).unwrap();
        assert_eq!(f.covered_count(), 0);
        assert_eq!(f.len(), 4);
    }

    #[test]
    fn rgba_output_uses_background_for_holes() {
        let mut f = Frame::new(2, 1).unwrap();
        f.color[0] = [1, 2, 3, 4];
        f.layer[0] = 0;
        assert_eq!(f.to_rgba8([9, 9, 9, 255]), vec![1, 2, 3, 4, 9, 9, 9, 255]);
        let mut buf = vec![0u8; 8];
        f.write_rgba8(&mut buf, [0, 0, 0, 0]).unwrap();
        assert_eq!(&buf[..4], &[1, 2, 3, 4]);
        assert!(f.write_rgba8(&mut [0u8; 3], [0; 4]).is_err());
    }
}
