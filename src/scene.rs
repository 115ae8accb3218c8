//! The RON scene description: layers, a camera path and output settings.
//!
//! A scene file lists its layers (the first is the **background**: its reference views fix the
//! environment frame), a path for the virtual camera and, optionally, how to render. Paths in
//! the file are relative to the file itself. Everything is in the vision axes of the background's
//! first reference camera (x right, y down, z forward), in the units of the background's depth
//! (for a disparity map, the units of its baseline).
//!
//! ```ron
//! (
//!     layers: [
//!         (
//!             name: "motorcycle",
//!             source: DepthImage(
//!                 color: "motorcycle/left.png",
//!                 depth: (
//!                     path: "motorcycle/disp_left.pfm",
//!                     kind: Disparity(baseline: 0.193001, doffs: 31.086),
//!                 ),
//!                 intrinsics: (focal: 994.978, principal: (311.193, 254.877)),
//!                 // No camera: the rectified right camera of the disparity map.
//!                 second_view: (color: "motorcycle/right.png"),
//!             ),
//!         ),
//!         (
//!             // A cut-out (alpha mask) 3 m away, turned 20 degrees about its middle.
//!             name: "logo",
//!             source: CutOut((image: "cutouts/logo.png", depth: 3.0, focal: 2100.0)),
//!             pose: (translation: (0.9, -0.3, 0.0), rotation_deg: (0.0, 20.0, 0.0)),
//!             pivot: (0.0, 0.0, 3.0),
//!         ),
//!         (
//!             // A glTF model in its own units (here angstrom), 1.7 m away, scaled to metres.
//!             name: "caffeine",
//!             source: Model((path: "models/caffeine.glb")),
//!             pose: (translation: (-0.22, -0.25, 1.7), scale: 0.045),
//!         ),
//!         (
//!             // Frame 3 of a matted clip; the Bevy plugin plays it from there.
//!             name: "spinning box",
//!             source: Video((clip: "video/spinning_box/clip.ron", frame: 3, looped: true)),
//!             pose: (translation: (0.3, -0.25, 1.8), scale: 0.2),
//!         ),
//!     ],
//!     camera_path: (
//!         keyframes: [
//!             (position: (0.0, 0.0, 0.0), frames: 12),
//!             (position: (-0.08, 0.0, 0.1), rotation_deg: (0.0, 3.0, 0.0), frames: 12),
//!         ],
//!         looped: true,
//!     ),
//! )
//! ```
//!
//! `Option` fields may be written without `Some(...)` (RON's `implicit_some` is on).
//!
//! [`SceneDescription::build_environment`] turns a scene into an [`Environment`]: the
//! background must build, every other layer that fails to load or to draw is reported by name
//! and left out. `output` may choose the [`RenderMethod`] and the [`InterlayerFill`] along with
//! the renderer's settings.
//!
//! Rotations are given in degrees as `(rx, ry, rz)` and mean `R = Rz(rz) Ry(ry) Rx(rx)` about
//! the environment's axes. For a camera, positive `ry` pans to the right and positive `rx`
//! tilts up. Layer kinds are [`LayerSourceDescription`] variants; a new kind is a new variant,
//! and every layer already carries its [`LayerPose`] (identity by default).

use std::path::{Path, PathBuf};

use glam::{DMat3, DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use std::sync::Arc;

use crate::camera::{Camera, Intrinsics, Pose};
use crate::environment::{
    Environment, InterlayerFill, LayerSource, Placement, RenderMethod, ViewSettings,
};
use crate::error::{IbrError, Result, ensure_finite};
use crate::io::{MapEncoding, load_color};
use crate::layer::correspondence::{CorrespondenceFormat, CorrespondenceLayer, PairSettings};
use crate::layer::cutout::{CutOut, DepthProfile};
use crate::layer::depth::{DepthKind, DepthLayer};
use crate::layer::model::Model;
use crate::layer::splat::MeshSettings;
use crate::layer::video::{Playback, VideoClip};
use crate::render::frame::{LayerId, NO_LAYER, ReferenceView, check_size};
use crate::render::view::RenderSettings;

/// A whole scene: layers, camera path and output settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneDescription {
    /// The layers; the first is the background.
    pub layers: Vec<LayerDescription>,
    /// Where the virtual camera goes.
    pub camera_path: CameraPath,
    /// How frames are rendered (defaults when absent).
    #[serde(default)]
    pub output: Option<OutputSettings>,
    /// Directory that relative paths are resolved against (the scene file's directory).
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The file the scene came from (`<memory>` for a string), for error messages.
    #[serde(skip)]
    pub source_path: PathBuf,
}

/// One layer of the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayerDescription {
    /// A name for messages.
    pub name: String,
    /// What the layer is made of.
    pub source: LayerSourceDescription,
    /// Where the layer sits relative to the background (identity by default; the background's
    /// own pose must be the identity).
    #[serde(default)]
    pub pose: LayerPose,
    /// The point of the layer, in its own frame, that the pose's rotation and scale keep in
    /// place (default the layer origin, its first camera's centre). For a cut-out,
    /// `(0, 0, depth)` turns and scales it about its middle.
    #[serde(default)]
    pub pivot: Option<[f64; 3]>,
}

