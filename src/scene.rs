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
//!             // The same two photographs registered (no disparity map), made metric by the
//!             // stereo baseline; moved left and halved in size.
//!             name: "photos",
//!             source: Photographs((
//!                 image1: "motorcycle/left.png",
//!                 image2: "motorcycle/right.png",
//!                 baseline: 0.193001,
//!                 focal: 994.978,
//!             )),
//!             pose: (translation: (-0.4, 0.0, 0.0), scale: 0.5),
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
//! the renderer's settings. A `Photographs` layer ([`PhotographsDescription`]) is registered
//! while the environment is built (a few seconds for a 741x500 pair, at once from its cache the
//! next time) and its accuracy is reported in [`SceneEnvironment::registrations`].
//!
//! Every layer kind is built from its description in one place,
//! [`SceneDescription::layer_source_with`], which reads the files through a [`SceneFiles`]:
//! [`SceneDirectory`] for files on disk, the Bevy plugin's asset loader for its asset sources.
//!
//! Rotations are given in degrees as `(rx, ry, rz)` and mean `R = Rz(rz) Ry(ry) Rx(rx)` about
//! the environment's axes. For a camera, positive `ry` pans to the right and positive `rx`
//! tilts up. Layer kinds are [`LayerSourceDescription`] variants; a new kind is a new variant,
//! and every layer already carries its [`LayerPose`] (identity by default).

use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::{DMat3, DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use std::sync::Arc;

use crate::camera::{Camera, Intrinsics, Pose};
use crate::environment::{
    Environment, InterlayerFill, LayerSource, Placement, RenderMethod, ViewSettings,
};
use crate::error::{IbrError, Result, ensure_finite};
use crate::io::{MapEncoding, decode_color, decode_pfm, decode_scalar_map};
use crate::layer::correspondence::{
    CorrespondenceFormat, CorrespondenceLayer, CorrespondenceMap, PairSettings,
};
use crate::layer::cutout::{CutOut, DepthProfile};
use crate::layer::depth::{DepthKind, DepthLayer};
use crate::layer::model::Model;
use crate::layer::splat::MeshSettings;
use crate::layer::video::{Playback, VideoClip};
use crate::registration::{
    CacheStatus, FocalEstimate, PairGeometry, Progress, RegistrationSettings,
    register_files_with_progress,
};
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
/// pipeline ([`register_files_with_progress`]) finds the dense matches, the fundamental matrix,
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
/// field of view and says so ([`FocalEstimate::NotRecoverable`]).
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
}

impl PhotographsDescription {
    /// Photographs `image1` and `image2` with the default settings, in the reconstruction's own
    /// unit (baseline 1) and with the focal length recovered.
    pub fn new(image1: impl Into<PathBuf>, image2: impl Into<PathBuf>) -> Self {
        PhotographsDescription {
            image1: image1.into(),
            image2: image2.into(),
            baseline: 1.0,
            focal: None,
            intrinsics1: None,
            intrinsics2: None,
            registration: RegistrationSettings::default(),
            settings: PairSettings::default(),
        }
    }

    /// Checks the numbers and settings without reading the photographs.
    pub fn validate(&self) -> Result<()> {
        ensure_finite("photographs baseline", &[self.baseline])?;
        if !(self.baseline > 0.0) {
            return Err(IbrError::Invalid(format!(
                "the baseline of the photographs must be positive, got {}",
                self.baseline
            )));
        }
        if let Some(f) = self.focal {
            ensure_finite("photographs focal", &[f])?;
            if !(f > 0.0) {
                return Err(IbrError::Invalid(format!(
                    "the focal length of the photographs must be positive, got {f}"
                )));
            }
        }
        let given = [
            self.focal.is_some(),
            self.intrinsics1.is_some(),
            self.registration.geometry.intrinsics.is_some(),
        ];
        if given.iter().filter(|g| **g).count() > 1 {
            return Err(IbrError::Invalid(
                "give the photographs' calibration once: focal, intrinsics1 or \
                 registration.geometry.intrinsics"
                    .into(),
            ));
        }
        if self.intrinsics2.is_some() && self.intrinsics1.is_none() {
            return Err(IbrError::Invalid(
                "intrinsics2 of the photographs needs intrinsics1".into(),
            ));
        }
        for k in [&self.intrinsics1, &self.intrinsics2].into_iter().flatten() {
            k.validate()?;
        }
        self.registration.validate()?;
        self.settings.mesh.validate()?;
        ensure_finite("epipolar tolerance", &[self.settings.epipolar_tolerance_px])?;
        if self.settings.epipolar_tolerance_px < 0.0 {
            return Err(IbrError::Invalid(
                "epipolar tolerance must not be negative".into(),
            ));
        }
        Ok(())
    }

