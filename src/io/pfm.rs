//! PFM (portable float map) reading and writing: the header, both byte orders, rows flipped
//! to top-to-bottom, the data length checked against the header before allocating.

use super::*;

/// Reads a PFM file (`Pf` or `PF`, either byte order); rows are returned top to bottom.
pub fn load_pfm(path: impl AsRef<Path>) -> Result<FloatImage> {
    load_pfm_with(path, &Limits::default())
}

/// [`load_pfm`] under `limits`.
pub fn load_pfm_with(path: impl AsRef<Path>, limits: &Limits) -> Result<FloatImage> {
    let path = path.as_ref();
    decode_pfm_with(&read_file(path, limits)?, path, limits)
}

/// Reads one whitespace-delimited ASCII header token starting at `*pos`.
fn pfm_token<'a>(bytes: &'a [u8], pos: &mut usize, path: &Path, what: &str) -> Result<&'a str> {
    while bytes.get(*pos).is_some_and(|b| b.is_ascii_whitespace()) {
        *pos += 1;
    }
    let start = *pos;
    while bytes.get(*pos).is_some_and(|b| !b.is_ascii_whitespace()) {
        *pos += 1;
        if *pos - start > 64 {
            return Err(IbrError::bad_file(
                path,
                format!("PFM header: {what} is not a number"),
            ));
        }
    }
    let token = bytes.get(start..*pos).unwrap_or_default();
    if token.is_empty() {
        return Err(IbrError::bad_file(
            path,
            format!("PFM header ends before the {what}"),
        ));
    }
    std::str::from_utf8(token)
        .map_err(|_| IbrError::bad_file(path, format!("PFM header: {what} is not ASCII")))
}

/// A PFM header: channels, size, byte order and where the data starts.
pub(super) struct PfmHeader {
    pub(super) channels: usize,
    pub(super) width: u32,
    pub(super) height: u32,
    little: bool,
    end: usize,
}

pub(super) fn pfm_header(bytes: &[u8], path: &Path) -> Result<PfmHeader> {
    let channels = match bytes.get(..2) {
        Some(b"Pf") => 1,
        Some(b"PF") => 3,
        _ => {
            return Err(IbrError::bad_file(
                path,
                "not a PFM file (it must start with \"Pf\" or \"PF\")",
            ));
        }
    };
    if !bytes.get(2).is_some_and(|b| b.is_ascii_whitespace()) {
        return Err(IbrError::bad_file(
            path,
            "not a PFM file (no whitespace after \"Pf\"/\"PF\")",
        ));
    }
    let mut pos = 2;
    let dim = |s: &str, what: &str| -> Result<u32> {
        let v: u32 = s
            .parse()
            .map_err(|_| IbrError::bad_file(path, format!("PFM header: bad {what} {s:?}")))?;
        if v == 0 || v > MAX_DIMENSION {
            return Err(IbrError::bad_file(
                path,
                format!("PFM header: {what} {v} is outside 1..={MAX_DIMENSION}"),
            ));
        }
        Ok(v)
    };
    let width = dim(pfm_token(bytes, &mut pos, path, "width")?, "width")?;
    let height = dim(pfm_token(bytes, &mut pos, path, "height")?, "height")?;
    let scale_s = pfm_token(bytes, &mut pos, path, "scale")?;
    let scale: f64 = scale_s
        .parse()
        .map_err(|_| IbrError::bad_file(path, format!("PFM header: bad scale {scale_s:?}")))?;
    if !scale.is_finite() || scale == 0.0 {
        return Err(IbrError::bad_file(
            path,
            format!("PFM header: scale {scale} gives no byte order"),
        ));
    }
    Ok(PfmHeader {
        channels,
        width,
        height,
        little: scale < 0.0,
        end: pos,
    })
}

/// Decodes PFM bytes (see [`load_pfm`]); `path` only names the source in errors.
pub fn decode_pfm(bytes: &[u8], path: impl AsRef<Path>) -> Result<FloatImage> {
    decode_pfm_with(bytes, path, &Limits::default())
}