impl LayerDescription {
    /// The layer's placement: [`LayerPose::to_placement`] about [`LayerDescription::pivot`].
    pub fn placement(&self) -> Result<Placement> {
        let mut p = self.pose.to_placement()?;
        if let Some(pivot) = self.pivot {
            ensure_finite("layer pivot", &pivot)?;
            let c = DVec3::from_array(pivot);
            // X = s R (X_l - c) + c + t.
            p.translation += c - p.scale * (p.rotation * c);
        }
        Ok(p)
    }
}

/// The kinds of layer a scene can hold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum LayerSourceDescription {
    /// One image with a depth or disparity map (and optionally a second photograph).
    DepthImage {
        /// Colour image (PNG or JPEG).
        color: PathBuf,
        /// The depth or disparity map.
        depth: DepthMapDescription,
        /// Calibration of the colour image.
        intrinsics: Intrinsics,
        /// A second reference view of the same layer.
        #[serde(default)]
        second_view: Option<SecondViewDescription>,
        /// How the depth is carried into the second view.
        #[serde(default)]
        mesh: MeshSettings,
    },
    /// A reference image pair with a dense correspondence map.
    ImagePair {
        /// Image 1 (its camera is the layer origin).
        image1: PathBuf,
        /// Image 2.
        image2: PathBuf,
        /// Matches from image 1 to image 2.
        correspondence: CorrespondenceDescription,
        /// Calibration of image 1.
        intrinsics1: Intrinsics,
        /// Camera of image 2 relative to image 1's.
        camera2: CameraDescription,
        /// Correspondence settings (epipolar tolerance, mesh).
        #[serde(default)]
        settings: PairSettings,
    },
    /// A masked image with a depth profile.
    CutOut(CutOutDescription),
    /// A 3-D model (glTF 2.0), rasterized into every reference view; see [`ModelDescription`].
    Model(ModelDescription),
    /// A matted video clip, one frame of which is shown; see [`VideoLayerDescription`].
    Video(VideoLayerDescription),
}

/// A 3-D model layer: a `.gltf` or `.glb` file read by [`Model::load`].
///
/// The model keeps its own units and axes (glTF's y up turned into the vision axes, see
/// [`crate::layer::model`]): at the identity pose its origin is the background's first camera
/// centre, so a model is normally placed with `pose.translation` (in front of the camera) and
/// `pose.scale` (for instance 0.05-0.1 for a molecule in ångström in a scene in metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelDescription {
    /// The glTF file (external buffers and images are resolved next to it).
    pub path: PathBuf,
}

/// A video layer: a clip description read by [`VideoClip::load`] (see
/// [`crate::layer::video`] for its format) and how it plays.
///
/// `frame` is the layer's reference index, the frame a still render shows; the Bevy plugin's
/// `VideoPlayback` starts there and advances it with time when `playing`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VideoLayerDescription {
    /// The clip's description file (`clip.ron`).
    pub clip: PathBuf,
    /// The frame shown (default 0).
    #[serde(default)]
    pub frame: usize,
    /// Whether playback advances the frame with time (default true).
    #[serde(default = "yes")]
    pub playing: bool,
    /// Whether playback wraps at the end (default true).
    #[serde(default = "yes")]
    pub looped: bool,
    /// Speed multiplier of playback (default 1; negative plays backwards).
    #[serde(default = "one")]
    pub rate: f64,
}

impl VideoLayerDescription {
    /// A [`Playback`] of `clip` as this layer describes it, at the start of its `frame`.
    pub fn playback(&self, clip: &VideoClip) -> Playback {
        let mut p = Playback::for_clip(clip);
        p.seek_frame(self.frame);
        p.playing = self.playing;
        p.looped = self.looped;
        p.rate = self.rate;
        p
    }
}

/// A cut-out layer: one image, a mask and a depth profile (see [`CutOut`]).
///
/// The mask is the image's alpha channel, or a separate file: its alpha channel where that is
/// not opaque everywhere, else its grey level; pixels at or above `alpha_threshold` belong to
/// the cut-out. The cut-out is seen by its own camera at the layer origin with focal length
/// `focal` (default: the background's) and the principal point at the image centre: at the
/// identity pose it sits at `depth` in front of the background's first camera, over the middle
/// of its view, at its native pixel size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CutOutDescription {
    /// The image (PNG or JPEG; RGBA for an alpha mask).
    pub image: PathBuf,
    /// A separate mask file of the image's size.
    #[serde(default)]
    pub mask: Option<PathBuf>,
    /// How the depth varies over the mask (default flat).
    #[serde(default)]
    pub profile: DepthProfile,
    /// Base depth: the flat depth, the bump's rim, the mean under the background's relief.
    pub depth: f64,
    /// Relief: the bump's height, or the factor on the background's depth variation.
    #[serde(default)]
    pub depth_scale: f64,
    /// Focal length in pixels of the cut-out's camera (default: the background's).
    #[serde(default)]
    pub focal: Option<f64>,
    /// Mask level from which a pixel belongs to the cut-out (default 128).
    #[serde(default = "default_alpha_threshold")]
    pub alpha_threshold: u8,
}