    /// The focal length of photograph 1 the description gives, if any.
    pub fn given_focal(&self) -> Option<f64> {
        self.focal.or(self.intrinsics1.map(|k| k.focal)).or(self
            .registration
            .geometry
            .intrinsics
            .map(|k| k[0].focal))
    }

    /// The settings the registration runs with: [`PhotographsDescription::registration`] with
    /// the calibration of `focal` or `intrinsics1`/`intrinsics2` as known intrinsics. A `focal`
    /// needs the photographs' size: it is read from the header of `image1`.
    pub fn registration_settings(&self) -> Result<RegistrationSettings> {
        let mut s = self.registration.clone();
        if let Some(k1) = self.intrinsics1 {
            s.geometry.intrinsics = Some([k1, self.intrinsics2.unwrap_or(k1)]);
        } else if let Some(f) = self.focal {
            let (w, h) = image::image_dimensions(&self.image1).map_err(|e| match e {
                image::ImageError::IoError(io) => IbrError::io(&self.image1, io),
                other => IbrError::bad_file(&self.image1, other.to_string()),
            })?;
            let k = Intrinsics::new(f, DVec2::new(w as f64 / 2.0, h as f64 / 2.0));
            s.geometry.intrinsics = Some([k, k]);
        }
        Ok(s)
    }

    /// Registers the photographs (or reads the registration from the cache beside `image1`)
    /// and builds the layer's two reference views, covered pixels tagged `id`, camera 2 at
    /// `baseline` from camera 1. `progress` is called on this thread (see
    /// [`register_files_with_progress`]). The paths are used as they are (resolve them first).
    ///
    /// Errors name the photographs: [`IbrError::Io`] or [`IbrError::BadFile`] for a missing or
    /// bad file, [`IbrError::SizeMismatch`] for photographs of different sizes,
    /// [`IbrError::Degenerate`] when they do not determine a geometry (textureless, identical,
    /// too few reliable matches).
    pub fn register(
        &self,
        id: LayerId,
        progress: &dyn Fn(Progress),
    ) -> Result<(Vec<ReferenceView>, RegistrationReport)> {
        let start = Instant::now();
        self.validate()?;
        let (p1, p2) = (&self.image1, &self.image2);
        let both = format!("{} and {}", p1.display(), p2.display());
        let name_both = |e: IbrError| match e {
            IbrError::Invalid(m) => IbrError::Invalid(format!("{both}: {m}")),
            IbrError::NonFinite(m) => IbrError::NonFinite(format!("{m} ({both})")),
            other => other,
        };
        let settings = self.registration_settings()?;
        let (img1, img2, reg, cache) =
            register_files_with_progress(p1, p2, &settings, progress).map_err(name_both)?;
        let size = (img1.width, img1.height);
        let (c1, c2) = reg.cameras();
        let c2 = Camera::new(
            c2.intrinsics,
            Pose::new(c2.pose.rotation, c2.pose.translation * self.baseline),
        );
        let views: Vec<ReferenceView> =
            CorrespondenceLayer::new(img1, img2, &reg.correspondence, c1, c2, &self.settings)
                .and_then(|layer| layer.reference_views(id))
                .map_err(|e| match e {
                    IbrError::Degenerate(m) => IbrError::Degenerate(format!("{both}: {m}")),
                    other => name_both(other),
                })?
                .into();
        let f = &reg.flow.forward;
        let reliable = f.valid.iter().filter(|v| **v).count();
        let confidence: f64 = f
            .valid
            .iter()
            .zip(&f.confidence)
            .filter(|(v, _)| **v)
            .map(|(_, c)| *c as f64)
            .sum();
        let report = RegistrationReport {
            image1: p1.clone(),
            image2: p2.clone(),
            size,
            cache,
            geometry: reg.geometry.clone(),
            reliable_share: reliable as f64 / f.valid.len().max(1) as f64,
            mean_confidence: confidence / reliable.max(1) as f64,
            baseline: self.baseline,
            registration_seconds: reg.seconds,
            build_seconds: start.elapsed().as_secs_f64(),
        };
        Ok((views, report))
    }
}

