//! A layer from a reference image pair with a dense correspondence map.
//!
//! Image 1 and image 2 are seen by calibrated cameras; a correspondence map says, for each pixel
//! of image 1, where the same scene point is in image 2 (or that it is not known). With
//! `P1 = K1 [I | 0]` and `P2 = [A | a4]` relative to camera 1 (`A = K2 R K1^-1`, `a4 = K2 t`),
//! a matched pair satisfies `x2 ~ A x1 + rho a4`, and for these calibrated matrices the
//! projective depth `rho` is `1 / Z`, the inverse depth of the point in camera 1. `rho` is
//! found from the tensor's point-line form ([`projective_depth`]): with `l'` the line through `x2` perpendicular to the
//! epipolar line of `x1` (the well-conditioned choice; the epipolar line itself would give 0/0),
//! `l' . (A x1 + rho a4) = 0`. That is view independent and done once; the renderer then
//! transfers `(x1, rho)` into any view.
//!
//! Matches farther than [`PairSettings::epipolar_tolerance_px`] from their epipolar line are
//! inconsistent with the cameras and rejected, as are those that triangulate behind either
//! camera; [`CorrespondenceStats`] counts each kind. Reference view 1 is image 1 with those
//! depths; reference view 2 is image 2 with the depth of view 1 forward-mapped into it with a
//! Z-test ([`crate::layer::splat`]), so what camera 1 does not see stays uncovered.
//!
//! # Correspondence files
//!
//! Two encodings are read ([`CorrespondenceFormat`]):
//! - [`Disparity`](CorrespondenceFormat::Disparity): a one-channel map (PFM or grey PNG, see
//!   [`crate::io`]) of horizontal disparity in the Middlebury convention, `x2 = x1 - d`,
//!   `y2 = y1`; invalid disparities (`inf`, or the PNG's invalid value) are missing matches;
//! - [`Flow`](CorrespondenceFormat::Flow): a three-channel `PF` PFM holding per pixel of image 1
//!   the displacement `(dx, dy)` to its match, `x2 = x1 + (dx, dy)`, and a validity flag
//!   (the match is used where the flag is > 0.5 and both displacements are finite), the layout
//!   of KITTI's flow maps. A displacement is independent of the pixel-centre convention, which
//!   absolute coordinates would not be.

use std::path::Path;

use glam::{DMat3, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Intrinsics, Pose};
use crate::error::{IbrError, Result, ensure_finite};
use crate::frame::{LayerId, ReferenceView, check_size};
use crate::geometry::trifocal::projective_depth;
use crate::io::{
    ColorImage, FloatImage, MapEncoding, ScalarMap, load_color, load_pfm_with, load_scalar_map_with,
};
use crate::layer::splat::{MeshSettings, covered_frame, forward_depth};
use crate::limits::Limits;

/// For each pixel of image 1, the position of its match in image 2 (pixel-centre convention:
/// the centre of pixel `(i, j)` is `(i + 0.5, j + 0.5)`), or `None` where it is unknown.
#[derive(Clone, Debug, PartialEq)]
pub struct CorrespondenceMap {
    /// Width of image 1.
    pub width: u32,
    /// Height of image 1.
    pub height: u32,
    /// Row-major matches of the pixel centres of image 1.
    pub targets: Vec<Option<DVec2>>,
}

/// How a correspondence file encodes the matches (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CorrespondenceFormat {
    /// One channel of horizontal disparity: `x2 = x1 - d`, `y2 = y1`.
    Disparity,
    /// A three-channel PFM of `(dx, dy, valid)`: `x2 = x1 + (dx, dy)`.
    Flow,
}

impl CorrespondenceMap {
    /// A map from its matches; fails if the size is out of range or the count is wrong.
    pub fn new(width: u32, height: u32, targets: Vec<Option<DVec2>>) -> Result<Self> {
        check_size(width, height)?;
        if targets.len() != width as usize * height as usize {
            return Err(IbrError::Invalid(format!(
                "correspondence map of {width}x{height} needs {} entries, got {}",
                width as usize * height as usize,
                targets.len()
            )));
        }
        Ok(CorrespondenceMap {
            width,
            height,
            targets,
        })
    }