/// A depth or disparity map file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthMapDescription {
    /// PFM or grey PNG (recognised by content).
    pub path: PathBuf,
    /// Depth or disparity (default depth).
    #[serde(default = "default_kind")]
    pub kind: DepthKind,
    /// Stored value to metric value (or disparity pixels) multiplier; > 0.
    #[serde(default = "one")]
    pub scale: f64,
    /// The raw PNG value meaning "no measurement" (PFMs use non-finite values).
    #[serde(default = "zero_u16")]
    pub invalid: Option<u16>,
}

/// A correspondence map file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorrespondenceDescription {
    /// The file.
    pub path: PathBuf,
    /// Its encoding (default: horizontal disparity).
    #[serde(default = "default_format")]
    pub format: CorrespondenceFormat,
    /// Multiplier of disparity values.
    #[serde(default = "one")]
    pub scale: f64,
    /// Raw PNG value meaning "no match".
    #[serde(default = "zero_u16")]
    pub invalid: Option<u16>,
}

/// The second reference view of a depth-image layer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecondViewDescription {
    /// Colour image of the second view.
    pub color: PathBuf,
    /// Its camera; absent: the rectified right camera of a disparity map.
    #[serde(default)]
    pub camera: Option<CameraDescription>,
}

/// A camera relative to a layer's first reference camera.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDescription {
    /// Its calibration (default: that of the first view).
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
    /// Camera centre, in the first camera's coordinates.
    #[serde(default)]
    pub position: [f64; 3],
    /// Orientation (camera to first camera), see the module docs.
    #[serde(default)]
    pub rotation_deg: [f64; 3],
}

/// A layer's pose relative to the background: `X_background = scale * R * X_layer +
/// translation`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[serde(default)]
pub struct LayerPose {
    /// Translation, in background units.
    pub translation: [f64; 3],
    /// Rotation, see the module docs.
    pub rotation_deg: [f64; 3],
    /// Uniform scale, > 0.
    pub scale: f64,
}

impl Default for LayerPose {
    fn default() -> Self {
        LayerPose {
            translation: [0.0; 3],
            rotation_deg: [0.0; 3],
            scale: 1.0,
        }
    }
}

impl LayerPose {
    /// The placement this pose describes; fails on non-finite numbers or a scale <= 0.
    pub fn to_placement(&self) -> Result<Placement> {
        ensure_finite(
            "layer pose",
            &[&self.translation[..], &self.rotation_deg[..]].concat(),
        )?;
        let p = Placement {
            rotation: rotation_from_degrees(self.rotation_deg),
            translation: DVec3::from_array(self.translation),
            scale: self.scale,
        };
        p.validate()?;
        Ok(p)
    }

    /// Whether this is the identity pose.
    pub fn is_identity(&self) -> bool {
        *self == LayerPose::default()
    }
}

/// The virtual camera's path: poses at keyframes, interpolated in between.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraPath {
    /// Output size in pixels (default: the background's first view).
    #[serde(default)]
    pub size: Option<[u32; 2]>,
    /// Calibration for `size` (default: the background's, scaled to the output size).
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
    /// The keyframes, at least one.
    pub keyframes: Vec<Keyframe>,
    /// How positions move between keyframes (rotations always slerp).
    #[serde(default)]
    pub interpolation: Interpolation,
    /// Whether the last keyframe leads back to the first.
    #[serde(default)]
    pub looped: bool,
}

/// A camera pose on the path, relative to the background's first reference camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Keyframe {
    /// Camera centre.
    #[serde(default)]
    pub position: [f64; 3],
    /// Orientation (camera to environment), see the module docs.
    #[serde(default)]
    pub rotation_deg: [f64; 3],
    /// Frames from this keyframe to the next (ignored for the last one of an open path).
    #[serde(default = "one_u32")]
    pub frames: u32,
}

/// Interpolation of positions between keyframes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Interpolation {
    /// Constant speed.
    #[default]
    Linear,
    /// Eased in and out at every keyframe (smoothstep).
    Smooth,
}

/// How frames are rendered.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSettings {
    /// Colour of pixels no layer covers.
    #[serde(default = "black")]
    pub background: [u8; 4],
    /// The renderer's settings.
    #[serde(default)]
    pub render: RenderSettings,
    /// Cached composite (default) or direct layer-by-layer rendering.
    #[serde(default)]
    pub method: RenderMethod,
    /// How interlayer holes are filled (default forward mapping).
    #[serde(default)]
    pub interlayer: InterlayerFill,
}