/// [`decode_pfm`] under `limits`.
pub fn decode_pfm_with(
    bytes: &[u8],
    path: impl AsRef<Path>,
    limits: &Limits,
) -> Result<FloatImage> {
    let path = path.as_ref();
    let PfmHeader {
        channels,
        width,
        height,
        little,
        end: pos,
    } = pfm_header(bytes, path)?;
    let n = width as usize * height as usize * channels;
    let expected = n * 4;
    // One whitespace byte separates header and data; accept "\r\n" too. The data length is
    // known, so the data is the tail of the file and whatever precedes it must be that separator.
    let rest = bytes.get(pos..).unwrap_or_default();
    let sep = rest.len().checked_sub(expected);
    let data = match sep {
        Some(1) if rest[0].is_ascii_whitespace() => &rest[1..],
        Some(2) if &rest[..2] == b"\r\n" => &rest[2..],
        Some(0) | None => {
            return Err(IbrError::bad_file(
                path,
                format!(
                    "truncated PFM: the header says {width}x{height}x{channels} floats ({expected} bytes), \
                     the file has {} bytes after the header",
                    rest.len().saturating_sub(1)
                ),
            ));
        }
        Some(extra) => {
            return Err(IbrError::bad_file(
                path,
                format!(
                    "PFM has {} bytes more than its header's {width}x{height}x{channels} floats",
                    extra.saturating_sub(1)
                ),
            ));
        }
    };
    // A truncated file is reported as such first; the limits come before the allocation.
    probe_image(bytes, path, limits)?;
    let mut out = vec![0.0f32; n];
    let row_len = width as usize * channels;
    for (file_row, chunk) in data.chunks_exact(row_len * 4).enumerate() {
        // The file's first row is the image's bottom row.
        let y = height as usize - 1 - file_row;
        let dst = &mut out[y * row_len..(y + 1) * row_len];
        for (d, b) in dst.iter_mut().zip(chunk.chunks_exact(4)) {
            let b = [b[0], b[1], b[2], b[3]];
            *d = if little {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
        }
    }
    Ok(FloatImage {
        width,
        height,
        channels,
        data: out,
    })
}

/// Encodes a float image as a little-endian PFM (scale `-1`), rows bottom to top.
pub fn encode_pfm(image: &FloatImage) -> Vec<u8> {
    let magic = if image.channels == 3 { "PF" } else { "Pf" };
    let mut out = format!("{magic}\n{} {}\n-1\n", image.width, image.height).into_bytes();
    out.reserve(image.data.len() * 4);
    let row_len = image.width as usize * image.channels;
    if row_len > 0 {
        for row in image.data.chunks_exact(row_len).rev() {
            for v in row {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    out
}

/// Writes a float image as a little-endian PFM (see [`encode_pfm`]).
pub fn write_pfm(path: impl AsRef<Path>, image: &FloatImage) -> Result<()> {
    let path = path.as_ref();
    check_size(image.width, image.height)?;
    if (image.channels != 1 && image.channels != 3)
        || image.data.len() != image.width as usize * image.height as usize * image.channels
    {
        return Err(IbrError::Invalid(format!(
            "{}: a PFM holds 1 or 3 channels of width*height values; got {}x{}x{} with {} values",
            path.display(),
            image.width,
            image.height,
            image.channels,
            image.data.len()
        )));
    }
    std::fs::write(path, encode_pfm(image)).map_err(|e| IbrError::io(path, e))
}

/// Reads a single-channel PFM as a scalar map (non-finite values become invalid), multiplying
/// the values by `encoding.scale`.
pub fn load_pfm_map(path: impl AsRef<Path>, encoding: &MapEncoding) -> Result<ScalarMap> {
    let path = path.as_ref();
    pfm_to_map(load_pfm(path)?, path, encoding)
}

pub(super) fn pfm_to_map(
    img: FloatImage,
    path: &Path,
    encoding: &MapEncoding,
) -> Result<ScalarMap> {
    encoding.validate()?;
    if img.channels != 1 {
        return Err(IbrError::bad_file(
            path,
            format!(
                "a depth/disparity PFM must have one channel (\"Pf\"), this one has {}",
                img.channels
            ),
        ));
    }
    let scale = encoding.scale as f32;
    let values = img.data.into_iter().map(|v| v * scale).collect();
    ScalarMap::new(img.width, img.height, values)
}