/// What the registration of a [`LayerSourceDescription::Photographs`] layer found, and how far
/// to trust it.
#[derive(Clone, Debug, PartialEq)]
pub struct RegistrationReport {
    /// Photograph 1 as read.
    pub image1: PathBuf,
    /// Photograph 2 as read.
    pub image2: PathBuf,
    /// Their size in pixels.
    pub size: (u32, u32),
    /// Whether the registration was read from the cache, or computed and written to it.
    pub cache: CacheStatus,
    /// `F`, its inliers and residuals, the focal length (recovered, known or not recoverable)
    /// and the pose of camera 2 (with a unit baseline: the layer's camera 2 is at `baseline`).
    pub geometry: PairGeometry,
    /// Share of photograph 1's pixels with a reliable match: the part of the layer with depth.
    pub reliable_share: f64,
    /// Mean confidence (`0..=1`) of the reliable matches.
    pub mean_confidence: f64,
    /// The baseline the layer was scaled to, scene units.
    pub baseline: f64,
    /// Seconds the registration took when it ran (for a cache hit, the recorded time).
    pub registration_seconds: f64,
    /// Seconds this build took: registration or cache read, and the layer's depth.
    pub build_seconds: f64,
}

impl RegistrationReport {
    /// Whether the result came from the cache.
    pub fn from_cache(&self) -> bool {
        matches!(self.cache, CacheStatus::Loaded(_))
    }

    /// The focal length the pair determined; `None` when it was given or is not recoverable.
    pub fn recovered_focal(&self) -> Option<f64> {
        self.geometry.focal.recovered()
    }

    /// Rotation of camera 2 relative to camera 1, degrees.
    pub fn rotation_deg(&self) -> f64 {
        let r = self.geometry.pose.rotation;
        let c = ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    }

    /// Camera 2's centre in camera 1's frame, scaled to the baseline.
    pub fn camera2_center(&self) -> DVec3 {
        self.geometry.pose.center() * self.baseline
    }
}

impl std::fmt::Display for RegistrationReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let g = &self.geometry;
        let cache = match &self.cache {
            CacheStatus::Loaded(p) => format!("read from the cache {}", p.display()),
            CacheStatus::Written(p) => format!("registered, cached in {}", p.display()),
            CacheStatus::NotWritten(why) => format!("registered, not cached ({why})"),
        };
        writeln!(
            f,
            "{} + {} ({}x{}): {cache}; registration {:.2} s, this build {:.2} s",
            self.image1.display(),
            self.image2.display(),
            self.size.0,
            self.size.1,
            self.registration_seconds,
            self.build_seconds
        )?;
        writeln!(
            f,
            "  matches: {:.1} % of the pixels reliable, mean confidence {:.2}",
            100.0 * self.reliable_share,
            self.mean_confidence
        )?;
        writeln!(
            f,
            "  F: {} of {} samples inliers, Sampson RMS {:.3} px, split-half {:.3} px, \
             one homography explains {:.1} %",
            g.inliers,
            g.samples,
            g.sampson_rms,
            g.split_half_px,
            100.0 * g.homography_share
        )?;
        let focal = match &g.focal {
            FocalEstimate::Known { focal } => format!("{focal:.1} px (given)"),
            FocalEstimate::Recovered {
                focal,
                uncertainty,
                reprojection_rms,
                ..
            } => format!(
                "{focal:.1} +- {uncertainty:.1} px (recovered; reprojection RMS \
                 {reprojection_rms:.3} px)"
            ),
            FocalEstimate::NotRecoverable { reason, assumed } => {
                format!("not recoverable ({reason}); assumed {assumed:.1} px")
            }
        };
        writeln!(f, "  focal: {focal}")?;
        let c = self.camera2_center();
        write!(
            f,
            "  pose: camera 2 at ({:.4}, {:.4}, {:.4}) (baseline {}), turned {:.2} deg",
            c.x,
            c.y,
            c.z,
            self.baseline,
            self.rotation_deg()
        )
    }
}