impl Default for OutputSettings {
    fn default() -> Self {
        OutputSettings {
            background: black(),
            render: RenderSettings::default(),
            method: RenderMethod::default(),
            interlayer: InterlayerFill::default(),
        }
    }
}

impl OutputSettings {
    /// The environment view settings these output settings describe.
    pub fn view_settings(&self) -> ViewSettings {
        ViewSettings {
            method: self.method,
            render: self.render,
            interlayer: self.interlayer,
            ..ViewSettings::default()
        }
    }
}

/// A layer of a scene that could not be built or drawn.
#[derive(Clone, Debug)]
pub struct LayerFailure {
    /// Its index in the scene.
    pub index: usize,
    /// Its name in the scene.
    pub name: String,
    /// Why.
    pub error: Arc<IbrError>,
}

impl std::fmt::Display for LayerFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "layer {} ({:?}): {}", self.index, self.name, self.error)
    }
}

/// An [`Environment`] built from a scene, with the layers that failed.
#[derive(Debug)]
pub struct SceneEnvironment {
    /// The environment, updated once: its composite is ready to render.
    pub environment: Environment,
    /// `layer_ids[i]`: the environment's id of scene layer `i` (`None` if it could not be
    /// loaded). A layer that loaded but failed to draw keeps its id and its error.
    pub layer_ids: Vec<Option<LayerId>>,
    /// The layers that failed to load or to draw, in scene order.
    pub failures: Vec<LayerFailure>,
}

/// A layer turned into reference views.
#[derive(Clone, Debug, PartialEq)]
pub struct BuiltLayer {
    /// Its name in the scene.
    pub name: String,
    /// Its id (its index in the scene; 0 is the background).
    pub id: LayerId,
    /// One or two reference views in the layer's own frame, covered pixels tagged `id`.
    pub views: Vec<ReferenceView>,
    /// Where the layer sits relative to the background.
    pub placement: Placement,
}

impl BuiltLayer {
    /// The views moved into the environment by the layer's placement.
    pub fn placed_views(&self) -> Result<Vec<ReferenceView>> {
        self.views
            .iter()
            .map(|v| self.placement.place_view(v))
            .collect()
    }
}

fn default_kind() -> DepthKind {
    DepthKind::Depth
}
fn default_format() -> CorrespondenceFormat {
    CorrespondenceFormat::Disparity
}
fn one() -> f64 {
    1.0
}
fn yes() -> bool {
    true
}

fn one_u32() -> u32 {
    1
}
fn zero_u16() -> Option<u16> {
    Some(0)
}
fn black() -> [u8; 4] {
    [0, 0, 0, 255]
}
fn default_alpha_threshold() -> u8 {
    128
}

/// `Rz(rz) Ry(ry) Rx(rx)` from `(rx, ry, rz)` in degrees.
pub fn rotation_from_degrees(deg: [f64; 3]) -> DMat3 {
    let [rx, ry, rz] = deg.map(f64::to_radians);
    DMat3::from_rotation_z(rz) * DMat3::from_rotation_y(ry) * DMat3::from_rotation_x(rx)
}

impl CameraDescription {
    /// The camera, with `default_intrinsics` where none are given, at its pose relative to the
    /// first camera (which is at the layer origin).
    pub fn camera(&self, default_intrinsics: Intrinsics) -> Result<Camera> {
        let k = self.intrinsics.unwrap_or(default_intrinsics);
        k.validate()?;
        ensure_finite(
            "camera position / rotation",
            &[&self.position[..], &self.rotation_deg[..]].concat(),
        )?;
        let cam = Camera::new(
            k,
            Pose::from_center(
                rotation_from_degrees(self.rotation_deg),
                DVec3::from_array(self.position),
            ),
        );
        cam.validate()?;
        Ok(cam)
    }
}

impl CameraPath {
    /// Number of frames on the path.
    pub fn frame_count(&self) -> u32 {
        let n = self.keyframes.len();
        if n == 0 {
            return 0;
        }
        let segments = if self.looped { n } else { n - 1 };
        let inner: u32 = self.keyframes[..segments]
            .iter()
            .map(|k| k.frames)
            .fold(0u32, u32::saturating_add);
        if self.looped {
            inner
        } else {
            inner.saturating_add(1)
        }
    }

    /// The virtual camera's pose (world to camera) at `frame`; frames past the end hold the
    /// last pose. An empty path gives the identity.
    pub fn pose_at(&self, frame: u32) -> Pose {
        let n = self.keyframes.len();
        let Some(last) = self.keyframes.last() else {
            return Pose::IDENTITY;
        };
        let segments = if self.looped { n } else { n - 1 };
        let mut start = 0u32;
        for k in 0..segments {
            let len = self.keyframes[k].frames.max(1);
            if frame < start.saturating_add(len) {
                let t = (frame - start) as f64 / len as f64;
                let t = match self.interpolation {
                    Interpolation::Linear => t,
                    Interpolation::Smooth => t * t * (3.0 - 2.0 * t),
                };
                return interpolate(&self.keyframes[k], &self.keyframes[(k + 1) % n], t);
            }
            start = start.saturating_add(len);
        }
        if self.looped {
            interpolate(&self.keyframes[0], &self.keyframes[0], 0.0)
        } else {
            interpolate(last, last, 0.0)
        }
    }

