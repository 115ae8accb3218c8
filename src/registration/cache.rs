//! The registration of two image files, kept next to them.
//!
//! The key is a 64-bit FNV-1a hash of a format tag, the bytes of both images and the settings
//! (as RON), so changing a pixel or a parameter gives a new entry. An entry is one file,
//! `<dir of image 1>/.ibr-cache/<stem1>-<stem2>-<key>.ibrreg`: a magic line, the length of the
//! RON metadata (the geometry, sizes, timings and the key itself), the metadata, then both flow
//! fields as little-endian `f32` (per pixel `dx, dy, confidence, consistency, valid`). It is
//! written to a temporary name and renamed, so a crash never leaves half an entry; an entry that
//! does not read back exactly (truncated, another version, another key) is ignored and
//! recomputed.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::flow::{FlowField, LevelTiming};
use super::pair::PairGeometry;
use super::{
    FlowRegistration, PairRegistration, Progress, RegistrationSettings, Stage, correspondence_map,
    register_pair_with_progress,
};
use crate::error::{IbrError, Result};
use crate::io::{ColorImage, decode_color_with};
use crate::limits::{FileScope, Limits, read_regular_file};

const MAGIC: &[u8] = b"bevy_layered_ibr registration 1\n";
/// Name of the cache folder created beside image 1.
pub const CACHE_DIR: &str = ".ibr-cache";

/// What [`register_files`] did with the cache.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CacheStatus {
    /// The result was read from this entry.
    Loaded(PathBuf),
    /// The result was computed and written to this entry.
    Written(PathBuf),
    /// The result was computed but could not be written (the reason); nothing else failed.
    NotWritten(String),
}

#[derive(Serialize, Deserialize)]
struct Meta {
    key: u64,
    width: usize,
    height: usize,
    geometry: PairGeometry,
    timings: Vec<LevelTiming>,
    seconds: f64,
}

/// 64-bit FNV-1a.
struct Fnv(u64);

impl Fnv {
    fn new() -> Fnv {
        Fnv(0xcbf2_9ce4_8422_2325)
    }

    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= *b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

/// The cache key of two images' bytes and the settings.
pub(crate) fn cache_key(
    bytes1: &[u8],
    bytes2: &[u8],
    settings: &RegistrationSettings,
) -> Result<u64> {
    let text = ron::to_string(settings)
        .map_err(|e| IbrError::Invalid(format!("registration settings: {e}")))?;
    let mut h = Fnv::new();
    h.write(MAGIC);
    for part in [bytes1, bytes2, text.as_bytes()] {
        h.write(&(part.len() as u64).to_le_bytes());
        h.write(part);
    }
    Ok(h.0)
}

/// Where the entry of this pair and key lives.
pub(crate) fn cache_path(path1: &Path, path2: &Path, key: u64) -> PathBuf {
    let stem = |p: &Path| {
        p.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "image".into())
    };
    let dir = path1.parent().unwrap_or(Path::new("."));
    dir.join(CACHE_DIR)
        .join(format!("{}-{}-{key:016x}.ibrreg", stem(path1), stem(path2)))
}

fn push_field(out: &mut Vec<u8>, f: &FlowField) {
    for i in 0..f.flow.len() {
        for v in [
            f.flow[i][0],
            f.flow[i][1],
            f.confidence[i],
            f.consistency[i],
            if f.valid[i] { 1.0 } else { 0.0 },
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

fn read_field(bytes: &[u8], w: usize, h: usize) -> Option<FlowField> {
    if bytes.len() != w * h * 20 {
        return None;
    }
    let mut f = FlowField {
        width: w,
        height: h,
        flow: Vec::with_capacity(w * h),
        confidence: Vec::with_capacity(w * h),
        consistency: Vec::with_capacity(w * h),
        valid: Vec::with_capacity(w * h),
    };
    for c in bytes.chunks_exact(20) {
        let v = |k: usize| f32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]]);
        f.flow.push([v(0), v(1)]);
        f.confidence.push(v(2));
        f.consistency.push(v(3));
        f.valid.push(v(4) > 0.5);
    }
    Some(f)
}

