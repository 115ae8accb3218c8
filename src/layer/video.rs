//! Frame-indexable matted video layers (paper: "a matted video sequence ... each video frame has
//! an associated correspondence map ... each of the still and video models also contain a
//! description of the pose, position, and intrinsic camera parameters for the camera for each
//! image"; the paper left the video layer as future work).
//!
//! A [`VideoClip`] is a list of frames, each an RGBA image (or a colour image and a separate
//! matte: the matte is the mask of "the pixels in each frame of the video that are associated to
//! the model"), the camera that saw it, and either a depth (or disparity) map or a
//! correspondence map to the previous frame. The reference index of a video layer is a frame
//! number: [`VideoClip::frame`] turns it into the layer's reference views (one for a depth frame,
//! two for a correspondence frame: the frame and its partner), decoded once and kept in a small
//! least-recently-used cache so that stepping back and forth or looping a short clip does not
//! decode again. [`Playback`] advances the index with time at the clip's frame rate, loops,
//! pauses and seeks; an environment rebuilds the layer only when the index changes.
//!
//! # The clip description (RON)
//!
//! ```ron
//! (
//!     frame_rate: 12.0,
//!     // Default calibration of every frame (a frame may give its own).
//!     intrinsics: (focal: 150.0, principal: (80.0, 60.0)),
//!     // How depth files are read (defaults: Depth, scale 1, raw PNG value 0 = no depth).
//!     depth: (kind: Depth, scale: 0.0001, invalid: Some(0)),
//!     // Layer (default): cameras are in the layer's frame and the pixels carry the motion.
//!     // Camera: each frame is shown from its own camera (the layer origin follows it).
//!     anchor: Layer,
//!     frames: [
//!         (
//!             color: "color/000.png",           // RGBA; alpha 0 = outside the layer
//!             depth: "depth/000.png",           // 16-bit grey PNG or PFM, same size
//!             camera: LookAt(eye: (0.0, -0.8, -3.0), target: (0.0, 0.0, 0.0), down: (0.0, 1.0, 0.0)),
//!         ),
//!         (
//!             color: "color/001.png",
//!             matte: "matte/001.png",           // optional grey mask, multiplies alpha
//!             correspondence: "flow/001.pfm",   // instead of depth: matches to frame 0
//!             camera: Pose(position: (0.1, 0.0, 0.0), rotation_deg: (0.0, 2.0, 0.0)),
//!         ),
//!     ],
//! )
//! ```
//!
//! Paths are relative to the description file. Cameras use the vision axes of
//! [`crate::camera`] (y down, +Z forward): `Pose` gives the camera centre and its orientation
//! (camera to layer, `Rz Ry Rx` from degrees as in scene files), `LookAt` an eye, a target and
//! the direction that is down in the image. A correspondence frame's map (see
//! [`crate::layer::correspondence`]; format and scale under `correspondence:` at the top level,
//! default `Flow`) matches its pixels to the previous frame's, or to the next frame's for frame
//! 0; the pair's two cameras must not share a centre.
//!
//! Loading checks every frame's files exist and have the clip's size (from the headers only, so
//! it stays cheap); decoding a frame checks again. Errors name the clip file and the frame.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Intrinsics, Pose};
use crate::error::{IbrError, Result};
use crate::frame::ReferenceView;
use crate::io::{
    ColorImage, MapEncoding, check_not_at_infinity, decode_color_with, decode_pfm_with,
    decode_scalar_map_with, probe_image,
};
use crate::layer::correspondence::{
    CorrespondenceFormat, CorrespondenceLayer, CorrespondenceMap, PairSettings,
};
use crate::layer::depth::{DepthKind, DepthLayer, disparity_map_to_depth};
use crate::limits::{FileScope, Limits, read_regular_text};

/// How the depth files of a clip are read.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[serde(default)]
pub struct DepthEncoding {
    /// Depth or disparity.
    pub kind: DepthKind,
    /// Stored value to metric value (or disparity pixels) multiplier; finite and > 0.
    pub scale: f64,
    /// The raw PNG value meaning "no depth" (PFMs use non-finite values).
    pub invalid: Option<u16>,
}

impl Default for DepthEncoding {
    fn default() -> Self {
        DepthEncoding {
            kind: DepthKind::Depth,
            scale: 1.0,
            invalid: Some(0),
        }
    }
}

