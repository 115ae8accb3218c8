//! Image quality against a ground truth: PSNR on RGB and SSIM on luma.

use crate::error::{IbrError, Result};

fn mismatch(what: &str, got: usize, want: usize) -> IbrError {
    IbrError::SizeMismatch {
        what: what.into(),
        got_w: got as u32,
        got_h: 1,
        want_w: want as u32,
        want_h: 1,
    }
}

/// Peak signal-to-noise ratio (dB) over the RGB channels of two equal-size RGBA8 images, on the
/// pixels where `mask` is true (all pixels without a mask). Alpha is ignored. Identical images
/// give infinity.
///
/// Errors: [`IbrError::SizeMismatch`] for images or mask of different lengths (reported as
/// `len x 1`); [`IbrError::Invalid`] when no pixel is selected.
pub fn psnr(a: &[[u8; 4]], b: &[[u8; 4]], mask: Option<&[bool]>) -> Result<f64> {
    if a.len() != b.len() {
        return Err(mismatch("second image (pixels)", b.len(), a.len()));
    }
    if let Some(m) = mask
        && m.len() != a.len()
    {
        return Err(mismatch("mask (pixels)", m.len(), a.len()));
    }
    let mut sum = 0u64;
    let mut count = 0u64;
    for (i, (p, q)) in a.iter().zip(b).enumerate() {
        if mask.is_some_and(|m| !m[i]) {
            continue;
        }
        for c in 0..3 {
            let d = p[c] as i64 - q[c] as i64;
            sum += (d * d) as u64;
        }
        count += 3;
    }
    if count == 0 {
        return Err(IbrError::Invalid("PSNR over an empty set of pixels".into()));
    }
    if sum == 0 {
        return Ok(f64::INFINITY);
    }
    let mse = sum as f64 / count as f64;
    Ok(10.0 * (255.0 * 255.0 / mse).log10())
}

