//! Grey images for registration: luma, the centre-aligned Gaussian pyramid, the data channel the
//! matcher compares, bilinear sampling with gradients.
//!
//! Coordinates are the crate's pixel-centre convention: the centre of pixel `(i, j)` is
//! `(i + 0.5, j + 0.5)`. A pyramid level halves the resolution so that level pixel `i` covers
//! pixels `2i` and `2i + 1` of the level below; a point at `x` on level `l + 1` is then at `2 x`
//! on level `l` exactly, with no half-pixel shift.

use crate::io::ColorImage;
pub(crate) use crate::parallel::task_pool as pool;

/// Runs `f(first_row, rows)` over `out` cut into bands of whole rows of `row_len` items, in
/// parallel on the compute pool when there is enough work.
pub(crate) fn par_rows<T: Send>(
    out: &mut [T],
    row_len: usize,
    f: impl Fn(usize, &mut [T]) + Send + Sync,
) {
    let rows = out.len() / row_len.max(1);
    let threads = pool().thread_num().max(1);
    if rows < 2 || threads == 1 || out.len() < 4096 {
        f(0, out);
        return;
    }
    let bands = (threads * 4).min(rows);
    let per = rows.div_ceil(bands);
    let f = &f;
    pool().scope(|s| {
        for (b, chunk) in out.chunks_mut(per * row_len).enumerate() {
            s.spawn(async move { f(b * per, chunk) });
        }
    });
}

/// A one-channel `f32` image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Gray {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height` values.
    pub values: Vec<f32>,
}

impl Gray {
    /// The BT.601 luma of an RGBA image (alpha ignored), in `0..=255`.
    pub fn from_color(image: &ColorImage) -> Gray {
        let values = image
            .pixels
            .iter()
            .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
            .collect();
        Gray {
            width: image.width as usize,
            height: image.height as usize,
            values,
        }
    }

    /// The value at integer `(x, y)` clamped to the image.
    #[inline(always)]
    fn at_clamped(&self, x: isize, y: isize) -> f32 {
        let x = x.clamp(0, self.width as isize - 1) as usize;
        let y = y.clamp(0, self.height as isize - 1) as usize;
        self.values[y * self.width + x]
    }

    /// The next pyramid level: binomial `[1 3 3 1] / 8` low-pass centred between pixels `2i`
    /// and `2i + 1`, both axes (borders clamped). Sizes halve (rounded down, at least 1).
    pub fn downsample(&self) -> Gray {
        let (w, h) = (self.width, self.height);
        let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
        // Horizontal pass into a nw x h buffer, then vertical.
        let mut tmp = vec![0.0f32; nw * h];
        for y in 0..h {
            for i in 0..nw {
                let x = 2 * i as isize;
                let g = |xx| self.at_clamped(xx, y as isize);
                tmp[y * nw + i] = (g(x - 1) + 3.0 * g(x) + 3.0 * g(x + 1) + g(x + 2)) * 0.125;
            }
        }
        let mut values = vec![0.0f32; nw * nh];
        for j in 0..nh {
            let y = 2 * j as isize;
            let row = |yy: isize| yy.clamp(0, h as isize - 1) as usize * nw;
            let (r0, r1, r2, r3) = (row(y - 1), row(y), row(y + 1), row(y + 2));
            for i in 0..nw {
                values[j * nw + i] =
                    (tmp[r0 + i] + 3.0 * tmp[r1 + i] + 3.0 * tmp[r2 + i] + tmp[r3 + i]) * 0.125;
            }
        }
        Gray {
            width: nw,
            height: nh,
            values,
        }
    }

    /// Separable Gaussian blur with standard deviation `sigma` pixels (borders clamped).
    pub fn blurred(&self, sigma: f32) -> Gray {
        if !(sigma > 0.0) {
            return self.clone();
        }
        let r = (3.0 * sigma).ceil() as isize;
        let taps: Vec<f32> = (-r..=r)
            .map(|k| (-(k * k) as f32 / (2.0 * sigma * sigma)).exp())
            .collect();
        let norm: f32 = taps.iter().sum();
        let taps: Vec<f32> = taps.iter().map(|t| t / norm).collect();
        let (w, h) = (self.width, self.height);
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                for (k, t) in taps.iter().enumerate() {
                    s += t * self.at_clamped(x as isize + k as isize - r, y as isize);
                }
                tmp[y * w + x] = s;
            }
        }
        let mut values = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                for (k, t) in taps.iter().enumerate() {
                    let yy = (y as isize + k as isize - r).clamp(0, h as isize - 1) as usize;
                    s += t * tmp[yy * w + x];
                }
                values[y * w + x] = s;
            }
        }
        Gray {
            width: w,
            height: h,
            values,
        }
    }
}