/// How the correspondence files of a clip are read.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[serde(default)]
pub struct CorrespondenceEncoding {
    /// Flow (three-channel PFM) or horizontal disparity.
    pub format: CorrespondenceFormat,
    /// Multiplier of disparity values.
    pub scale: f64,
    /// Raw PNG value meaning "no match".
    pub invalid: Option<u16>,
}

impl Default for CorrespondenceEncoding {
    fn default() -> Self {
        CorrespondenceEncoding {
            format: CorrespondenceFormat::Flow,
            scale: 1.0,
            invalid: Some(0),
        }
    }
}

/// Which frame the layer's own frame is tied to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum FrameAnchor {
    /// The cameras are given in the layer's frame: a static camera filming a moving object has
    /// the same camera in every frame and the object moves in the environment; a camera moving
    /// around a static object leaves the object in place.
    #[default]
    Layer,
    /// Each frame is re-expressed so that its own camera is at the layer origin: the layer shows
    /// what that camera saw, whatever the camera did (the video replays as filmed).
    Camera,
}

/// The camera of one frame (vision axes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum FrameCamera {
    /// Camera centre and orientation (camera to layer, `Rz(z) Ry(y) Rx(x)` from degrees).
    Pose {
        /// Camera centre.
        #[serde(default)]
        position: [f64; 3],
        /// Orientation in degrees.
        #[serde(default)]
        rotation_deg: [f64; 3],
    },
    /// A camera at `eye` looking at `target`, with `down` pointing down in the image.
    LookAt {
        /// Camera centre.
        eye: [f64; 3],
        /// A point on the optical axis.
        target: [f64; 3],
        /// The layer direction that appears downward.
        down: [f64; 3],
    },
}

impl Default for FrameCamera {
    fn default() -> Self {
        FrameCamera::Pose {
            position: [0.0; 3],
            rotation_deg: [0.0; 3],
        }
    }
}

impl FrameCamera {
    /// The world-to-camera pose.
    pub fn pose(&self) -> Result<Pose> {
        let pose = match *self {
            FrameCamera::Pose {
                position,
                rotation_deg,
            } => {
                let [rx, ry, rz] = rotation_deg.map(f64::to_radians);
                let r = DMat3::from_rotation_z(rz)
                    * DMat3::from_rotation_y(ry)
                    * DMat3::from_rotation_x(rx);
                Pose::from_center(r, DVec3::from_array(position))
            }
            FrameCamera::LookAt { eye, target, down } => Pose::look_at(
                DVec3::from_array(eye),
                DVec3::from_array(target),
                DVec3::from_array(down),
            )?,
        };
        pose.validate()?;
        Ok(pose)
    }
}

/// One frame of a clip description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameDescription {
    /// Colour image (PNG or JPEG; RGBA, alpha 0 outside the layer).
    pub color: PathBuf,
    /// Optional grey matte (PNG or JPEG; 0 outside the layer), multiplied into the alpha.
    #[serde(default)]
    pub matte: Option<PathBuf>,
    /// Depth or disparity map (see [`VideoDescription::depth`]).
    #[serde(default)]
    pub depth: Option<PathBuf>,
    /// Correspondence map to the previous frame (to the next for frame 0), instead of depth.
    #[serde(default)]
    pub correspondence: Option<PathBuf>,
    /// Calibration (default: the clip's).
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
    /// The camera.
    #[serde(default)]
    pub camera: FrameCamera,
}

/// A clip description, as read from its RON file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoDescription {
    /// Frames per second; finite and > 0.
    pub frame_rate: f64,
    /// Default calibration of the frames.
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
    /// How depth files are read.
    #[serde(default)]
    pub depth: DepthEncoding,
    /// How correspondence files are read.
    #[serde(default)]
    pub correspondence: CorrespondenceEncoding,
    /// Settings of correspondence frames (epipolar tolerance, mesh).
    #[serde(default)]
    pub pair: PairSettings,
    /// Which frame the layer follows.
    #[serde(default)]
    pub anchor: FrameAnchor,
    /// The frames, in order.
    pub frames: Vec<FrameDescription>,
}

impl VideoDescription {
    /// Parses a description (RON; `Option` fields may be written without `Some(...)`);
    /// `source` names it in errors.
    pub fn parse(text: &str, source: &Path) -> Result<VideoDescription> {
        ron::Options::default()
            .with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME)
            .from_str(text)
            .map_err(|e| IbrError::Scene {
                path: source.to_path_buf(),
                reason: format!("not a video clip description: {e}"),
            })
    }
}