    /// Matches from a horizontal disparity map: `x2 = x1 - d`, `y2 = y1`.
    pub fn from_disparity(disparity: &ScalarMap) -> Self {
        let w = disparity.width as usize;
        let targets = disparity
            .values
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                d.is_finite()
                    .then(|| DVec2::new((i % w) as f64 + 0.5 - d as f64, (i / w) as f64 + 0.5))
            })
            .collect();
        CorrespondenceMap {
            width: disparity.width,
            height: disparity.height,
            targets,
        }
    }

    /// Matches from a three-channel `(dx, dy, valid)` image; `source` names it in errors.
    pub fn from_flow(flow: &FloatImage, source: impl AsRef<Path>) -> Result<Self> {
        if flow.channels != 3 {
            return Err(IbrError::bad_file(
                source.as_ref(),
                format!(
                    "a flow correspondence map needs 3 channels (dx, dy, valid), this one has {}",
                    flow.channels
                ),
            ));
        }
        let w = flow.width as usize;
        let targets = flow
            .data
            .chunks_exact(3)
            .enumerate()
            .map(|(i, c)| {
                (c[2] > 0.5 && c[0].is_finite() && c[1].is_finite()).then(|| {
                    DVec2::new(
                        (i % w) as f64 + 0.5 + c[0] as f64,
                        (i / w) as f64 + 0.5 + c[1] as f64,
                    )
                })
            })
            .collect();
        CorrespondenceMap::new(flow.width, flow.height, targets)
    }

    /// The map as a `(dx, dy, valid)` image, for [`crate::io::write_pfm`].
    pub fn to_flow(&self) -> FloatImage {
        let w = self.width as usize;
        let mut data = Vec::with_capacity(self.targets.len() * 3);
        for (i, t) in self.targets.iter().enumerate() {
            match t {
                Some(t) => data.extend_from_slice(&[
                    (t.x - ((i % w) as f64 + 0.5)) as f32,
                    (t.y - ((i / w) as f64 + 0.5)) as f32,
                    1.0,
                ]),
                None => data.extend_from_slice(&[0.0, 0.0, 0.0]),
            }
        }
        FloatImage {
            width: self.width,
            height: self.height,
            channels: 3,
            data,
        }
    }

    /// Reads a correspondence file in the given format (`encoding` applies to disparity maps).
    pub fn load(
        path: impl AsRef<Path>,
        format: CorrespondenceFormat,
        encoding: &MapEncoding,
    ) -> Result<Self> {
        Self::load_with(path, format, encoding, &Limits::default())
    }

    /// [`CorrespondenceMap::load`] under `limits`.
    pub fn load_with(
        path: impl AsRef<Path>,
        format: CorrespondenceFormat,
        encoding: &MapEncoding,
        limits: &Limits,
    ) -> Result<Self> {
        let path = path.as_ref();
        match format {
            CorrespondenceFormat::Disparity => Ok(Self::from_disparity(&load_scalar_map_with(
                path, encoding, limits,
            )?)),
            CorrespondenceFormat::Flow => Self::from_flow(&load_pfm_with(path, limits)?, path),
        }
    }

    /// Number of pixels with a match.
    pub fn valid_count(&self) -> usize {
        self.targets.iter().filter(|t| t.is_some()).count()
    }
}

/// Settings of the correspondence layer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[serde(default)]
pub struct PairSettings {
    /// Largest distance, in pixels of image 2, of a match from its epipolar line.
    pub epipolar_tolerance_px: f64,
    /// How view 1's depth is carried into view 2.
    pub mesh: MeshSettings,
}

impl Default for PairSettings {
    fn default() -> Self {
        PairSettings {
            epipolar_tolerance_px: 1.0,
            mesh: MeshSettings::default(),
        }
    }
}