    /// The output size: `overridden`, else the path's size, else `background`.
    pub fn output_size(
        &self,
        background: (u32, u32),
        overridden: Option<(u32, u32)>,
    ) -> (u32, u32) {
        overridden
            .or(self.size.map(|[w, h]| (w, h)))
            .unwrap_or(background)
    }

    /// The virtual camera's intrinsics for an output of `size`: the path's intrinsics (given
    /// for the path's size, or for the background's size when the path gives none) or the
    /// background's, scaled to `size`.
    ///
    /// The scale is uniform (the smaller of the two axes' ratios) and the image is centred, so
    /// an output of another aspect ratio shows the same field of view undistorted, with the
    /// extra width or height beyond the references' view rather than a stretched picture.
    pub fn intrinsics_for(
        &self,
        size: (u32, u32),
        background: &Intrinsics,
        background_size: (u32, u32),
    ) -> Intrinsics {
        let (k, (bw, bh)) = match self.intrinsics {
            Some(k) => (k, self.size.map(|[w, h]| (w, h)).unwrap_or(background_size)),
            None => (*background, background_size),
        };
        let (sx, sy) = (size.0 as f64 / bw as f64, size.1 as f64 / bh as f64);
        let s = sx.min(sy);
        let mut scaled = k.scaled(s, s);
        scaled.principal += DVec2::new(
            (size.0 as f64 - bw as f64 * s) * 0.5,
            (size.1 as f64 - bh as f64 * s) * 0.5,
        );
        scaled
    }
}

fn interpolate(a: &Keyframe, b: &Keyframe, t: f64) -> Pose {
    let pa = DVec3::from_array(a.position);
    let pb = DVec3::from_array(b.position);
    let qa = DQuat::from_mat3(&rotation_from_degrees(a.rotation_deg));
    let qb = DQuat::from_mat3(&rotation_from_degrees(b.rotation_deg));
    let q = qa.slerp(qb, t);
    Pose::from_center(DMat3::from_quat(q), pa.lerp(pb, t))
}