/// Decoded frames kept by a clip, least recently used first.
#[derive(Debug)]
struct FrameCache {
    capacity: usize,
    entries: VecDeque<(usize, Arc<[ReferenceView]>)>,
    decodes: u64,
}

/// A matted video clip: frames with cameras and depth (or correspondence), decoded on demand.
#[derive(Debug)]
pub struct VideoClip {
    source: PathBuf,
    description: VideoDescription,
    cameras: Vec<Camera>,
    size: (u32, u32),
    limits: Limits,
    /// The clip's folder: every frame file is read through it, checked again once open.
    files: FileScope,
    cache: Mutex<FrameCache>,
}

/// Frames a clip keeps decoded by default.
pub const DEFAULT_CACHE_FRAMES: usize = 8;

impl VideoClip {
    /// Reads a clip description (RON) and checks its frames.
    pub fn load(path: impl AsRef<Path>) -> Result<VideoClip> {
        Self::load_with(path, &Limits::default())
    }

    /// [`VideoClip::load`] under `limits`: the description's size and frame count, each frame's
    /// image sizes, and where its files may be ([`Limits::files`], relative to the clip's
    /// folder). The clip decodes its frames under the same limits.
    pub fn load_with(path: impl AsRef<Path>, limits: &Limits) -> Result<VideoClip> {
        let path = path.as_ref();
        let text = read_regular_text(path, limits.file_bytes)?;
        let description = VideoDescription::parse(&text, path)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        VideoClip::new_with(description, &base, path, limits)
    }

    /// [`VideoClip::load_with`] of the clip `file` as `files` (the folder of the file that
    /// names it, a scene) writes it: the description is read through `files`, checked again once
    /// open, and its frames in the clip's own folder under `limits`.
    pub fn load_in(files: &FileScope, file: &Path, limits: &Limits) -> Result<VideoClip> {
        let (text, path) = files.read_text(file)?;
        let description = VideoDescription::parse(&text, &path)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        VideoClip::new_with(description, &base, &path, limits)
    }

    /// A clip from a description whose paths are relative to `base_dir`; `source` names it in
    /// errors. Checks that every frame has a camera and one kind of depth, and that its files
    /// exist and have the size of frame 0.
    pub fn new(description: VideoDescription, base_dir: &Path, source: &Path) -> Result<VideoClip> {
        Self::new_with(description, base_dir, source, &Limits::default())
    }

    /// [`VideoClip::new`] under `limits` (see [`VideoClip::load_with`]).
    pub fn new_with(
        description: VideoDescription,
        base_dir: &Path,
        source: &Path,
        limits: &Limits,
    ) -> Result<VideoClip> {
        let err = |reason: String| IbrError::Scene {
            path: source.to_path_buf(),
            reason,
        };
        Limits::check(
            source,
            "the number of frames of the clip",
            "clip_frames",
            description.frames.len() as u64,
            limits.clip_frames,
        )?;
        if !(description.frame_rate.is_finite() && description.frame_rate > 0.0) {
            return Err(err(format!(
                "frame rate must be finite and positive, got {}",
                description.frame_rate
            )));
        }
        if description.frames.is_empty() {
            return Err(err("the clip has no frames".into()));
        }
        MapEncoding {
            scale: description.depth.scale,
            invalid: description.depth.invalid,
        }
        .validate()
        .map_err(|e| err(format!("depth encoding: {e}")))?;
        let files = FileScope::new(source, base_dir, limits);
        let mut cameras = Vec::with_capacity(description.frames.len());
        let mut size = None;
        for (i, f) in description.frames.iter().enumerate() {
            let k = f.intrinsics.or(description.intrinsics).ok_or_else(|| {
                err(format!(
                    "frame {i}: no intrinsics (give them for the clip or the frame)"
                ))
            })?;
            k.validate().map_err(|e| err(format!("frame {i}: {e}")))?;
            let pose = f
                .camera
                .pose()
                .map_err(|e| err(format!("frame {i}: camera: {e}")))?;
            cameras.push(Camera::new(k, pose));
            match (&f.depth, &f.correspondence) {
                (Some(_), None) | (None, Some(_)) => {}
                (None, None) => {
                    return Err(err(format!(
                        "frame {i}: needs a depth map or a correspondence map"
                    )));
                }
                (Some(_), Some(_)) => {
                    return Err(err(format!(
                        "frame {i}: give a depth map or a correspondence map, not both"
                    )));
                }
            }
            if f.correspondence.is_some() && description.frames.len() < 2 {
                return Err(err(format!(
                    "frame {i}: a correspondence frame needs a second frame to pair with"
                )));
            }
            let frame_files = [
                Some(("colour image", &f.color)),
                f.matte.as_ref().map(|m| ("matte", m)),
                f.depth.as_ref().map(|d| ("depth map", d)),
                f.correspondence.as_ref().map(|c| ("correspondence map", c)),
            ];
            for (what, rel) in frame_files.into_iter().flatten() {
                let (bytes, path) = files
                    .read(rel)
                    .map_err(|e| err(format!("frame {i}: {what}: {e}")))?;
                let got = header_size(&bytes, &path, limits)
                    .map_err(|e| err(format!("frame {i}: {what} {}: {e}", path.display())))?;
                let want = *size.get_or_insert(got);
                if got != want {
                    return Err(IbrError::SizeMismatch {
                        what: format!("{}: frame {i} {what} {}", source.display(), path.display()),
                        got_w: got.0,
                        got_h: got.1,
                        want_w: want.0,
                        want_h: want.1,
                    });
                }
            }
        }
        let size = size.ok_or_else(|| err("the clip has no frames".into()))?;
        Ok(VideoClip {
            source: source.to_path_buf(),
            description,
            cameras,
            size,
            limits: limits.clone(),
            files,
            cache: Mutex::new(FrameCache {
                capacity: DEFAULT_CACHE_FRAMES,
                entries: VecDeque::new(),
                decodes: 0,
            }),
        })
    }