/// The bytes of an entry.
pub(crate) fn encode(reg: &PairRegistration, key: u64) -> Result<Vec<u8>> {
    let f = &reg.flow.forward;
    let meta = Meta {
        key,
        width: f.width,
        height: f.height,
        geometry: reg.geometry.clone(),
        timings: reg.flow.timings.clone(),
        seconds: reg.seconds,
    };
    let text = ron::to_string(&meta)
        .map_err(|e| IbrError::Invalid(format!("cannot encode the registration: {e}")))?;
    let mut out = Vec::with_capacity(MAGIC.len() + 8 + text.len() + 40 * f.flow.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    push_field(&mut out, &reg.flow.forward);
    push_field(&mut out, &reg.flow.backward);
    Ok(out)
}

/// Reads an entry's bytes back; `None` unless they are a complete entry of this key.
pub(crate) fn decode(bytes: &[u8], key: u64) -> Option<PairRegistration> {
    let rest = bytes.strip_prefix(MAGIC)?;
    let len = u64::from_le_bytes(rest.get(..8)?.try_into().ok()?) as usize;
    let text = std::str::from_utf8(rest.get(8..8usize.checked_add(len)?)?).ok()?;
    let meta: Meta = ron::from_str(text).ok()?;
    if meta.key != key {
        return None;
    }
    let (w, h) = (meta.width, meta.height);
    let n = w.checked_mul(h)?.checked_mul(20)?;
    let data = rest.get(8 + len..)?;
    if data.len() != 2 * n {
        return None;
    }
    let forward = read_field(&data[..n], w, h)?;
    let backward = read_field(&data[n..], w, h)?;
    let correspondence = correspondence_map(&forward).ok()?;
    Some(PairRegistration {
        flow: FlowRegistration {
            forward,
            backward,
            timings: meta.timings,
        },
        geometry: meta.geometry,
        correspondence,
        seconds: meta.seconds,
    })
}

/// Writes an entry atomically (temporary file, then rename).
fn write_entry(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

/// Reads two image files and registers them ([`register_pair`](super::register_pair)), or loads the result of an
/// earlier run with the same image bytes and settings from the cache beside image 1. Returns
/// both images, the registration and what happened with the cache.
///
/// Errors are those of reading the images ([`IbrError::Io`], [`IbrError::BadFile`]) and of
/// [`register_pair`](super::register_pair); a cache that cannot be read or written is not an error.
pub fn register_files(
    path1: impl AsRef<Path>,
    path2: impl AsRef<Path>,
    settings: &RegistrationSettings,
) -> Result<(ColorImage, ColorImage, PairRegistration, CacheStatus)> {
    register_files_with_progress(path1, path2, settings, &|_| ())
}

/// [`register_files`] reporting progress like [`register_pair_with_progress`] (a cache hit
/// reports [`Stage::Done`] at once).
pub fn register_files_with_progress(
    path1: impl AsRef<Path>,
    path2: impl AsRef<Path>,
    settings: &RegistrationSettings,
    progress: &dyn Fn(Progress),
) -> Result<(ColorImage, ColorImage, PairRegistration, CacheStatus)> {
    register_files_with_limits(path1, path2, settings, &Limits::default(), progress)
}

/// [`register_files_with_progress`] reading the images and the cache entry under `limits`
/// (regular files only, at most [`Limits::file_bytes`], decoded within the image limits).
pub fn register_files_with_limits(
    path1: impl AsRef<Path>,
    path2: impl AsRef<Path>,
    settings: &RegistrationSettings,
    limits: &Limits,
    progress: &dyn Fn(Progress),
) -> Result<(ColorImage, ColorImage, PairRegistration, CacheStatus)> {
    register_files_scoped(
        path1.as_ref(),
        path2.as_ref(),
        settings,
        limits,
        None,
        progress,
    )
}

/// [`register_files_with_limits`] reading the images and the cache entry through `files` when
/// given (paths it resolved: each file is checked again once open, see [`FileScope`]).
pub(crate) fn register_files_scoped(
    p1: &Path,
    p2: &Path,
    settings: &RegistrationSettings,
    limits: &Limits,
    files: Option<&FileScope>,
    progress: &dyn Fn(Progress),
) -> Result<(ColorImage, ColorImage, PairRegistration, CacheStatus)> {
    settings.validate()?;
    let read = |p: &Path| match files {
        Some(scope) => scope.read_resolved(p),
        None => read_regular_file(p, limits.file_bytes),
    };
    let (b1, b2) = (read(p1)?, read(p2)?);
    let img1 = decode_color_with(&b1, p1, limits)?;
    let img2 = decode_color_with(&b2, p2, limits)?;
    let key = cache_key(&b1, &b2, settings)?;
    let entry = cache_path(p1, p2, key);
    if let Ok(bytes) = read(&entry)
        && let Some(reg) = decode(&bytes, key)
        && (reg.flow.forward.width, reg.flow.forward.height)
            == (img1.width as usize, img1.height as usize)
    {
        progress(Progress {
            stage: Stage::Done,
            fraction: 1.0,
        });
        return Ok((img1, img2, reg, CacheStatus::Loaded(entry)));
    }
    let reg =
        register_pair_with_progress(&img1, &img2, settings, progress).map_err(|e| match e {
            IbrError::SizeMismatch {
                got_w,
                got_h,
                want_w,
                want_h,
                ..
            } => IbrError::SizeMismatch {
                what: format!("{} (registered with {})", p2.display(), p1.display()),
                got_w,
                got_h,
                want_w,
                want_h,
            },
            IbrError::Degenerate(m) => {
                IbrError::Degenerate(format!("{} and {}: {m}", p1.display(), p2.display()))
            }
            other => other,
        })?;
    let status = match encode(&reg, key) {
        Ok(bytes) => match write_entry(&entry, &bytes) {
            Ok(()) => CacheStatus::Written(entry),
            Err(e) => CacheStatus::NotWritten(format!("{}: {e}", entry.display())),
        },
        Err(e) => CacheStatus::NotWritten(e.to_string()),
    };
    Ok((img1, img2, reg, status))
}
