//! Removing lens distortion before registration: the epipolar geometry is that of pinhole
//! cameras, and a real lens bends straight lines by tens of pixels at the corners (the OpenCV
//! stereo sample's cameras by about 50 px), which no fundamental matrix can absorb.
//!
//! The model is Brown–Conrady as OpenCV writes it: with normalised coordinates `(x, y)` and
//! `r^2 = x^2 + y^2`, the distorted point is
//! `x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)` and
//! `y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y`.
//! OpenCV's principal points count from the centre of the first pixel; this crate's from its
//! corner, so `cx = cx_opencv + 0.5` (same for `cy`).

use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::error::{Result, ensure_finite};
use crate::io::ColorImage;

/// Radial (`k1, k2, k3`) and tangential (`p1, p2`) distortion coefficients (OpenCV's order is
/// `k1, k2, p1, p2, k3`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    /// First radial coefficient.
    pub k1: f64,
    /// Second radial coefficient.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Third radial coefficient.
    pub k3: f64,
}

impl Distortion {
    /// The distorted position of a normalised point.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }
}

/// The image a pinhole camera with calibration `k` would have taken: each output pixel centre
/// is normalised with `k`, distorted, and the input sampled there bilinearly. Pixels whose
/// source lies outside the input take the nearest border colour with alpha 0.
pub fn undistort(image: &ColorImage, k: &Intrinsics, d: &Distortion) -> Result<ColorImage> {
    k.validate()?;
    ensure_finite("distortion coefficients", &[d.k1, d.k2, d.p1, d.p2, d.k3])?;
    let (w, h) = (image.width as usize, image.height as usize);
    let km = k.matrix();
    let kinv = k.inverse_matrix();
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let n = kinv * glam::DVec3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0);
            let (dx, dy) = d.distort(n.x / n.z, n.y / n.z);
            let p = km * glam::DVec3::new(dx, dy, 1.0);
            let (sx, sy) = (p.x / p.z - 0.5, p.y / p.z - 0.5);
            let inside = sx >= -0.5 && sy >= -0.5 && sx <= w as f64 - 0.5 && sy <= h as f64 - 0.5;
            let fx = sx.clamp(0.0, (w - 1) as f64);
            let fy = sy.clamp(0.0, (h - 1) as f64);
            let (x0, y0) = (fx as usize, fy as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
            let px = |xx: usize, yy: usize| image.pixels[yy * w + xx];
            let (a, b, c, e) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
            let mut o = [0u8; 4];
            for ch in 0..4 {
                let v = (1.0 - ay) * ((1.0 - ax) * a[ch] as f64 + ax * b[ch] as f64)
                    + ay * ((1.0 - ax) * c[ch] as f64 + ax * e[ch] as f64);
                o[ch] = v.round().clamp(0.0, 255.0) as u8;
            }
            if !inside {
                o[3] = 0;
            }
            out.push(o);
        }
    }
    ColorImage::new(image.width, image.height, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec2;

    #[test]
    fn undistortion_straightens_a_distorted_line() {
        // Draw the distorted image of a vertical line x = 0.3 (normalised) and check that the
        // undistorted image has it back on one column.
        let k = Intrinsics::new(100.0, DVec2::new(64.0, 64.0));
        let d = Distortion {
            k1: -0.2,
            k2: 0.05,
            ..Default::default()
        };
        let (w, h) = (128usize, 128usize);
        let mut px = vec![[0u8, 0, 0, 255]; w * h];
        for s in 0..2000 {
            let y = -0.6 + 1.2 * s as f64 / 2000.0;
            let (dx, dy) = d.distort(0.3, y);
            let (u, v) = (100.0 * dx + 64.0, 100.0 * dy + 64.0);
            let (i, j) = (u.floor() as usize, v.floor() as usize);
            if i < w && j < h {
                px[j * w + i] = [255, 255, 255, 255];
            }
        }
        let img = ColorImage::new(w as u32, h as u32, px).unwrap();
        let u = undistort(&img, &k, &d).unwrap();
        // Column of the line: 100 * 0.3 + 64 = 94 (its pixel is 93.5..94.5 -> index 93 or 94).
        for j in 10..118 {
            let row = &u.pixels[j * w..(j + 1) * w];
            let bright: Vec<usize> = (0..w).filter(|&i| row[i][0] > 100).collect();
            assert!(!bright.is_empty(), "row {j}");
            assert!(
                bright.iter().all(|&i| (92..=95).contains(&i)),
                "row {j}: {bright:?}"
            );
        }
    }
}