    /// The description file.
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// The description.
    pub fn description(&self) -> &VideoDescription {
        &self.description
    }

    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.description.frames.len()
    }

    /// Frames per second.
    pub fn frame_rate(&self) -> f64 {
        self.description.frame_rate
    }

    /// Length of the clip in seconds (frame count / frame rate).
    pub fn duration(&self) -> f64 {
        self.frame_count() as f64 / self.frame_rate()
    }

    /// Width and height of every frame.
    pub fn size(&self) -> (u32, u32) {
        self.size
    }

    /// The camera of frame `index` as the description gives it (before any anchoring).
    pub fn camera(&self, index: usize) -> Result<Camera> {
        self.cameras
            .get(index)
            .copied()
            .ok_or_else(|| self.out_of_range(index))
    }

    /// How many frames the cache keeps (at least 1).
    pub fn set_cache_capacity(&self, frames: usize) {
        let mut c = self.lock();
        c.capacity = frames.max(1);
        while c.entries.len() > c.capacity {
            c.entries.pop_front();
        }
    }

    /// How many frames have been decoded so far (cache misses).
    pub fn decode_count(&self) -> u64 {
        self.lock().decodes
    }

    /// The reference views of frame `index` (layer id 0 on covered pixels; an environment
    /// re-tags them), from the cache or decoded.
    pub fn frame(&self, index: usize) -> Result<Arc<[ReferenceView]>> {
        if index >= self.frame_count() {
            return Err(self.out_of_range(index));
        }
        {
            let mut c = self.lock();
            if let Some(pos) = c.entries.iter().position(|(i, _)| *i == index)
                && let Some(entry) = c.entries.remove(pos)
            {
                let views = entry.1.clone();
                c.entries.push_back(entry);
                return Ok(views);
            }
        }
        // Decoded without holding the lock: other frames stay available meanwhile.
        let views: Arc<[ReferenceView]> = self.decode_frame(index)?.into();
        let mut c = self.lock();
        c.decodes += 1;
        if !c.entries.iter().any(|(i, _)| *i == index) {
            c.entries.push_back((index, views.clone()));
            while c.entries.len() > c.capacity {
                c.entries.pop_front();
            }
        }
        Ok(views)
    }

    /// Decodes frame `index` without the cache.
    pub fn decode_frame(&self, index: usize) -> Result<Vec<ReferenceView>> {
        let f = self
            .description
            .frames
            .get(index)
            .ok_or_else(|| self.out_of_range(index))?;
        let frame_err = |e: IbrError| self.frame_error(index, e);
        let color = self.frame_image(index).map_err(frame_err)?;
        let camera = self.cameras[index];
        let mut views = if let Some(rel) = &f.depth {
            let (bytes, path) = self.files.read(rel).map_err(frame_err)?;
            let d = &self.description.depth;
            let encoding = MapEncoding {
                scale: d.scale,
                invalid: d.invalid,
            };
            let map = decode_scalar_map_with(&bytes, &path, &encoding, &self.limits)
                .map_err(frame_err)?;
            if map.valid_count() == 0 {
                // Otherwise reported later as a frame "behind the cameras", naming no file.
                return Err(frame_err(IbrError::bad_file(
                    &path,
                    "no pixel of the depth map has a valid value (all NaN, infinite or invalid)",
                )));
            }
            self.check_size(index, "depth map", &path, (map.width, map.height))?;
            let depth = match d.kind {
                DepthKind::Depth => map,
                DepthKind::Disparity { baseline, doffs } => {
                    disparity_map_to_depth(&map, &camera.intrinsics, baseline, doffs)
                        .map_err(frame_err)?
                }
            };
            let layer = DepthLayer::new(color, depth, camera).map_err(frame_err)?;
            let view = layer.reference_view(0).map_err(frame_err)?;
            check_not_at_infinity(&view.frame, &path, "the frame's view").map_err(frame_err)?;
            vec![view]
        } else if let Some(rel) = &f.correspondence {
            let (bytes, path) = self.files.read(rel).map_err(frame_err)?;
            let partner = if index == 0 { 1 } else { index - 1 };
            let image2 = self
                .frame_image(partner)
                .map_err(|e| self.frame_error(partner, e))?;
            let c = &self.description.correspondence;
            let encoding = MapEncoding {
                scale: c.scale,
                invalid: c.invalid,
            };
            let map = match c.format {
                CorrespondenceFormat::Disparity => CorrespondenceMap::from_disparity(
                    &decode_scalar_map_with(&bytes, &path, &encoding, &self.limits)
                        .map_err(frame_err)?,
                ),
                CorrespondenceFormat::Flow => CorrespondenceMap::from_flow(
                    &decode_pfm_with(&bytes, &path, &self.limits).map_err(frame_err)?,
                    &path,
                )
                .map_err(frame_err)?,
            };
            self.check_size(index, "correspondence map", &path, (map.width, map.height))?;
            let pair = CorrespondenceLayer::new(
                color,
                image2,
                &map,
                camera,
                self.cameras[partner],
                &self.description.pair,
            )
            .map_err(frame_err)?;
            pair.reference_views(0).map_err(frame_err)?.into()
        } else {
            return Err(self.frame_error(
                index,
                IbrError::Invalid("no depth or correspondence map".into()),
            ));
        };
        if self.description.anchor == FrameAnchor::Camera {
            let to_origin = camera.pose.inverse();
            for v in &mut views {
                v.camera.pose = v.camera.pose.compose(&to_origin);
            }
        }
        Ok(views)
    }

    /// Colour of a frame with its matte applied, size-checked.
    fn frame_image(&self, index: usize) -> Result<ColorImage> {
        let f = &self.description.frames[index];
        let (bytes, path) = self.files.read(&f.color)?;
        let mut color = decode_color_with(&bytes, &path, &self.limits)?;
        self.check_size(index, "colour image", &path, (color.width, color.height))?;
        if let Some(rel) = &f.matte {
            let (bytes, mpath) = self.files.read(rel)?;
            let matte = decode_color_with(&bytes, &mpath, &self.limits)?;
            self.check_size(index, "matte", &mpath, (matte.width, matte.height))?;
            for (c, m) in color.pixels.iter_mut().zip(&matte.pixels) {
                // Grey mattes have r = g = b; the red channel is the mask.
                c[3] = ((c[3] as u16 * m[0] as u16 + 127) / 255) as u8;
            }
        }
        Ok(color)
    }

    fn check_size(&self, index: usize, what: &str, path: &Path, got: (u32, u32)) -> Result<()> {
        if got != self.size {
            return Err(IbrError::SizeMismatch {
                what: format!(
                    "{}: frame {index} {what} {}",
                    self.source.display(),
                    path.display()
                ),
                got_w: got.0,
                got_h: got.1,
                want_w: self.size.0,
                want_h: self.size.1,
            });
        }
        Ok(())
    }

    fn frame_error(&self, index: usize, e: IbrError) -> IbrError {
        match e {
            // Already names the frame.
            e @ IbrError::SizeMismatch { .. } => e,
            e => IbrError::Scene {
                path: self.source.clone(),
                reason: format!("frame {index}: {e}"),
            },
        }
    }

    fn out_of_range(&self, index: usize) -> IbrError {
        IbrError::IndexOutOfRange {
            what: format!("{}: frame", self.source.display()),
            index,
            len: self.frame_count(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, FrameCache> {
        // A panic while holding the lock cannot leave the cache inconsistent (entries are
        // pushed whole), so a poisoned lock is still usable.
        self.cache.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Width and height from an image or PFM header, without decoding the pixels, checked against
/// the image limits.
fn header_size(bytes: &[u8], path: &Path, limits: &Limits) -> Result<(u32, u32)> {
    let header = probe_image(bytes, path, limits)?;
    Ok((header.width, header.height))
}

/// Plays a clip: the time, and from it the frame index (the layer's reference index).
///
/// The fields are public so that a Bevy component can be edited directly; the methods tolerate
/// any values (a non-finite time reads as 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Playback {
    /// Whether [`Playback::advance`] moves the time.
    pub playing: bool,
    /// Whether the time wraps at the ends (otherwise playback stops there).
    pub looped: bool,
    /// Speed multiplier (1: real time; negative plays backwards).
    pub rate: f64,
    /// Position in seconds, in `[0, duration]`.
    pub time: f64,
    /// Frames per second of the clip.
    pub frame_rate: f64,
    /// Number of frames of the clip.
    pub frame_count: usize,
}

impl Playback {
    /// Playing, looped, at real time, from the start.
    pub fn new(frame_rate: f64, frame_count: usize) -> Result<Self> {
        if !(frame_rate.is_finite() && frame_rate > 0.0) || frame_count == 0 {
            return Err(IbrError::Invalid(format!(
                "playback needs a positive frame rate and at least one frame (got {frame_rate} fps, {frame_count} frames)"
            )));
        }
        Ok(Playback {
            playing: true,
            looped: true,
            rate: 1.0,
            time: 0.0,
            frame_rate,
            frame_count,
        })
    }

    /// Playback of a clip.
    pub fn for_clip(clip: &VideoClip) -> Self {
        Playback {
            playing: true,
            looped: true,
            rate: 1.0,
            time: 0.0,
            frame_rate: clip.frame_rate(),
            frame_count: clip.frame_count(),
        }
    }

    /// Length in seconds.
    pub fn duration(&self) -> f64 {
        if self.frame_rate > 0.0 {
            self.frame_count as f64 / self.frame_rate
        } else {
            0.0
        }
    }

    /// The frame shown at the current time: `floor(time * frame_rate)`, within the clip.
    pub fn index(&self) -> usize {
        let f = self.time * self.frame_rate;
        if !f.is_finite() || f <= 0.0 {
            return 0;
        }
        // The epsilon keeps `seek_frame(i)` on frame i when `i / rate * rate` rounds below i.
        ((f + 1e-9).floor() as usize).min(self.frame_count.saturating_sub(1))
    }

    /// Moves the time by `dt * rate` seconds if playing; returns whether the frame changed.
    /// Without looping, reaching either end stops playback there.
    pub fn advance(&mut self, dt: f64) -> bool {
        if !self.playing || !dt.is_finite() || !self.rate.is_finite() {
            return false;
        }
        let before = self.index();
        let t = self.time + dt * self.rate;
        let d = self.duration();
        if self.looped && d > 0.0 {
            self.time = t.rem_euclid(d);
        } else if t >= d {
            self.time = d;
            self.playing = false;
        } else if t <= 0.0 {
            self.time = 0.0;
            if dt * self.rate < 0.0 {
                self.playing = false;
            }
        } else {
            self.time = t;
        }
        self.index() != before
    }

    /// Jumps to `time` seconds (wrapped when looped, clamped otherwise); returns whether the
    /// frame changed.
    pub fn seek(&mut self, time: f64) -> bool {
        let before = self.index();
        let d = self.duration();
        self.time = if !time.is_finite() {
            0.0
        } else if self.looped && d > 0.0 {
            time.rem_euclid(d)
        } else {
            time.clamp(0.0, d)
        };
        self.index() != before
    }

    /// Jumps to the start of frame `index` (clamped to the last frame); returns whether the
    /// frame changed.
    pub fn seek_frame(&mut self, index: usize) -> bool {
        let i = index.min(self.frame_count.saturating_sub(1));
        let before = self.index();
        if self.frame_rate > 0.0 {
            self.time = i as f64 / self.frame_rate;
        }
        self.index() != before
    }

    /// Starts (or resumes) playing.
    pub fn play(&mut self) {
        self.playing = true;
    }

    /// Stops the time where it is.
    pub fn pause(&mut self) {
        self.playing = false;
    }
}