/// What the matcher compares at one pyramid level: the data channel (luma with its local mean
/// partly removed, which makes it tolerant of exposure and vignetting differences between the
/// photos) and its central-difference gradients.
#[derive(Clone, Debug)]
pub struct Channel {
    /// The data values.
    pub value: Gray,
    /// d value / dx.
    pub gx: Vec<f32>,
    /// d value / dy.
    pub gy: Vec<f32>,
}

/// One sample of a [`Channel`]: value and gradient.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// Interpolated value.
    pub v: f32,
    /// Interpolated x gradient.
    pub gx: f32,
    /// Interpolated y gradient.
    pub gy: f32,
}

impl Channel {
    /// The channel of a luma level: `luma - keep * blur(luma, sigma)`.
    pub fn new(luma: &Gray, sigma: f32, remove: f32) -> Channel {
        let mut value = luma.clone();
        if remove > 0.0 && sigma > 0.0 {
            let low = luma.blurred(sigma);
            for (v, l) in value.values.iter_mut().zip(&low.values) {
                *v -= remove * l;
            }
        }
        let (w, h) = (value.width, value.height);
        let mut gx = vec![0.0f32; w * h];
        let mut gy = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (xi, yi) = (x as isize, y as isize);
                let dx = if w > 1 { 0.5 } else { 0.0 };
                let dy = if h > 1 { 0.5 } else { 0.0 };
                gx[y * w + x] = dx * (value.at_clamped(xi + 1, yi) - value.at_clamped(xi - 1, yi));
                gy[y * w + x] = dy * (value.at_clamped(xi, yi + 1) - value.at_clamped(xi, yi - 1));
            }
        }
        Channel { value, gx, gy }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.value.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.value.height
    }

    /// Whether the centre-convention point `(x, y)` lies where bilinear sampling has four real
    /// neighbours (between the first and the last pixel centres).
    #[inline(always)]
    pub fn inside(&self, x: f32, y: f32) -> bool {
        x >= 0.5 && y >= 0.5 && x <= self.width() as f32 - 0.5 && y <= self.height() as f32 - 0.5
    }

    /// Bilinear sample at the centre-convention point `(x, y)`, clamped to the image.
    #[inline(always)]
    pub fn sample(&self, x: f32, y: f32) -> Sample {
        let (w, h) = (self.width(), self.height());
        let fx = (x - 0.5).clamp(0.0, (w - 1) as f32);
        let fy = (y - 0.5).clamp(0.0, (h - 1) as f32);
        let x0 = (fx as usize).min(w.saturating_sub(2));
        let y0 = (fy as usize).min(h.saturating_sub(2));
        let ax = fx - x0 as f32;
        let ay = fy - y0 as f32;
        let x1 = (x0 + 1).min(w - 1);
        let y1 = (y0 + 1).min(h - 1);
        let (i00, i10, i01, i11) = (y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1);
        let (w00, w10, w01, w11) = (
            (1.0 - ax) * (1.0 - ay),
            ax * (1.0 - ay),
            (1.0 - ax) * ay,
            ax * ay,
        );
        let v = &self.value.values;
        Sample {
            v: w00 * v[i00] + w10 * v[i10] + w01 * v[i01] + w11 * v[i11],
            gx: w00 * self.gx[i00] + w10 * self.gx[i10] + w01 * self.gx[i01] + w11 * self.gx[i11],
            gy: w00 * self.gy[i00] + w10 * self.gy[i10] + w01 * self.gy[i01] + w11 * self.gy[i11],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsampling_keeps_a_linear_ramp_centred() {
        // Value = x (centre convention) on level 0; level 1 pixel i has centre 2 (i + 0.5) on
        // level 0, so the value there must be 2 i + 1 (away from the clamped border).
        let w = 32;
        let g = Gray {
            width: w,
            height: 4,
            values: (0..4 * w).map(|i| (i % w) as f32 + 0.5).collect(),
        };
        let d = g.downsample();
        assert_eq!((d.width, d.height), (16, 2));
        for i in 1..15 {
            assert!(
                (d.values[i] - (2 * i + 1) as f32).abs() < 1e-5,
                "{i}: {}",
                d.values[i]
            );
        }
    }

    #[test]
    fn bilinear_sample_of_a_ramp_is_exact() {
        let w = 8;
        let g = Gray {
            width: w,
            height: 8,
            values: (0..64)
                .map(|i| 2.0 * ((i % w) as f32 + 0.5) + 3.0 * ((i / w) as f32 + 0.5))
                .collect(),
        };
        let c = Channel::new(&g, 0.0, 0.0);
        let s = c.sample(3.3, 4.7);
        assert!((s.v - (6.6 + 14.1)).abs() < 1e-4);
        assert!((s.gx - 2.0).abs() < 1e-5 && (s.gy - 3.0).abs() < 1e-5);
    }
}
