//! A layer from one image with a depth or disparity map and its intrinsics.
//!
//! The layer's first reference view is the image itself: the camera at the layer origin
//! ([`Pose::IDENTITY`]) with the given intrinsics, each pixel covered where its depth is valid.
//! Invalid depths (non-finite, zero or negative, or a disparity with `d + doffs <= 0`) and fully
//! transparent pixels are simply uncovered; a NaN in the intrinsics or in a pose is an error.
//!
//! A second reference view can come from a second photograph of the same scene (for a rectified
//! stereo pair, the right image): its depth is the first view's depth forward-mapped into it with
//! a Z-test ([`crate::layer::splat`]), so the pixels of view 2 that view 1 also sees get a depth
//! and the rest (what view 1 does not see) stay uncovered. Where the data has a depth (or
//! disparity) map for the second view too (Middlebury and most multi-view data ship one per
//! view), [`DepthLayer::second_view_with_depth`] takes it: view 2's depth is then its own, and
//! what only view 2 sees (the strip beside view 1's field of view, the disocclusions) reaches
//! the renderer.

use std::path::Path;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Intrinsics, Pose};
use crate::error::{IbrError, Result, ensure_finite};
use crate::frame::{LayerId, ReferenceView};
use crate::io::{
    ColorImage, MapEncoding, ScalarMap, disparity_to_depth, load_color, load_scalar_map,
};
use crate::layer::splat::{MeshSettings, covered_frame, forward_depth};

/// What the values of a depth map mean.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum DepthKind {
    /// Camera-space Z, in scene units.
    Depth,
    /// Rectified-stereo disparity in pixels (Middlebury convention: left pixel `(x, y)` matches
    /// right pixel `(x - d, y)`), turned into depth by `Z = focal * baseline / (d + doffs)`.
    Disparity {
        /// Distance between the two camera centres, in scene units (sets the depth units).
        baseline: f64,
        /// `cx_right - cx_left`, in pixels (0 for a pair sharing its principal point).
        #[serde(default)]
        doffs: f64,
    },
}

/// The stereo geometry a disparity map came with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rectified {
    /// Distance between the camera centres, in scene units.
    pub baseline: f64,
    /// `cx_right - cx_left`, in pixels.
    pub doffs: f64,
}

/// One image with a metric depth per pixel, seen by a calibrated camera.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthLayer {
    /// The colour image (RGBA; alpha 0 marks pixels outside the layer).
    pub color: ColorImage,
    /// Camera-space depth per pixel, `+inf` where invalid.
    pub depth: ScalarMap,
    /// The camera that took the image (in the layer's frame).
    pub camera: Camera,
    /// The stereo geometry, when the depth came from a rectified disparity map.
    pub rectified: Option<Rectified>,
}

impl DepthLayer {
    /// A layer from a colour image, a depth map of the same size and the camera.
    pub fn new(color: ColorImage, depth: ScalarMap, camera: Camera) -> Result<Self> {
        camera.validate()?;
        if (depth.width, depth.height) != (color.width, color.height) {
            return Err(IbrError::SizeMismatch {
                what: "depth map".into(),
                got_w: depth.width,
                got_h: depth.height,
                want_w: color.width,
                want_h: color.height,
            });
        }
        Ok(DepthLayer {
            color,
            depth,
            camera,
            rectified: None,
        })
    }

    /// A layer from a colour image and its rectified-stereo disparity map (see
    /// [`DepthKind::Disparity`]); the camera sits at the layer origin.
    pub fn from_disparity(
        color: ColorImage,
        disparity: &ScalarMap,
        intrinsics: Intrinsics,
        baseline: f64,
        doffs: f64,
    ) -> Result<Self> {
        let depth = disparity_map_to_depth(disparity, &intrinsics, baseline, doffs)?;
        let mut layer = DepthLayer::new(color, depth, Camera::new(intrinsics, Pose::IDENTITY))?;
        layer.rectified = Some(Rectified { baseline, doffs });
        Ok(layer)
    }

