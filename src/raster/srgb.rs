//! sRGB encoding and decoding tables.

pub(super) const ENCODE_SIZE: usize = 4096;

#[inline]
pub(super) fn encode(lut: &[u8; ENCODE_SIZE], v: f32) -> u8 {
    // NaN clamps to 0 through the saturating cast.
    let i = (v.clamp(0.0, 1.0) * (ENCODE_SIZE - 1) as f32 + 0.5) as usize;
    lut[i.min(ENCODE_SIZE - 1)]
}

/// The sRGB transfer function, linear to encoded, both in `[0, 1]`.
pub(crate) fn linear_to_srgb(v: f32) -> f32 {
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

pub(super) fn srgb_encode_table() -> &'static [u8; ENCODE_SIZE] {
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