/// What became of the entries of a correspondence map.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CorrespondenceStats {
    /// Matches turned into a depth.
    pub used: usize,
    /// Pixels without a match in the map.
    pub missing: usize,
    /// Matches farther than the tolerance from their epipolar line.
    pub off_epipolar: usize,
    /// Matches that triangulate behind a camera, at infinity, or at an epipole.
    pub behind: usize,
}

/// An image pair with the depth of image 1 recovered from dense correspondence.
#[derive(Clone, Debug, PartialEq)]
pub struct CorrespondenceLayer {
    /// Image 1 (RGBA; alpha 0 marks pixels outside the layer).
    pub image1: ColorImage,
    /// Image 2.
    pub image2: ColorImage,
    /// Camera of image 1 (in the layer's frame).
    pub camera1: Camera,
    /// Camera of image 2 (in the layer's frame).
    pub camera2: Camera,
    /// Depth of each pixel of image 1 along camera 1's Z axis, `+inf` where unknown.
    pub depth1: ScalarMap,
    /// What happened to the matches.
    pub stats: CorrespondenceStats,
    /// How view 1's depth is carried into view 2.
    pub mesh: MeshSettings,
}

/// The second camera as the first one sees it: `P2 = [A | a4]` when `P1 = K1 [I | 0]`
/// (`A = K2 R K1^-1`, `a4 = K2 t`, `(R, t)` the pose of camera 2 relative to camera 1).
pub fn relative_projection(camera1: &Camera, camera2: &Camera) -> (DMat3, DVec3) {
    let rel = camera1.relative_pose(camera2);
    let k2 = camera2.intrinsics.matrix();
    (
        k2 * rel.rotation * camera1.intrinsics.inverse_matrix(),
        k2 * rel.translation,
    )
}

/// The calibrated cameras of a pair given as `[A | a4]` relative to camera 1 (see
/// [`relative_projection`]) and both calibrations: camera 1 at the origin, camera 2 with
/// `R = K2^-1 A K1`, `t = K2^-1 a4`. Fails unless that `R` is a rotation (a projective `A`
/// carries no metric depth).
pub fn cameras_from_projection(
    k1: Intrinsics,
    k2: Intrinsics,
    a: DMat3,
    a4: DVec3,
) -> Result<(Camera, Camera)> {
    k1.validate()?;
    k2.validate()?;
    let k2inv = k2.inverse_matrix();
    let r = k2inv * a * k1.matrix();
    let pose = Pose::new(r, k2inv * a4);
    pose.validate().map_err(|e| match e {
        IbrError::NonFinite(_) => IbrError::NonFinite("the pair's projection matrix [A | a4]".into()),
        _ => IbrError::Invalid(
            "K2^-1 A K1 is not a rotation: the pair's [A | a4] is not Euclidean for these intrinsics".into(),
        ),
    })?;
    Ok((Camera::new(k1, Pose::IDENTITY), Camera::new(k2, pose)))
}