    /// Reads the colour image and the depth or disparity map (PFM or grey PNG, see
    /// [`crate::io`]); a size mismatch names both files.
    pub fn load(
        color_path: impl AsRef<Path>,
        depth_path: impl AsRef<Path>,
        kind: DepthKind,
        encoding: &MapEncoding,
        intrinsics: Intrinsics,
    ) -> Result<Self> {
        let (color_path, depth_path) = (color_path.as_ref(), depth_path.as_ref());
        intrinsics.validate()?;
        let color = load_color(color_path)?;
        let map = load_scalar_map(depth_path, encoding)?;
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
        match kind {
            DepthKind::Depth => {
                DepthLayer::new(color, map, Camera::new(intrinsics, Pose::IDENTITY))
            }
            DepthKind::Disparity { baseline, doffs } => {
                DepthLayer::from_disparity(color, &map, intrinsics, baseline, doffs)
            }
        }
    }

    /// The right camera of the rectified pair the disparity came from: centre at `baseline`
    /// along the left camera's x axis, same orientation and focal length, principal point
    /// moved by `doffs`. `None` for a layer built from depth.
    pub fn rectified_second_camera(&self) -> Option<Camera> {
        let r = self.rectified?;
        let mut k = self.camera.intrinsics;
        k.principal.x += r.doffs;
        let offset = Pose::new(glam::DMat3::IDENTITY, DVec3::new(-r.baseline, 0.0, 0.0));
        Some(Camera::new(k, offset.compose(&self.camera.pose)))
    }

    /// The layer's first reference view: its own image and camera, covered where the depth is
    /// valid and the pixel not fully transparent, every covered pixel tagged `id`.
    pub fn reference_view(&self, id: LayerId) -> Result<ReferenceView> {
        ReferenceView::new(
            self.camera,
            covered_frame(&self.color, &self.depth.values, id)?,
        )
    }

    /// A second reference view: `color` seen by `camera` (in the layer's frame), with the depth
    /// of view 1 forward-mapped into it. Pixels view 1 does not see stay uncovered.
    pub fn second_view(
        &self,
        color: &ColorImage,
        camera: &Camera,
        id: LayerId,
        mesh: &MeshSettings,
    ) -> Result<ReferenceView> {
        camera.validate()?;
        if (camera.center() - self.camera.center()).length() < 1e-12 {
            return Err(IbrError::Degenerate(
                "the second reference camera is at the centre of the first one".into(),
            ));
        }
        let depth2 = forward_depth(
            &self.camera,
            &self.color,
            &self.depth.values,
            camera,
            color.width,
            color.height,
            mesh,
        )?;
        ReferenceView::new(*camera, covered_frame(color, &depth2, id)?)
    }
}

impl DepthLayer {
    /// A second reference view with its own depth: `color` seen by `camera` (in the layer's
    /// frame), `depth` the camera-space Z of `camera` per pixel (`+inf` or any invalid value
    /// where unknown: uncovered). Fails when `depth` and `color` differ in size, for an invalid
    /// camera, or for one at the first camera's centre.
    pub fn second_view_with_depth(
        &self,
        color: &ColorImage,
        depth: &ScalarMap,
        camera: &Camera,
        id: LayerId,
    ) -> Result<ReferenceView> {
        camera.validate()?;
        if (camera.center() - self.camera.center()).length() < 1e-12 {
            return Err(IbrError::Degenerate(
                "the second reference camera is at the centre of the first one".into(),
            ));
        }
        if (depth.width, depth.height) != (color.width, color.height) {
            return Err(IbrError::SizeMismatch {
                what: "depth map of the second view".into(),
                got_w: depth.width,
                got_h: depth.height,
                want_w: color.width,
                want_h: color.height,
            });
        }
        ReferenceView::new(*camera, covered_frame(color, &depth.values, id)?)
    }
}

/// Converts a disparity map to depth (`+inf` where the disparity is invalid or `d + doffs <= 0`).
pub fn disparity_map_to_depth(
    disparity: &ScalarMap,
    intrinsics: &Intrinsics,
    baseline: f64,
    doffs: f64,
) -> Result<ScalarMap> {
    intrinsics.validate()?;
    ensure_finite("disparity baseline / doffs", &[baseline, doffs])?;
    if baseline <= 0.0 {
        return Err(IbrError::Invalid(format!(
            "stereo baseline must be positive, got {baseline}"
        )));
    }
    let f = intrinsics.focal;
    let values = disparity
        .values
        .iter()
        .map(|&d| {
            disparity_to_depth(d as f64, f, baseline, doffs).map_or(f32::INFINITY, |z| z as f32)
        })
        .collect();
    ScalarMap::new(disparity.width, disparity.height, values)
}