/// Mean structural similarity (Wang et al. 2004) of the luma (BT.601) of two `width x height`
/// RGBA8 images: 11x11 Gaussian window with sigma 1.5, `K1 = 0.01`, `K2 = 0.03`, `L = 255`,
/// averaged over the window positions that lie wholly inside the image (images smaller than the
/// window use the whole image as one window).
///
/// Errors: [`IbrError::SizeMismatch`] when a buffer does not have `width * height` pixels;
/// [`IbrError::Invalid`] for a zero size.
pub fn ssim(a: &[[u8; 4]], b: &[[u8; 4]], width: u32, height: u32) -> Result<f64> {
    let (w, h) = (width as usize, height as usize);
    if w == 0 || h == 0 {
        return Err(IbrError::Invalid(format!(
            "SSIM of a {width}x{height} image"
        )));
    }
    let n = w * h;
    for (what, img) in [("first image", a), ("second image", b)] {
        if img.len() != n {
            return Err(IbrError::SizeMismatch {
                what: what.into(),
                got_w: img.len() as u32,
                got_h: 1,
                want_w: width,
                want_h: height,
            });
        }
    }
    let luma = |p: &[u8; 4]| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64;
    let x: Vec<f64> = a.iter().map(luma).collect();
    let y: Vec<f64> = b.iter().map(luma).collect();
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let ssim_of = |mx: f64, my: f64, sxx: f64, syy: f64, sxy: f64| {
        ((2.0 * mx * my + c1) * (2.0 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    };
    const R: usize = 5;
    if w < 2 * R + 1 || h < 2 * R + 1 {
        let m = n as f64;
        let mx = x.iter().sum::<f64>() / m;
        let my = y.iter().sum::<f64>() / m;
        let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
        for (p, q) in x.iter().zip(&y) {
            sxx += (p - mx) * (p - mx);
            syy += (q - my) * (q - my);
            sxy += (p - mx) * (q - my);
        }
        return Ok(ssim_of(mx, my, sxx / m, syy / m, sxy / m));
    }
    let mut g = [0.0f64; 2 * R + 1];
    for (i, v) in g.iter_mut().enumerate() {
        let d = i as f64 - R as f64;
        *v = (-d * d / (2.0 * 1.5 * 1.5)).exp();
    }
    let gs: f64 = g.iter().sum();
    g.iter_mut().for_each(|v| *v /= gs);
    // Separable Gaussian filtering of x, y, x^2, y^2, xy; horizontal pass keeps the valid
    // columns only, the vertical pass the valid rows.
    let wv = w - 2 * R;
    let hv = h - 2 * R;
    let mut horiz = vec![[0.0f64; 5]; wv * h];
    for row in 0..h {
        for c in 0..wv {
            let mut acc = [0.0f64; 5];
            for (k, gk) in g.iter().enumerate() {
                let i = row * w + c + k;
                let (p, q) = (x[i], y[i]);
                acc[0] += gk * p;
                acc[1] += gk * q;
                acc[2] += gk * p * p;
                acc[3] += gk * q * q;
                acc[4] += gk * p * q;
            }
            horiz[row * wv + c] = acc;
        }
    }
    let mut total = 0.0;
    for row in 0..hv {
        for c in 0..wv {
            let mut acc = [0.0f64; 5];
            for (k, gk) in g.iter().enumerate() {
                let v = horiz[(row + k) * wv + c];
                for (a, b) in acc.iter_mut().zip(v) {
                    *a += gk * b;
                }
            }
            let [mx, my, xx, yy, xy] = acc;
            total += ssim_of(mx, my, xx - mx * mx, yy - my * my, xy - mx * my);
        }
    }
    Ok(total / (wv * hv) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noise(n: usize, seed: u32) -> Vec<[u8; 4]> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                let v = (s >> 24) as u8;
                [v, v.wrapping_mul(3), v / 2, 255]
            })
            .collect()
    }

    #[test]
    fn psnr_of_a_known_error() {
        let a = vec![[100u8, 100, 100, 255]; 10];
        let mut b = a.clone();
        // One channel of one pixel off by 30: MSE = 900 / 30.
        b[3][1] = 130;
        let want = 10.0 * (255.0f64 * 255.0 / 30.0).log10();
        assert!((psnr(&a, &b, None).unwrap() - want).abs() < 1e-12);
        assert_eq!(psnr(&a, &a, None).unwrap(), f64::INFINITY);
        let mut mask = vec![true; 10];
        mask[3] = false;
        assert_eq!(psnr(&a, &b, Some(&mask)).unwrap(), f64::INFINITY);
        assert!(psnr(&a, &b[..9], None).is_err());
        assert!(psnr(&a, &b, Some(&mask[..2])).is_err());
        assert!(psnr(&a, &b, Some(&[false; 10])).is_err());
    }

    #[test]
    fn ssim_is_one_for_equal_images_and_drops_with_noise() {
        let (w, h) = (40, 30);
        let a = noise(w * h, 1);
        assert!((ssim(&a, &a, w as u32, h as u32).unwrap() - 1.0).abs() < 1e-12);
        let b = noise(w * h, 2);
        let s = ssim(&a, &b, w as u32, h as u32).unwrap();
        assert!(s < 0.2, "{s}");
        // A constant offset changes only the luminance term: still high.
        let c: Vec<[u8; 4]> = a
            .iter()
            .map(|p| {
                [
                    p[0].saturating_add(5),
                    p[1].saturating_add(5),
                    p[2].saturating_add(5),
                    255,
                ]
            })
            .collect();
        let sc = ssim(&a, &c, w as u32, h as u32).unwrap();
        assert!(sc > 0.9 && sc < 1.0, "{sc}");
        assert!(ssim(&a, &b[1..], w as u32, h as u32).is_err());
        assert!(ssim(&a, &b, 0, 0).is_err());
    }
}
