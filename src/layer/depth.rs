//! A layer from one image with a depth or disparity map and its intrinsics.
//!
//! The layer's first reference view is the image itself: the camera at the layer origin
//! ([`Pose::IDENTITY`]) with the given intrinsics, each pixel covered where its depth is valid.
//! Invalid depths (non-finite, zero or negative, or a disparity with `d + doffs <= 0`) and fully
//! transparent pixels are uncovered in [`DepthLayer::reference_view`] (what was measured);
//! [`DepthLayer::views`] gives the invalid ones with colour a depth by the occlusion rule. A NaN
//! in the intrinsics or in a pose is an error.
//!
//! A second reference view can come from a second photograph of the same scene (for a rectified
//! stereo pair, the right image): its depth is the first view's depth forward-mapped into it with
//! a Z-test ([`crate::layer::splat`]), so the pixels of view 2 that view 1 also sees get a depth
//! and the rest (what view 1 does not see) stay uncovered. Where the data has a depth (or
//! disparity) map for the second view too (Middlebury and most multi-view data ship one per
//! view), [`DepthLayer::second_view_with_depth`] takes it: view 2's depth is then its own, and
//! what only view 2 sees (the strip beside view 1's field of view, the disocclusions) reaches
//! the renderer.
//! A layer may have more views still, each its own photograph and camera with or without its
//! own depth ([`DepthLayer::views_of`]); the renderer uses the ones nearest to each view
//! ([`crate::references`]).
//!
//! [`DepthLayer::views`] builds both views for rendering: the pixels that have colour but no
//! depth (invalid in a map, or in view 2 not seen by view 1 when its depth is carried) get one by
//! the stereo occlusion rule ([`crate::layer::occlusion`]) unless
//! [`MeshSettings::occlusion_fill`] is off, and each pixel's [`Confidence`] says where its depth
//! came from.

use std::path::Path;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Intrinsics, Pose};
use crate::error::{IbrError, Result, ensure_finite};
use crate::frame::{LayerId, NO_LAYER, ReferenceView};
use crate::io::{
    ColorImage, MapEncoding, ScalarMap, disparity_to_depth, load_color, load_scalar_map,
};
use crate::layer::occlusion::{Confidence, ConfidenceCounts, EpipolarLines, fill_occluded};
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
        if crate::references::coincident(&[self.camera, *camera]).is_some() {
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
        if crate::references::coincident(&[self.camera, *camera]).is_some() {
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

/// A reference view and how each of its pixels got its depth.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfidentView {
    /// The view, covered wherever a depth is known or inferred.
    pub view: ReferenceView,
    /// Per pixel (row-major), where its depth came from.
    pub confidence: Vec<Confidence>,
}

impl ConfidentView {
    /// How many pixels have each confidence.
    pub fn counts(&self) -> ConfidenceCounts {
        ConfidenceCounts::of(&self.confidence)
    }
}

/// The second photograph of a depth layer, for [`DepthLayer::views`].
#[derive(Clone, Copy, Debug)]
pub struct SecondView<'a> {
    /// Its colour.
    pub color: &'a ColorImage,
    /// Its camera, in the layer's frame.
    pub camera: Camera,
    /// Its own depth (camera-space Z of `camera`, same size as `color`), or `None` to carry
    /// view 1's depth into it.
    pub depth: Option<&'a ScalarMap>,
}

impl DepthLayer {
    /// The layer's reference views for rendering: view 1 (its own image) and, given `second`,
    /// view 2 with its own depth or with view 1's carried into it (as
    /// [`DepthLayer::second_view_with_depth`] and [`DepthLayer::second_view`]). With
    /// [`MeshSettings::occlusion_fill`] on, the pixels of each view that have colour and no depth
    /// then get one by the stereo occlusion rule along the epipolar lines toward the other view
    /// (the rows for a layer with one view), marked [`Confidence::Inferred`]. Fails when a view's
    /// own map has no valid depth at a pixel with colour (the layer would draw nothing there),
    /// and as the two methods above do.
    pub fn views(
        &self,
        id: LayerId,
        second: Option<SecondView<'_>>,
        mesh: &MeshSettings,
    ) -> Result<Vec<ConfidentView>> {
        self.views_of(id, second.as_slice(), mesh)
    }