/// A scene layer built from photographs, and its registration's report.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerRegistration {
    /// Its index in the scene.
    pub index: usize,
    /// Its name in the scene.
    pub name: String,
    /// What the registration found.
    pub report: RegistrationReport,
}

/// Where a scene's layers get the files they name.
///
/// [`SceneDescription::layer_source_with`] and [`SceneDescription::build_layer_with`] read
/// colour, depth, disparity, correspondence, mask and model files through
/// [`SceneFiles::read`] (all of them listed by [`SceneDescription::layer_files`]); what is
/// opened from the local filesystem (a glTF's external buffers, a video clip and its frames,
/// photographs to register and their cache) is found through [`SceneFiles::local`].
/// [`SceneDirectory`] is the filesystem under the scene's directory; the Bevy plugin's asset
/// loader reads through its asset source.
pub trait SceneFiles {
    /// The bytes of `file` (as the scene writes it), and the name errors about it show.
    fn read(&mut self, scene: &SceneDescription, file: &Path) -> Result<(Vec<u8>, PathBuf)>;
    /// Where `file` (as the scene writes it) is on the local filesystem.
    fn local(&self, scene: &SceneDescription, file: &Path) -> PathBuf;
}

/// The files of a scene on the filesystem, relative to [`SceneDescription::base_dir`].
#[derive(Clone, Copy, Debug, Default)]
pub struct SceneDirectory;

impl SceneFiles for SceneDirectory {
    fn read(&mut self, scene: &SceneDescription, file: &Path) -> Result<(Vec<u8>, PathBuf)> {
        let path = scene.resolve(file);
        let bytes = std::fs::read(&path).map_err(|e| IbrError::io(&path, e))?;
        Ok((bytes, path))
    }

    fn local(&self, scene: &SceneDescription, file: &Path) -> PathBuf {
        scene.resolve(file)
    }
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
    /// What the registration of each photographs layer found, in scene order (also for a
    /// layer that registered but then failed to draw).
    pub registrations: Vec<LayerRegistration>,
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
            LayerSourceDescription::Photographs(p) => p.validate()?,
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

    fn layer_at(&self, index: usize) -> Result<&LayerDescription> {
        self.layers
            .get(index)
            .ok_or_else(|| self.error(format!("no layer {index}")))
    }

    /// The files layer `index` reads through [`SceneFiles::read`], as the scene writes them (a
    /// cut-out that follows the background's depth reads the background's files too). Video
    /// clips, the files beside a glTF and photographs to register are opened from the local
    /// filesystem instead ([`SceneFiles::local`]) and are not listed.
    pub fn layer_files(&self, index: usize) -> Vec<PathBuf> {
        let Some(layer) = self.layers.get(index) else {
            return vec![];
        };
        match &layer.source {
            LayerSourceDescription::DepthImage {
                color,
                depth,
                second_view,
                ..
            } => {
                let mut files = vec![color.clone(), depth.path.clone()];
                files.extend(second_view.iter().map(|sv| sv.color.clone()));
                files
            }
            LayerSourceDescription::ImagePair {
                image1,
                image2,
                correspondence,
                ..
            } => vec![image1.clone(), image2.clone(), correspondence.path.clone()],
            LayerSourceDescription::CutOut(c) => {
                let mut files = vec![c.image.clone()];
                files.extend(c.mask.clone());
                if c.profile == DepthProfile::Background && index != 0 {
                    files.extend(self.layer_files(0));
                }
                files
            }
            LayerSourceDescription::Model(m) => vec![m.path.clone()],
            LayerSourceDescription::Photographs(_) | LayerSourceDescription::Video(_) => vec![],
        }
    }

    /// Reads layer `index`'s files and builds its reference views.
    pub fn build_layer(&self, index: usize) -> Result<BuiltLayer> {
        self.build_layer_with(index, &mut SceneDirectory)
    }