impl CorrespondenceLayer {
    /// Recovers the depth of image 1 from the matches and the two cameras.
    pub fn new(
        image1: ColorImage,
        image2: ColorImage,
        matches: &CorrespondenceMap,
        camera1: Camera,
        camera2: Camera,
        settings: &PairSettings,
    ) -> Result<Self> {
        camera1.validate()?;
        camera2.validate()?;
        settings.mesh.validate()?;
        ensure_finite("epipolar tolerance", &[settings.epipolar_tolerance_px])?;
        if settings.epipolar_tolerance_px < 0.0 {
            return Err(IbrError::Invalid(format!(
                "epipolar tolerance must not be negative, got {}",
                settings.epipolar_tolerance_px
            )));
        }
        if (matches.width, matches.height) != (image1.width, image1.height) {
            return Err(IbrError::SizeMismatch {
                what: "correspondence map".into(),
                got_w: matches.width,
                got_h: matches.height,
                want_w: image1.width,
                want_h: image1.height,
            });
        }
        let (a, a4) = relative_projection(&camera1, &camera2);
        // a4 is K2 t: zero exactly when the centres coincide and no depth can be triangulated.
        if camera1.relative_pose(&camera2).translation.length()
            < 1e-12 * (1.0 + camera1.center().length())
        {
            return Err(IbrError::Degenerate(
                "the two cameras of the pair share a centre: matches give no depth".into(),
            ));
        }
        let rel = camera1.relative_pose(&camera2);
        let w = image1.width as usize;
        let mut stats = CorrespondenceStats::default();
        let mut depth = vec![f32::INFINITY; matches.targets.len()];
        for (i, t) in matches.targets.iter().enumerate() {
            let Some(x2) = *t else {
                stats.missing += 1;
                continue;
            };
            let x1 = DVec3::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5, 1.0);
            let ax1 = a * x1;
            let epi = a4.cross(ax1);
            let norm = epi.truncate().length();
            if !(norm > 0.0) {
                // x1 maps onto the epipole: no epipolar line, no depth.
                stats.behind += 1;
                continue;
            }
            let dist = epi.dot(x2.extend(1.0)).abs() / norm;
            if dist.is_nan() || dist > settings.epipolar_tolerance_px {
                stats.off_epipolar += 1;
                continue;
            }
            let z = projective_depth(&a, &a4, x1.truncate(), x2).map(|rho| 1.0 / rho);
            let in_front = |z: f64| {
                let ray = camera1.intrinsics.inverse_matrix() * x1;
                z.is_finite() && z > 0.0 && rel.transform_point(ray * z).z > 0.0
            };
            match z {
                Some(z) if in_front(z) => {
                    depth[i] = z as f32;
                    stats.used += 1;
                }
                _ => stats.behind += 1,
            }
        }
        let depth1 = ScalarMap::new(image1.width, image1.height, depth)?;
        Ok(CorrespondenceLayer {
            image1,
            image2,
            camera1,
            camera2,
            depth1,
            stats,
            mesh: settings.mesh,
        })
    }

    /// Reads the two images and the correspondence file; a size mismatch between image 1 and the
    /// map names both files.
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        image1: impl AsRef<Path>,
        image2: impl AsRef<Path>,
        correspondence: impl AsRef<Path>,
        format: CorrespondenceFormat,
        encoding: &MapEncoding,
        camera1: Camera,
        camera2: Camera,
        settings: &PairSettings,
    ) -> Result<Self> {
        let (p1, p2, pc) = (image1.as_ref(), image2.as_ref(), correspondence.as_ref());
        camera1.validate()?;
        camera2.validate()?;
        let img1 = load_color(p1)?;
        let img2 = load_color(p2)?;
        let map = CorrespondenceMap::load(pc, format, encoding)?;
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
        CorrespondenceLayer::new(img1, img2, &map, camera1, camera2, settings)
    }

    /// Reference view 1: image 1 with the recovered depths, covered pixels tagged `id`.
    pub fn first_view(&self, id: LayerId) -> Result<ReferenceView> {
        ReferenceView::new(
            self.camera1,
            covered_frame(&self.image1, &self.depth1.values, id)?,
        )
    }

    /// Reference view 2: image 2 with view 1's depths forward-mapped into it (Z-test).
    pub fn second_view(&self, id: LayerId) -> Result<ReferenceView> {
        let (w, h) = (self.image2.width, self.image2.height);
        let depth2 = forward_depth(
            &self.camera1,
            &self.image1,
            &self.depth1.values,
            &self.camera2,
            w,
            h,
            &self.mesh,
        )?;
        ReferenceView::new(self.camera2, covered_frame(&self.image2, &depth2, id)?)
    }

    /// Both reference views.
    pub fn reference_views(&self, id: LayerId) -> Result<[ReferenceView; 2]> {
        Ok([self.first_view(id)?, self.second_view(id)?])
    }
}
