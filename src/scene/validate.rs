//! Reading a scene file and checking it before anything is loaded.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::error::{IbrError, Result, ensure_finite};
use crate::frame::{NO_LAYER, check_size};
use crate::layer::cutout::DepthProfile;
use crate::layer::depth::DepthKind;
use crate::limits::{Limits, read_regular_text};

use super::*;

impl SceneDescription {
    /// Reads and validates a scene file under the default [`Limits`]; parse errors carry the
    /// file, line and column.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Self::load_with(path, &Limits::default())
    }

    /// [`SceneDescription::load`] under `limits`, which the scene keeps for reading its files.
    pub fn load_with(path: impl AsRef<Path>, limits: &Limits) -> Result<Self> {
        let path = path.as_ref();
        let text = read_regular_text(path, limits.file_bytes)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::parse_with(&text, path, base, limits)
    }

    /// Parses and validates scene text; `source` names it in errors and `base_dir` resolves its
    /// relative paths.
    pub fn parse(
        text: &str,
        source: impl AsRef<Path>,
        base_dir: impl Into<PathBuf>,
    ) -> Result<Self> {
        Self::parse_with(text, source, base_dir, &Limits::default())
    }

    /// [`SceneDescription::parse`] under `limits`, which the scene keeps for reading its files.
    pub fn parse_with(
        text: &str,
        source: impl AsRef<Path>,
        base_dir: impl Into<PathBuf>,
        limits: &Limits,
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
        scene.limits = limits.clone();
        scene.validate()?;
        Ok(scene)
    }

    /// The scene as RON text.
    pub fn to_ron(&self) -> Result<String> {
        ron::ser::to_string_pretty(self, ron::ser::PrettyConfig::default())
            .map_err(|e| IbrError::Invalid(format!("cannot write the scene as RON: {e}")))
    }

    pub(super) fn error(&self, reason: impl Into<String>) -> IbrError {
        IbrError::Scene {
            path: self.source_path.clone(),
            reason: reason.into(),
        }
    }

    /// `e` as [`IbrError::Layer`] of layer `i` (kept as it is when it already names the scene).
    pub(super) fn in_layer(&self, i: usize, e: IbrError) -> IbrError {
        match e {
            e @ (IbrError::Scene { .. } | IbrError::Layer { .. }) => e,
            e => self.in_layer_shared(i, Arc::new(e)),
        }
    }

    /// [`SceneDescription::in_layer`] for an error the environment keeps too (a draw failure).
    pub(super) fn in_layer_shared(&self, i: usize, e: Arc<IbrError>) -> IbrError {
        IbrError::Layer {
            scene: self.source_path.clone(),
            layer: layer_label(i, self.layers.get(i).map_or("?", |l| l.name.as_str())),
            source: e,
        }
    }

    /// Checks every number and setting of the scene without reading its files.
    pub fn validate(&self) -> Result<()> {
        if self.layers.is_empty() {
            return Err(self.error("the scene has no layers (the first one is the background)"));
        }
        Limits::check(
            &self.source_path,
            "the number of layers",
            "scene_layers",
            self.layers.len() as u64,
            self.limits.scene_layers,
        )?;
        if self.layers.len() >= NO_LAYER as usize {
            return Err(self.error(format!(
                "too many layers ({}), at most {}",
                self.layers.len(),
                NO_LAYER - 1
            )));
        }
        for (i, layer) in self.layers.iter().enumerate() {
            self.validate_layer(i, layer)
                .map_err(|e| self.in_layer(i, e))?;
        }
        if !self.layers[0].pose.is_identity() {
            return Err(self.in_layer(
                0,
                IbrError::Invalid(
                    "the background fixes the environment frame: its pose must be the identity"
                        .into(),
                ),
            ));
        }
        self.validate_path()
            .map_err(|e| self.error(format!("camera_path: {e}")))?;
        Limits::check(
            &self.source_path,
            "the number of frames on camera_path",
            "path_frames",
            self.camera_path.frame_count_u64(),
            self.limits.path_frames.min(u32::MAX as u64),
        )?;
        if let Some([w, h]) = self.camera_path.size {
            self.limits.check_output(&self.source_path, w, h)?;
        }
        if let Some(out) = &self.output {
            let r = &out.render;
            r.transfer()
                .validate()
                .and_then(|_| r.ewa.validate())
                .map_err(|e| self.error(format!("output: {e}")))?;
        }
        Ok(())
    }

    pub(super) fn validate_layer(&self, i: usize, layer: &LayerDescription) -> Result<()> {
        layer.pose.to_placement()?;
        check_rotation("pose.rotation_deg", &layer.pose.rotation_deg)?;
        match &layer.source {
            LayerSourceDescription::DepthImage {
                depth,
                intrinsics,
                second_view,
                views,
                mesh,
                ..
            } => {
                Limits::check(
                    &self.source_path,
                    "the number of reference views of the layer",
                    "layer_views",
                    1 + u64::from(second_view.is_some()) + views.len() as u64,
                    self.limits.layer_views,
                )?;
                super::views::validate_views(second_view, views, intrinsics, depth)?;
                check_intrinsics("intrinsics", intrinsics)?;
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
                    if let Some(d2) = &sv.depth {
                        encoding(d2.scale, d2.invalid).validate()?;
                        if let DepthKind::Disparity { baseline, doffs } = d2.kind {
                            ensure_finite(
                                "second view's disparity baseline / doffs",
                                &[baseline, doffs],
                            )?;
                            if baseline <= 0.0 {
                                return Err(IbrError::Invalid(format!(
                                    "second view's stereo baseline must be positive, got {baseline}"
                                )));
                            }
                        }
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
                check_intrinsics("intrinsics1", intrinsics1)?;
                if let Some(k) = &camera2.intrinsics {
                    check_intrinsics("camera2.intrinsics", k)?;
                }
                check_rotation("camera2.rotation_deg", &camera2.rotation_deg)?;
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
                    check_focal("focal", f)?;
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

    pub(super) fn validate_path(&self) -> Result<()> {
        let path = &self.camera_path;
        if path.keyframes.is_empty() {
            return Err(IbrError::Invalid("no keyframes".into()));
        }
        for (i, k) in path.keyframes.iter().enumerate() {
            ensure_finite(
                &format!("keyframe {i}"),
                &[&k.position[..], &k.rotation_deg[..]].concat(),
            )?;
            check_rotation(&format!("keyframe {i} rotation_deg"), &k.rotation_deg)?;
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
            check_intrinsics("intrinsics", k)?;
        }
        Ok(())
    }
}

/// How errors name layer `index` called `name`: `layer 3 ("card")`, and for the background
/// `layer 0 (background "wall")`, so that a failure that stops the whole scene says why it does.
pub fn layer_label(index: usize, name: &str) -> String {
    if index == 0 {
        format!("layer 0 (background {name:?})")
    } else {
        format!("layer {index} ({name:?})")
    }
}

/// Focal lengths (in pixels) a camera can have: beyond these the transfer's products overflow
/// or vanish in f32 and every pixel lands nowhere (1e-300 or 1e300 are typos, not lenses).
pub const FOCAL_RANGE_PX: (f64, f64) = (1e-3, 1e9);

/// The largest rotation angle, in degrees, a scene may give: beyond it an f64 angle no longer
/// resolves a fraction of a degree, and no real pose needs more than a few turns.
pub const MAX_ROTATION_DEG: f64 = 1e6;

fn check_focal(field: &str, focal: f64) -> Result<()> {
    let (lo, hi) = FOCAL_RANGE_PX;
    if !(lo..=hi).contains(&focal) {
        return Err(IbrError::Invalid(format!(
            "{field} {focal:e} is not a usable focal length (it must be within {lo:e}..={hi:e} pixels)"
        )));
    }
    Ok(())
}

fn check_intrinsics(field: &str, k: &crate::camera::Intrinsics) -> Result<()> {
    k.validate()
        .map_err(|e| IbrError::Invalid(format!("{field}: {e}")))?;
    check_focal(&format!("{field}.focal"), k.focal)?;
    check_focal(&format!("{field}.focal * aspect"), k.focal * k.aspect)
}

fn check_rotation(field: &str, deg: &[f64; 3]) -> Result<()> {
    if let Some(a) = deg.iter().find(|a| !(a.abs() <= MAX_ROTATION_DEG)) {
        return Err(IbrError::Invalid(format!(
            "{field}: an angle of {a:e} degrees is meaningless (at most {MAX_ROTATION_DEG:e})"
        )));
    }
    Ok(())
}
