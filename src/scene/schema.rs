//! The scene file's schema: what a layer, a camera and the output settings are written as.

use std::path::PathBuf;

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Intrinsics, Pose};
use crate::error::{Result, ensure_finite};
use crate::layer::correspondence::{CorrespondenceFormat, PairSettings};
use crate::layer::cutout::DepthProfile;
use crate::layer::depth::DepthKind;
use crate::layer::splat::MeshSettings;
use crate::layer::video::{Playback, VideoClip};
use crate::limits::Limits;
use crate::placement::Placement;
use crate::registration::RegistrationSettings;
use crate::view::RenderSettings;
use crate::view::{InterlayerFill, RenderMethod, ViewSettings};

use super::*;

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
    /// The limits its files are read under and where they may be ([`Limits::files`]). Not part
    /// of the file, so a scene cannot raise its own: the application sets them
    /// ([`SceneDescription::load_with`], [`SceneDescription::parse_with`]).
    #[serde(skip)]
    pub limits: Limits,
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
        /// The layer's further reference views, views 2, 3, ... (view 1 is `color`, `depth` and
        /// `intrinsics`): each a colour image, its camera (relative to view 1; required, except
        /// for a lone second view of a disparity map, which defaults to the rectified right
        /// camera) and optionally its own depth or disparity map. `second_view` is the shorthand
        /// for a list of one; a layer gives one or the other. No two views may share a camera
        /// centre. The renderer uses the views nearest to each virtual view
        /// ([`RenderSettings::references`](crate::view::RenderSettings)).
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        views: Vec<SecondViewDescription>,
        /// How the depth is carried into the second view, and whether pixels with colour but no
        /// depth get one by the stereo occlusion rule ([`MeshSettings::occlusion_fill`], on by
        /// default).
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
    /// Two photographs with no ground truth, registered into an image pair layer by
    /// [`crate::registration`] (dense registration, `F`, focal length, pose); see
    /// [`PhotographsDescription`].
    Photographs(Box<PhotographsDescription>),
    /// A masked image with a depth profile.
    CutOut(CutOutDescription),
    /// A 3-D model (glTF 2.0), rasterized into every reference view; see [`ModelDescription`].
    Model(ModelDescription),
    /// A matted video clip, one frame of which is shown; see [`VideoLayerDescription`].
    Video(VideoLayerDescription),
}

/// A layer made of two photographs of a static scene and nothing else: the registration
/// pipeline ([`register_files_with_progress`](crate::registration::register_files_with_progress)) finds the dense matches, the fundamental matrix,
/// the focal length (where the pair determines it) and the relative pose, and the layer is the
/// image pair with that correspondence, like [`LayerSourceDescription::ImagePair`].
///
/// The result is cached in a `.ibr-cache` folder beside `image1`, keyed by the bytes of both
/// images and the settings, so a second build starts at once. Building the layer reports the
/// registration's accuracy ([`RegistrationReport`], in [`SceneEnvironment::registrations`]).
///
/// A reconstruction from two photographs is known only up to scale: the registration puts
/// camera 2 at unit distance. `baseline` is that distance in scene units (for the Motorcycle
/// pair 0.193001 m), so depths come out metric. The focal length is recovered unless it is
/// given: `focal` (square pixels, principal points at the image centres) or `intrinsics1`
/// (and `intrinsics2`, default the same) for a calibrated pair. A rectified or near-parallel
/// pair does not determine the focal length; without a hint the registration then assumes a
/// field of view and says so ([`FocalEstimate::NotRecoverable`](crate::registration::FocalEstimate::NotRecoverable)).
///
/// ```ron
/// source: Photographs((
///     image1: "motorcycle/left.png",
///     image2: "motorcycle/right.png",
///     baseline: 0.193001,
///     intrinsics1: (focal: 994.978, principal: (311.193, 254.877)),
///     intrinsics2: (focal: 994.978, principal: (342.279, 254.877)),
/// )),
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhotographsDescription {
    /// Photograph 1 (PNG or JPEG); its camera is the layer origin.
    pub image1: PathBuf,
    /// Photograph 2, of the same size.
    pub image2: PathBuf,
    /// Distance between the two camera centres in scene units (default 1: the reconstruction's
    /// own unit); > 0.
    #[serde(default = "one")]
    pub baseline: f64,
    /// Known focal length of both cameras in pixels (square pixels, no skew, principal points
    /// at the image centres). Not with `intrinsics1`.
    #[serde(default)]
    pub focal: Option<f64>,
    /// Known calibration of photograph 1.
    #[serde(default)]
    pub intrinsics1: Option<Intrinsics>,
    /// Known calibration of photograph 2 (default: `intrinsics1`); only with `intrinsics1`.
    #[serde(default)]
    pub intrinsics2: Option<Intrinsics>,
    /// The registration's parameters (defaults when absent).
    #[serde(default)]
    pub registration: RegistrationSettings,
    /// How the matches become the layer's depth (epipolar tolerance, mesh).
    #[serde(default)]
    pub settings: PairSettings,
    /// The folder the photographs and their registration cache are read in, each file checked
    /// again once open ([`FileScope`](crate::limits::FileScope)): set to the scene's by
    /// [`SceneDescription::local_photographs`]; `None` (the default, and in scene files) reads
    /// the paths as they are.
    #[serde(skip)]
    pub files: Option<crate::limits::FileScope>,
}

/// A 3-D model layer: a `.gltf` or `.glb` file read by [`Model::load`](crate::layer::model::Model::load).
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

/// A cut-out layer: one image, a mask and a depth profile (see [`CutOut`](crate::layer::cutout::CutOut)).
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
    /// Hard threshold or soft coverage (default soft: see
    /// [`MatteMode`](crate::layer::cutout::MatteMode)).
    #[serde(default)]
    pub matte: crate::layer::cutout::MatteMode,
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

/// A further reference view of a depth-image layer (its `second_view`, or one of its `views`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecondViewDescription {
    /// Colour image of the second view.
    pub color: PathBuf,
    /// Its camera; absent: the rectified right camera of a disparity map.
    #[serde(default)]
    pub camera: Option<CameraDescription>,
    /// Its own depth or disparity map (of the second image's size; a disparity is converted
    /// with the second camera's focal length, `Z = f * baseline / (d + doffs)`). Absent: the
    /// first view's depth is carried into it, and what the first view does not see stays
    /// uncovered.
    #[serde(default)]
    pub depth: Option<DepthMapDescription>,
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

pub(super) fn default_kind() -> DepthKind {
    DepthKind::Depth
}
pub(super) fn default_format() -> CorrespondenceFormat {
    CorrespondenceFormat::Disparity
}
pub(super) fn one() -> f64 {
    1.0
}
pub(super) fn yes() -> bool {
    true
}

pub(super) fn one_u32() -> u32 {
    1
}
pub(super) fn zero_u16() -> Option<u16> {
    Some(0)
}
pub(super) fn black() -> [u8; 4] {
    [0, 0, 0, 255]
}
pub(super) fn default_alpha_threshold() -> u8 {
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