    /// [`DepthLayer::views`] with any number of further views: view 1, then `others` as views
    /// 2, 3, ..., each with its own depth or view 1's carried into it. View 1's occlusion rule
    /// runs along the epipolar lines toward view 2, each other view's toward view 1. With two or
    /// more `others` the cameras are checked first
    /// ([`check_cameras`](crate::references::check_cameras): valid, no two at one centre), and
    /// an own depth map of another size than its image is an error naming the view.
    pub fn views_of(
        &self,
        id: LayerId,
        others: &[SecondView<'_>],
        mesh: &MeshSettings,
    ) -> Result<Vec<ConfidentView>> {
        mesh.validate()?;
        if others.len() >= 2 {
            let cameras: Vec<Camera> = std::iter::once(self.camera)
                .chain(others.iter().map(|s| s.camera))
                .collect();
            crate::references::check_cameras(&cameras)?;
            for (k, s) in others.iter().enumerate() {
                if let Some(d) = s.depth
                    && (d.width, d.height) != (s.color.width, s.color.height)
                {
                    return Err(IbrError::SizeMismatch {
                        what: format!("depth map of view {}", k + 2),
                        got_w: d.width,
                        got_h: d.height,
                        want_w: s.color.width,
                        want_h: s.color.height,
                    });
                }
            }
        }
        let (w, h) = (self.color.width, self.color.height);
        let mut first = self.reference_view(id)?;
        if first.frame.covered_count() == 0 {
            return Err(IbrError::Invalid(
                "view 1 has no valid depth at any pixel with colour: the layer would draw nothing"
                    .into(),
            ));
        }
        let toward = others.first().map(|s| s.camera);
        let lines1 = toward.as_ref().map_or(Some(EpipolarLines::ROWS), |c| {
            EpipolarLines::between(&self.camera, c, w, h)
        });
        let mut confidence: Vec<Confidence> = measured(&first);
        if mesh.occlusion_fill
            && let Some(lines) = lines1
        {
            infer(&mut first, &self.color, &mut confidence, lines, mesh);
        }
        let mut views = vec![ConfidentView {
            view: first,
            confidence,
        }];
        for (k, s) in others.iter().enumerate() {
            let n = k + 2;
            let (mut view, mut confidence) = match s.depth {
                Some(depth) => {
                    let v = self.second_view_with_depth(s.color, depth, &s.camera, id)?;
                    if v.frame.covered_count() == 0 {
                        return Err(IbrError::Invalid(format!(
                            "view {n} has no valid depth at any pixel with colour: its depth map \
                             holds no usable value"
                        )));
                    }
                    let c = measured(&v);
                    (v, c)
                }
                None => {
                    let v = self.second_view(s.color, &s.camera, id, mesh)?;
                    let c = measured(&v)
                        .into_iter()
                        .map(|c| match c {
                            Confidence::Measured => Confidence::Carried,
                            c => c,
                        })
                        .collect();
                    (v, c)
                }
            };
            if mesh.occlusion_fill
                && let Some(lines) =
                    EpipolarLines::between(&s.camera, &self.camera, s.color.width, s.color.height)
            {
                infer(&mut view, s.color, &mut confidence, lines, mesh);
            }
            views.push(ConfidentView { view, confidence });
        }
        Ok(views)
    }
}

/// [`Confidence::Measured`] where `view` is covered, else [`Confidence::None`].
fn measured(view: &ReferenceView) -> Vec<Confidence> {
    view.frame
        .layer
        .iter()
        .map(|&l| {
            if l == NO_LAYER {
                Confidence::None
            } else {
                Confidence::Measured
            }
        })
        .collect()
}

/// Gives the uncovered pixels of `view` that have colour in `color` a depth by the occlusion
/// rule along `lines`, covering them with their colour and marking them inferred.
fn infer(
    view: &mut ReferenceView,
    color: &ColorImage,
    confidence: &mut [Confidence],
    lines: EpipolarLines,
    mesh: &MeshSettings,
) {
    let frame = &mut view.frame;
    let (w, h) = (frame.width(), frame.height());
    let mut depth: Vec<f32> = frame
        .depth
        .iter()
        .zip(&frame.layer)
        .map(|(&z, &l)| if l == NO_LAYER { f32::INFINITY } else { z })
        .collect();
    let has_color: Vec<bool> = color.pixels.iter().map(|c| c[3] > 0).collect();
    let filled = fill_occluded(&mut depth, w, h, &has_color, lines, mesh.max_depth_ratio);
    let id = frame.layer.iter().copied().find(|&l| l != NO_LAYER);
    let Some(id) = id else { return };
    for (i, f) in filled.into_iter().enumerate() {
        if f {
            frame.color[i] = color.pixels[i];
            frame.depth[i] = depth[i];
            frame.layer[i] = id;
            confidence[i] = Confidence::Inferred;
        }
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