    /// [`SceneDescription::build_layer`] with the files read through `files`.
    pub fn build_layer_with(&self, index: usize, files: &mut dyn SceneFiles) -> Result<BuiltLayer> {
        let layer = self.layer_at(index)?;
        if let LayerSourceDescription::Model(_) = &layer.source {
            return Err(self.layer_error(
                index,
                IbrError::Invalid(
                    "a 3-D model layer has no reference views of its own: it is rasterized \
                     into the environment's (see SceneDescription::layer_source)"
                        .into(),
                ),
            ));
        }
        let id = index as LayerId;
        let views = match self.layer_source_with(index, files)? {
            LayerSource::Views(views) => {
                let mut views = views.to_vec();
                // A video frame's pixels carry the clip's ids.
                for view in &mut views {
                    view.frame
                        .layer
                        .iter_mut()
                        .filter(|l| **l != NO_LAYER)
                        .for_each(|l| *l = id);
                }
                views
            }
            LayerSource::CutOut(cutout) => {
                let background = if cutout.profile == DepthProfile::Background {
                    self.build_layer_with(0, files)?.views.into_iter().next()
                } else {
                    None
                };
                vec![cutout.reference_view(id, background.as_ref())?]
            }
            LayerSource::Model(_) => {
                return Err(self.layer_error(
                    index,
                    IbrError::Invalid("a 3-D model layer has no reference views".into()),
                ));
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
            LayerSourceDescription::Photographs(p) => p.given_focal(),
            LayerSourceDescription::CutOut(c) => c.focal,
            LayerSourceDescription::Model(_) | LayerSourceDescription::Video(_) => None,
        }
    }

    /// Reads a cut-out layer's image (and mask) into a [`CutOut`].
    pub fn load_cutout(&self, index: usize) -> Result<CutOut> {
        self.load_cutout_with(index, &mut SceneDirectory, self.background_focal())
    }

    /// [`SceneDescription::load_cutout`] with the files read through `files`, and
    /// `background_focal` for a cut-out that gives no focal length.
    pub fn load_cutout_with(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
        background_focal: Option<f64>,
    ) -> Result<CutOut> {
        let layer = self.layer_at(index)?;
        let LayerSourceDescription::CutOut(c) = &layer.source else {
            return Err(self.layer_error(index, IbrError::Invalid("not a cut-out layer".into())));
        };
        let focal = c.focal.or(background_focal).ok_or_else(|| {
            self.layer_error(
                index,
                IbrError::Invalid("the cut-out needs a focal length".into()),
            )
        })?;
        let (bytes, image_path) = files.read(self, &c.image)?;
        let mut image = decode_color(&bytes, &image_path)?;
        let mut shown = image_path;
        if let Some(mask_path) = &c.mask {
            let (bytes, mask_path) = files.read(self, mask_path)?;
            let mask = decode_color(&bytes, &mask_path)?;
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
            shown = mask_path;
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
        cutout
            .validate()
            .map_err(|e| IbrError::bad_file(&shown, e.to_string()))?;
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

    /// The environment source of layer `index`: its reference views (depth image, image pair,
    /// photographs, video frame), its cut-out or its model, in the layer's own frame (the
    /// environment places it). A photographs layer is registered here (or read from its cache).
    pub fn layer_source(&self, index: usize) -> Result<LayerSource> {
        self.layer_source_with(index, &mut SceneDirectory)
    }

    /// [`SceneDescription::layer_source`] with the files read through `files`: the one place
    /// that turns each kind of layer description into a source, for
    /// [`SceneDescription::build_environment`] and for the Bevy plugin's asset loader.
    pub fn layer_source_with(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
    ) -> Result<LayerSource> {
        self.source_with(index, files, self.background_focal(), &|_| ())
            .map(|(source, _)| source)
    }

    /// Layer `index`'s photographs as a description whose paths are on the local filesystem
    /// (where the registration reads them and keeps its cache).
    pub fn local_photographs(
        &self,
        index: usize,
        files: &dyn SceneFiles,
    ) -> Result<PhotographsDescription> {
        let layer = self.layer_at(index)?;
        let LayerSourceDescription::Photographs(p) = &layer.source else {
            return Err(
                self.layer_error(index, IbrError::Invalid("not a photographs layer".into()))
            );
        };
        self.validate_layer(index, layer)
            .map_err(|e| self.layer_error(index, e))?;
        let mut local = (**p).clone();
        local.image1 = files.local(self, &p.image1);
        local.image2 = files.local(self, &p.image2);
        Ok(local)
    }

    /// Registers photographs layer `index` ([`PhotographsDescription::register`], the cache
    /// beside its first photograph), reporting progress to `progress`.
    pub fn register_photographs(
        &self,
        index: usize,
        files: &dyn SceneFiles,
        progress: &dyn Fn(Progress),
    ) -> Result<(LayerSource, RegistrationReport)> {
        let p = self.local_photographs(index, files)?;
        let (views, report) = p.register(index as LayerId, progress)?;
        Ok((LayerSource::views(views), report))
    }

    /// Builds layer `index`'s source, with the report of its registration for a photographs
    /// layer.
    fn source_with(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
        background_focal: Option<f64>,
        progress: &dyn Fn(Progress),
    ) -> Result<(LayerSource, Option<RegistrationReport>)> {
        let layer = self.layer_at(index)?;
        self.validate_layer(index, layer)
            .map_err(|e| self.layer_error(index, e))?;
        let id = index as LayerId;
        let source = match &layer.source {
            LayerSourceDescription::DepthImage {
                color,
                depth,
                intrinsics,
                second_view,
                mesh,
            } => {
                let (bytes, color_path) = files.read(self, color)?;
                let color = decode_color(&bytes, &color_path)?;
                let (bytes, depth_path) = files.read(self, &depth.path)?;
                let map =
                    decode_scalar_map(&bytes, &depth_path, &encoding(depth.scale, depth.invalid))?;
                if (map.width, map.height) != (color.width, color.height) {
                    return Err(IbrError::SizeMismatch {
                        what: format!(
                            "depth map {} (for colour image {})",
                            depth_path.display(),
                            color_path.display()
                        ),
                        got_w: map.width,
                        got_h: map.height,
                        want_w: color.width,
                        want_h: color.height,
                    });
                }
                let d = match depth.kind {
                    DepthKind::Depth => {
                        DepthLayer::new(color, map, Camera::new(*intrinsics, Pose::IDENTITY))?
                    }
                    DepthKind::Disparity { baseline, doffs } => {
                        DepthLayer::from_disparity(color, &map, *intrinsics, baseline, doffs)?
                    }
                };
                let mut views = vec![d.reference_view(id)?];
                if let Some(sv) = second_view {
                    let (bytes, path2) = files.read(self, &sv.color)?;
                    let color2 = decode_color(&bytes, &path2)?;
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
                LayerSource::views(views)
            }
            LayerSourceDescription::ImagePair {
                image1,
                image2,
                correspondence,
                intrinsics1,
                camera2,
                settings,
            } => {
                let camera1 = Camera::new(*intrinsics1, Pose::IDENTITY);
                camera1.validate()?;
                let camera2 = camera2.camera(*intrinsics1)?;
                let (bytes, p1) = files.read(self, image1)?;
                let img1 = decode_color(&bytes, &p1)?;
                let (bytes, p2) = files.read(self, image2)?;
                let img2 = decode_color(&bytes, &p2)?;
                let (bytes, pc) = files.read(self, &correspondence.path)?;
                let map = match correspondence.format {
                    CorrespondenceFormat::Disparity => {
                        CorrespondenceMap::from_disparity(&decode_scalar_map(
                            &bytes,
                            &pc,
                            &encoding(correspondence.scale, correspondence.invalid),
                        )?)
                    }
                    CorrespondenceFormat::Flow => {
                        CorrespondenceMap::from_flow(&decode_pfm(&bytes, &pc)?, &pc)?
                    }
                };
                if (map.width, map.height) != (img1.width, img1.height) {
                    return Err(IbrError::SizeMismatch {
                        what: format!(
                            "correspondence map {} (for image {})",
                            pc.display(),
                            p1.display()
                        ),
                        got_w: map.width,
                        got_h: map.height,
                        want_w: img1.width,
                        want_h: img1.height,
                    });
                }
                let pair = CorrespondenceLayer::new(img1, img2, &map, camera1, camera2, settings)?;
                LayerSource::views(pair.reference_views(id)?.into())
            }
            LayerSourceDescription::Photographs(_) => {
                let (source, report) = self.register_photographs(index, files, progress)?;
                return Ok((source, Some(report)));
            }
            LayerSourceDescription::CutOut(_) => LayerSource::CutOut(Arc::new(
                self.load_cutout_with(index, files, background_focal)?,
            )),
            LayerSourceDescription::Model(m) => {
                let (bytes, shown) = files.read(self, &m.path)?;
                // A `.gltf`'s external buffers and images are read beside it.
                let local = files.local(self, &m.path);
                let base = local.parent().map(Path::to_path_buf).unwrap_or_default();
                let model = Model::from_slice(&bytes, &base, &shown)
                    .map_err(|e| self.layer_error(index, e))?;
                LayerSource::Model(Arc::new(model))
            }
            LayerSourceDescription::Video(v) => {
                let clip = self.load_video_with(index, files)?;
                LayerSource::video(&clip, v.frame).map_err(|e| self.layer_error(index, e))?
            }
        };
        Ok((source, None))
    }

    /// The clip of video layer `index`, read from its description file (frames are decoded
    /// when asked for).
    pub fn load_video(&self, index: usize) -> Result<VideoClip> {
        self.load_video_with(index, &SceneDirectory)
    }

    /// [`SceneDescription::load_video`] with the clip found through `files` (a clip decodes its
    /// frames from its folder on the local filesystem).
    pub fn load_video_with(&self, index: usize, files: &dyn SceneFiles) -> Result<VideoClip> {
        let layer = self.layer_at(index)?;
        let LayerSourceDescription::Video(v) = &layer.source else {
            return Err(self.layer_error(index, IbrError::Invalid("not a video layer".into())));
        };
        self.validate_layer(index, layer)
            .map_err(|e| self.layer_error(index, e))?;
        VideoClip::load(files.local(self, &v.clip)).map_err(|e| self.layer_error(index, e))
    }

    /// Builds the scene's [`Environment`] and draws it once. The background must build (it
    /// fixes the reference viewpoints); every other layer that cannot be loaded, or that loads
    /// but cannot be drawn (an empty mask, a pose behind the cameras, photographs that do not
    /// register), is reported by name in [`SceneEnvironment::failures`] and the rest is built.
    /// Photographs layers are registered (or read from their cache) on this thread; their
    /// reports are in [`SceneEnvironment::registrations`].
    pub fn build_environment(&self) -> Result<SceneEnvironment> {
        self.build_environment_with(&mut SceneDirectory, &|_, _| ())
    }

    /// [`SceneDescription::build_environment`] with the files read through `files`, calling
    /// `progress(layer index, progress)` while a photographs layer registers.
    pub fn build_environment_with(
        &self,
        files: &mut dyn SceneFiles,
        progress: &dyn Fn(usize, Progress),
    ) -> Result<SceneEnvironment> {
        let first = self
            .layers
            .first()
            .ok_or_else(|| self.error("the scene has no layers"))?;
        let mut registrations = vec![];
        let mut record = |index: usize, report: Option<RegistrationReport>| {
            if let Some(report) = report {
                registrations.push(LayerRegistration {
                    index,
                    name: self.layers[index].name.clone(),
                    report,
                });
            }
        };
        let (background, report) =
            self.source_with(0, files, self.background_focal(), &|p| progress(0, p))?;
        record(0, report);
        let mut environment =
            Environment::new(first.name.clone(), background).map_err(|e| self.layer_error(0, e))?;
        // Cut-outs without a focal length take the background's, also where the scene does not
        // give it (photographs).
        let background_focal = environment
            .reference_cameras()
            .first()
            .map(|c| c.intrinsics.focal);
        let mut layer_ids = vec![Some(0)];
        let mut failures = vec![];
        let fail = |index: usize, error: IbrError| LayerFailure {
            index,
            name: self.layers[index].name.clone(),
            error: Arc::new(error),
        };
        for (index, layer) in self.layers.iter().enumerate().skip(1) {
            let added = self
                .source_with(index, files, background_focal, &|p| progress(index, p))
                .and_then(|(source, report)| {
                    record(index, report);
                    match source {
                        LayerSource::Model(model) => {
                            environment.add_model(layer.name.clone(), model, layer.placement()?)
                        }
                        source => {
                            environment.add_layer(layer.name.clone(), source, layer.placement()?)
                        }
                    }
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
            registrations,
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