impl SceneDescription {
    /// Reads and validates a scene file; parse errors carry the file, line and column.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| IbrError::io(path, e))?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::parse(&text, path, base)
    }

    /// Parses and validates scene text; `source` names it in errors and `base_dir` resolves its
    /// relative paths.
    pub fn parse(
        text: &str,
        source: impl AsRef<Path>,
        base_dir: impl Into<PathBuf>,
    ) -> Result<Self> {
        let source = source.as_ref();
        let options = ron::Options::default()
            .with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME);
        let mut scene: SceneDescription = options.from_str(text).map_err(|e| IbrError::Scene {
            path: source.to_path_buf(),
            reason: format!(
                "line {}, column {}: {}",
                e.span.start.line, e.span.start.col, e.code
            ),
        })?;
        scene.base_dir = base_dir.into();
        scene.source_path = source.to_path_buf();
        scene.validate()?;
        Ok(scene)
    }

    /// The scene as RON text.
    pub fn to_ron(&self) -> Result<String> {
        ron::ser::to_string_pretty(self, ron::ser::PrettyConfig::default())
            .map_err(|e| IbrError::Invalid(format!("cannot write the scene as RON: {e}")))
    }

    fn error(&self, reason: impl Into<String>) -> IbrError {
        IbrError::Scene {
            path: self.source_path.clone(),
            reason: reason.into(),
        }
    }

    fn layer_error(&self, i: usize, e: IbrError) -> IbrError {
        let name = self.layers.get(i).map_or("?", |l| l.name.as_str());
        self.error(format!("layer {i} ({name:?}): {e}"))
    }

    /// Checks every number and setting of the scene without reading its files.
    pub fn validate(&self) -> Result<()> {
        if self.layers.is_empty() {
            return Err(self.error("the scene has no layers (the first one is the background)"));
        }
        if self.layers.len() >= NO_LAYER as usize {
            return Err(self.error(format!(
                "too many layers ({}), at most {}",
                self.layers.len(),
                NO_LAYER - 1
            )));
        }
        for (i, layer) in self.layers.iter().enumerate() {
            self.validate_layer(i, layer)
                .map_err(|e| self.layer_error(i, e))?;
        }
        if !self.layers[0].pose.is_identity() {
            return Err(self.layer_error(
                0,
                IbrError::Invalid(
                    "the background fixes the environment frame: its pose must be the identity"
                        .into(),
                ),
            ));
        }
        self.validate_path()
            .map_err(|e| self.error(format!("camera_path: {e}")))?;
        if let Some(out) = &self.output {
            let r = &out.render;
            r.transfer()
                .validate()
                .and_then(|_| r.ewa.validate())
                .map_err(|e| self.error(format!("output: {e}")))?;
        }
        Ok(())
    }

    fn validate_layer(&self, i: usize, layer: &LayerDescription) -> Result<()> {
        layer.pose.to_placement()?;
        match &layer.source {
            LayerSourceDescription::DepthImage {
                depth,
                intrinsics,
                second_view,
                mesh,
                ..
            } => {
                intrinsics.validate()?;
                encoding(depth.scale, depth.invalid).validate()?;
                if let DepthKind::Disparity { baseline, doffs } = depth.kind {
                    ensure_finite("disparity baseline / doffs", &[baseline, doffs])?;
                    if baseline <= 0.0 {
                        return Err(IbrError::Invalid(format!(
                            "stereo baseline must be positive, got {baseline}"
                        )));
                    }
                }
                mesh.validate()?;
                if let Some(sv) = second_view {
                    match &sv.camera {
                        Some(c) => {
                            c.camera(*intrinsics)?;
                        }
                        None if matches!(depth.kind, DepthKind::Depth) => {
                            return Err(IbrError::Invalid(
                                "second_view needs a camera unless the depth map is a disparity map".into(),
                            ));
                        }
                        None => {}
                    }
                }
            }
            LayerSourceDescription::ImagePair {
                correspondence,
                intrinsics1,
                camera2,
                settings,
                ..
            } => {
                intrinsics1.validate()?;
                camera2.camera(*intrinsics1)?;
                encoding(correspondence.scale, correspondence.invalid).validate()?;
                settings.mesh.validate()?;
                ensure_finite("epipolar tolerance", &[settings.epipolar_tolerance_px])?;
                if settings.epipolar_tolerance_px < 0.0 {
                    return Err(IbrError::Invalid(
                        "epipolar tolerance must not be negative".into(),
                    ));
                }
            }
            LayerSourceDescription::CutOut(c) => {
                ensure_finite("cut-out depth / depth_scale", &[c.depth, c.depth_scale])?;
                if !(c.depth > 0.0) {
                    return Err(IbrError::Invalid(format!(
                        "cut-out depth must be positive, got {}",
                        c.depth
                    )));
                }
                if let Some(f) = c.focal {
                    ensure_finite("cut-out focal", &[f])?;
                    if !(f > 0.0) {
                        return Err(IbrError::Invalid(format!(
                            "cut-out focal length must be positive, got {f}"
                        )));
                    }
                } else if i == 0 {
                    return Err(IbrError::Invalid(
                        "a cut-out background needs its focal length".into(),
                    ));
                }
                if i == 0 && c.profile == DepthProfile::Background {
                    return Err(IbrError::Invalid(
                        "the background cannot take its depth from the background".into(),
                    ));
                }
            }
            LayerSourceDescription::Model(_) if i == 0 => {
                return Err(IbrError::Invalid(
                    "the background must be made of reference views, not a 3-D model".into(),
                ));
            }
            LayerSourceDescription::Model(_) => {}
            LayerSourceDescription::Video(v) => {
                ensure_finite("video rate", &[v.rate])?;
            }
        }
        if let Some(p) = layer.pivot {
            ensure_finite("layer pivot", &p)?;
        }
        Ok(())
    }

    fn validate_path(&self) -> Result<()> {
        let path = &self.camera_path;
        if path.keyframes.is_empty() {
            return Err(IbrError::Invalid("no keyframes".into()));
        }
        for (i, k) in path.keyframes.iter().enumerate() {
            ensure_finite(
                &format!("keyframe {i}"),
                &[&k.position[..], &k.rotation_deg[..]].concat(),
            )?;
            if k.frames == 0 {
                return Err(IbrError::Invalid(format!(
                    "keyframe {i} has frames: 0 (at least 1)"
                )));
            }
        }
        if let Some([w, h]) = path.size {
            check_size(w, h)?;
        }
        if let Some(k) = &path.intrinsics {
            k.validate()?;
        }
        Ok(())
    }

    /// Resolves a path of the scene against the scene file's directory.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() {
            path.to_path_buf()
        } else {
            self.base_dir.join(path)
        }
    }

    /// Number of frames on the camera path.
    pub fn frame_count(&self) -> u32 {
        self.camera_path.frame_count()
    }

    /// The output settings (defaults when the scene gives none).
    pub fn output_settings(&self) -> OutputSettings {
        self.output.clone().unwrap_or_default()
    }

    /// Reads layer `index`'s files and builds its reference views.
    pub fn build_layer(&self, index: usize) -> Result<BuiltLayer> {
        let layer = self
            .layers
            .get(index)
            .ok_or_else(|| self.error(format!("no layer {index}")))?;
        self.validate_layer(index, layer)
            .map_err(|e| self.layer_error(index, e))?;
        let id = index as LayerId;
        let views = match &layer.source {
            LayerSourceDescription::DepthImage {
                color,
                depth,
                intrinsics,
                second_view,
                mesh,
            } => {
                let d = DepthLayer::load(
                    self.resolve(color),
                    self.resolve(&depth.path),
                    depth.kind,
                    &encoding(depth.scale, depth.invalid),
                    *intrinsics,
                )?;
                let mut views = vec![d.reference_view(id)?];
                if let Some(sv) = second_view {
                    let color2 = load_color(self.resolve(&sv.color))?;
                    let cam2 = match &sv.camera {
                        Some(c) => c.camera(*intrinsics)?,
                        None => d.rectified_second_camera().ok_or_else(|| {
                            self.layer_error(
                                index,
                                IbrError::Invalid("second_view needs a camera".into()),
                            )
                        })?,
                    };
                    views.push(d.second_view(&color2, &cam2, id, mesh)?);
                }
                views
            }
            LayerSourceDescription::ImagePair {
                image1,
                image2,
                correspondence,
                intrinsics1,
                camera2,
                settings,
            } => {
                let pair = CorrespondenceLayer::load(
                    self.resolve(image1),
                    self.resolve(image2),
                    self.resolve(&correspondence.path),
                    correspondence.format,
                    &encoding(correspondence.scale, correspondence.invalid),
                    Camera::new(*intrinsics1, Pose::IDENTITY),
                    camera2.camera(*intrinsics1)?,
                    settings,
                )?;
                pair.reference_views(id)?.into()
            }
            LayerSourceDescription::Model(_) => {
                return Err(self.layer_error(
                    index,
                    IbrError::Invalid(
                        "a 3-D model layer has no reference views of its own: it is rasterized \
                         into the environment's (see SceneDescription::layer_source)"
                            .into(),
                    ),
                ));
            }
            LayerSourceDescription::Video(v) => {
                let clip = self.load_video(index)?;
                let mut views = clip
                    .frame(v.frame)
                    .map_err(|e| self.layer_error(index, e))?
                    .to_vec();
                for view in &mut views {
                    view.frame
                        .layer
                        .iter_mut()
                        .filter(|l| **l != NO_LAYER)
                        .for_each(|l| *l = id);
                }
                views
            }
            LayerSourceDescription::CutOut(_) => {
                let cutout = self.load_cutout(index)?;
                let background = if cutout.profile == DepthProfile::Background {
                    self.build_layer(0)?.views.into_iter().next()
                } else {
                    None
                };
                vec![cutout.reference_view(id, background.as_ref())?]
            }
        };
        Ok(BuiltLayer {
            name: layer.name.clone(),
            id,
            views,
            placement: layer.placement()?,
        })
    }

    /// The focal length of the background's first reference camera, as the scene gives it.
    pub fn background_focal(&self) -> Option<f64> {
        match &self.layers.first()?.source {
            LayerSourceDescription::DepthImage { intrinsics, .. } => Some(intrinsics.focal),
            LayerSourceDescription::ImagePair { intrinsics1, .. } => Some(intrinsics1.focal),
            LayerSourceDescription::CutOut(c) => c.focal,
            LayerSourceDescription::Model(_) | LayerSourceDescription::Video(_) => None,
        }
    }

    /// Reads a cut-out layer's image (and mask) into a [`CutOut`].
    pub fn load_cutout(&self, index: usize) -> Result<CutOut> {
        let layer = self
            .layers
            .get(index)
            .ok_or_else(|| self.error(format!("no layer {index}")))?;
        let LayerSourceDescription::CutOut(c) = &layer.source else {
            return Err(self.layer_error(index, IbrError::Invalid("not a cut-out layer".into())));
        };
        let focal = c.focal.or(self.background_focal()).ok_or_else(|| {
            self.layer_error(
                index,
                IbrError::Invalid("the cut-out needs a focal length".into()),
            )
        })?;
        let image_path = self.resolve(&c.image);
        let mut image = load_color(&image_path)?;
        if let Some(mask_path) = &c.mask {
            let mask_path = self.resolve(mask_path);
            let mask = load_color(&mask_path)?;
            if (mask.width, mask.height) != (image.width, image.height) {
                return Err(IbrError::SizeMismatch {
                    what: format!("cut-out mask {}", mask_path.display()),
                    got_w: mask.width,
                    got_h: mask.height,
                    want_w: image.width,
                    want_h: image.height,
                });
            }
            // The mask's alpha if it has one, else its grey level.
            let has_alpha = mask.pixels.iter().any(|p| p[3] != 255);
            for (px, m) in image.pixels.iter_mut().zip(&mask.pixels) {
                px[3] = if has_alpha {
                    m[3]
                } else {
                    ((54 * m[0] as u32 + 183 * m[1] as u32 + 19 * m[2] as u32) >> 8) as u8
                };
            }
        }
        let mut cutout = CutOut {
            width: image.width,
            height: image.height,
            pixels: image.pixels,
            profile: c.profile,
            depth: c.depth,
            depth_scale: c.depth_scale,
            focal,
            alpha_threshold: c.alpha_threshold,
        };
        cutout.validate().map_err(|e| {
            let what = c.mask.as_ref().unwrap_or(&c.image);
            IbrError::bad_file(self.resolve(what), e.to_string())
        })?;
        // Straight colour outside the mask is never shown; clear it so that files compare by
        // what they show.
        let threshold = cutout.alpha_threshold;
        cutout
            .pixels
            .iter_mut()
            .filter(|p| p[3] < threshold)
            .for_each(|p| *p = [0; 4]);
        Ok(cutout)
    }

    /// The environment source of layer `index`: its reference views (depth image, image pair)
    /// or its cut-out, in the layer's own frame (the environment places it).
    pub fn layer_source(&self, index: usize) -> Result<LayerSource> {
        let layer = self
            .layers
            .get(index)
            .ok_or_else(|| self.error(format!("no layer {index}")))?;
        match &layer.source {
            LayerSourceDescription::CutOut(_) => {
                self.validate_layer(index, layer)
                    .map_err(|e| self.layer_error(index, e))?;
                Ok(LayerSource::CutOut(Arc::new(self.load_cutout(index)?)))
            }
            LayerSourceDescription::Model(m) => {
                self.validate_layer(index, layer)
                    .map_err(|e| self.layer_error(index, e))?;
                let model =
                    Model::load(self.resolve(&m.path)).map_err(|e| self.layer_error(index, e))?;
                Ok(LayerSource::Model(Arc::new(model)))
            }
            LayerSourceDescription::Video(v) => {
                let clip = self.load_video(index)?;
                LayerSource::video(&clip, v.frame).map_err(|e| self.layer_error(index, e))
            }
            _ => Ok(LayerSource::views(self.build_layer(index)?.views)),
        }
    }

    /// The clip of video layer `index`, read from its description file (frames are decoded
    /// when asked for).
    pub fn load_video(&self, index: usize) -> Result<VideoClip> {
        let layer = self
            .layers
            .get(index)
            .ok_or_else(|| self.error(format!("no layer {index}")))?;
        let LayerSourceDescription::Video(v) = &layer.source else {
            return Err(self.layer_error(index, IbrError::Invalid("not a video layer".into())));
        };
        self.validate_layer(index, layer)
            .map_err(|e| self.layer_error(index, e))?;
        VideoClip::load(self.resolve(&v.clip)).map_err(|e| self.layer_error(index, e))
    }

    /// Builds the scene's [`Environment`] and draws it once. The background must build (it
    /// fixes the reference viewpoints); every other layer that cannot be loaded, or that loads
    /// but cannot be drawn (an empty mask, a pose behind the cameras), is reported by name in
    /// [`SceneEnvironment::failures`] and the rest is built.
    pub fn build_environment(&self) -> Result<SceneEnvironment> {
        let first = self
            .layers
            .first()
            .ok_or_else(|| self.error("the scene has no layers"))?;
        let background = self.layer_source(0)?;
        let mut environment =
            Environment::new(first.name.clone(), background).map_err(|e| self.layer_error(0, e))?;
        let mut layer_ids = vec![Some(0)];
        let mut failures = vec![];
        let fail = |index: usize, error: IbrError| LayerFailure {
            index,
            name: self.layers[index].name.clone(),
            error: Arc::new(error),
        };
        for (index, layer) in self.layers.iter().enumerate().skip(1) {
            let added = self.layer_source(index).and_then(|source| match source {
                LayerSource::Model(model) => {
                    environment.add_model(layer.name.clone(), model, layer.placement()?)
                }
                source => environment.add_layer(layer.name.clone(), source, layer.placement()?),
            });
            match added {
                Ok(id) => layer_ids.push(Some(id)),
                Err(e) => {
                    layer_ids.push(None);
                    failures.push(fail(index, e));
                }
            }
        }
        let report = environment.update();
        for (id, error) in report.failed {
            let Some(index) = layer_ids.iter().position(|&l| l == Some(id)) else {
                continue;
            };
            if index == 0 {
                return Err(self.error(format!("layer 0 ({:?}): {error}", first.name)));
            }
            failures.push(LayerFailure {
                index,
                name: self.layers[index].name.clone(),
                error,
            });
        }
        failures.sort_by_key(|f| f.index);
        Ok(SceneEnvironment {
            environment,
            layer_ids,
            failures,
        })
    }

    /// Builds every layer, failing on the first that cannot be built.
    pub fn build_layers(&self) -> Result<Vec<BuiltLayer>> {
        (0..self.layers.len())
            .map(|i| self.build_layer(i))
            .collect()
    }
}

fn encoding(scale: f64, invalid: Option<u16>) -> MapEncoding {
    MapEncoding { scale, invalid }
}
