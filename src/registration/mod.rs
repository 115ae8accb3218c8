//! Image layers from two photographs with no ground truth: the paper's steps 1(a) to 1(c).
//!
//! 0. *Match distinct corners* ([`SparseSettings`]): Shi–Tomasi corners with sub-pixel refinement,
//!    normalised cross-correlation with mutual and ratio checks, RANSAC `F`, guided matching.
//!    These matches reach any distance and ignore repeats of a pattern, which coarse-to-fine
//!    flow cannot; where they give a geometry they start the dense stage.
//! 1. *Register* the images by hierarchical spline-based registration (Szeliski & Coughlan
//!    1994, [`flow`]): a dense motion field in both directions, coarse to fine (the coarsest
//!    level started from the sparse matches, or else from a global translation search), with a
//!    robust data term, a per-pixel confidence and a left-right consistency check that marks
//!    occluded or unreliable pixels.
//! 2. *Recover the epipolar geometry and the focal length* ([`pair`]): RANSAC + normalized
//!    8-point on confident samples of the flow, kept when the sparse inliers agree with it;
//!    otherwise `F` of the sparse inliers together with the flow samples on their epipolar
//!    lines ([`FundamentalSource`]). Checks refuse geometry the matches do not determine; the
//!    focal length comes from Kruppa's equations refined on the reprojection error (or a clear
//!    [`FocalEstimate::NotRecoverable`] for rectified and near-parallel pairs), then the
//!    relative pose.
//! 3. Optionally *register again along the epipolar lines*
//!    ([`GeometrySettings::epipolar_pass`]): one unknown per pixel instead of two, so no match
//!    drifts off its line.
//! 4. The trilinear tensor of the pair ([`PairGeometry::tensor`]) and the
//!    [`CorrespondenceMap`] the correspondence layer turns into depth
//!    ([`PairRegistration::layer`]); unreliable pixels are holes (`None`).
//!
//! # Accuracy
//!
//! `tests/inputs/registration.rs` measures it against ground truth and prints the figures:
//! `motorcycle_disparity_and_view_synthesis_against_ground_truth` (Middlebury's disparity, and
//! the right view synthesised from the recovered correspondence against the one from the ground
//! truth), `leuven_focal_length_pose_and_f_against_the_calibration` (focal length, pose and `F`
//! against OpenCV's calibration and SIFT inliers),
//! `chessboard_stereo_pair_f_and_pose_against_the_calibration` and the ignored
//! `chessboard_set_each_pair_is_refused_or_near_the_reference` (a repetitive board: a pair is
//! registered near the reference or refused with an error, never a wrong geometry). A rectified
//! or near-parallel pair reports its focal length as [`FocalEstimate::NotRecoverable`]. The
//! speed is `benches/registration.rs`; past figures are in `docs/measurements.md`.
//!
//! [`register_pair`] runs it all on two images; [`cache::register_files`] does it for two files
//! and keeps the result next to them, keyed by the bytes of both images and the settings, so
//! that a second run loads it at once.
//!
//! ```no_run
//! use bevy_layered_ibr::io::load_color;
//! use bevy_layered_ibr::registration::{RegistrationSettings, register_pair};
//!
//! let a = load_color("assets/motorcycle/left.png").unwrap();
//! let b = load_color("assets/motorcycle/right.png").unwrap();
//! let r = register_pair(&a, &b, &RegistrationSettings::default()).unwrap();
//! println!("F = {:?}, focal: {:?}", r.geometry.fundamental, r.geometry.focal);
//! let layer = r.layer(a, b, &Default::default()).unwrap();
//! # let _ = layer;
//! ```

pub mod cache;
pub(crate) mod epipolar;
pub mod evaluate;
pub mod flow;
pub(crate) mod image;
pub mod pair;
pub(crate) mod solve;
pub(crate) mod sparse;
pub(crate) mod spline;
pub mod undistort;

use std::time::Instant;

use glam::DVec2;
use serde::{Deserialize, Serialize};

pub(crate) use cache::register_files_scoped;
pub use cache::{
    CacheStatus, register_files, register_files_with_limits, register_files_with_progress,
};
pub use flow::{FlowField, FlowSettings, LevelTiming};
pub use pair::{FocalEstimate, FundamentalSource, GeometrySettings, PairGeometry};
pub use solve::Robust;
pub use sparse::{SparseSettings, SparseStats};

use crate::camera::{Camera, Pose};
use crate::error::{IbrError, Result};
use crate::geometry::fundamental_from_relative_pose;
use crate::io::ColorImage;
use crate::layer::correspondence::{CorrespondenceLayer, CorrespondenceMap, PairSettings};
use image::Gray;

/// Smallest side of an image the registration accepts, pixels.
pub const MIN_SIZE: u32 = 32;

/// Everything the registration of a pair can be told.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegistrationSettings {
    /// The dense registration.
    pub flow: FlowSettings,
    /// The geometry recovered from it.
    pub geometry: GeometrySettings,
    /// The sparse stage (corners and their matches) that seeds the dense registration.
    pub sparse: SparseSettings,
}

impl RegistrationSettings {
    /// Fails with [`IbrError::Invalid`] naming the first parameter out of range.
    pub fn validate(&self) -> Result<()> {
        self.flow.validate()?;
        self.geometry.validate()?;
        self.sparse.validate()
    }
}

/// Dense flow in both directions.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowRegistration {
    /// Image 1 to image 2.
    pub forward: FlowField,
    /// Image 2 to image 1.
    pub backward: FlowField,
    /// Time and work per pass and pyramid level, coarsest first.
    pub timings: Vec<LevelTiming>,
}

/// The registration of an image pair and the geometry recovered from it.
#[derive(Clone, Debug, PartialEq)]
pub struct PairRegistration {
    /// Dense flow (after the epipolar pass when it ran) in both directions.
    pub flow: FlowRegistration,
    /// Epipolar geometry, focal length and pose.
    pub geometry: PairGeometry,
    /// Per pixel of image 1, its match in image 2 where the flow is reliable, else `None`.
    pub correspondence: CorrespondenceMap,
    /// Wall time of the whole registration, seconds.
    pub seconds: f64,
}

impl PairRegistration {
    /// Camera 1 at the origin and camera 2 at the recovered pose (baseline of unit length).
    pub fn cameras(&self) -> (Camera, Camera) {
        (
            Camera::new(self.geometry.intrinsics1, Pose::IDENTITY),
            Camera::new(self.geometry.intrinsics2, self.geometry.pose),
        )
    }

    /// The correspondence layer of the pair (depth of image 1 from the matches and the
    /// recovered cameras), ready for [`CorrespondenceLayer::reference_views`].
    pub fn layer(
        &self,
        image1: ColorImage,
        image2: ColorImage,
        settings: &PairSettings,
    ) -> Result<CorrespondenceLayer> {
        let (c1, c2) = self.cameras();
        CorrespondenceLayer::new(image1, image2, &self.correspondence, c1, c2, settings)
    }

    /// The horizontal disparity of each pixel of image 1 (`x1 - x2`, Middlebury's sign), `NaN`
    /// where the match is unreliable.
    pub fn disparity(&self) -> Vec<f32> {
        let f = &self.flow.forward;
        f.flow
            .iter()
            .zip(&f.valid)
            .map(|(u, v)| if *v { -u[0] } else { f32::NAN })
            .collect()
    }
}

fn check_images(a: &ColorImage, b: &ColorImage) -> Result<()> {
    if (a.width, a.height) != (b.width, b.height) {
        return Err(IbrError::SizeMismatch {
            what: "image 2 of the registered pair (both photos must have one size: the focal \
                   length is recovered for one camera)"
                .into(),
            got_w: b.width,
            got_h: b.height,
            want_w: a.width,
            want_h: a.height,
        });
    }
    if a.width.min(a.height) < MIN_SIZE {
        return Err(IbrError::Invalid(format!(
            "images of {}x{} are too small to register (at least {MIN_SIZE} px a side)",
            a.width, a.height
        )));
    }
    Ok(())
}

/// Registers two images with free 2-D motion in both directions (no epipolar geometry).
///
/// Errors: [`IbrError::SizeMismatch`] for images of different sizes, [`IbrError::Invalid`] for
/// images under [`MIN_SIZE`] or bad settings.
pub fn register_flow(a: &ColorImage, b: &ColorImage, s: &FlowSettings) -> Result<FlowRegistration> {
    s.validate()?;
    check_images(a, b)?;
    let pyr = flow::Pyramids::new(&Gray::from_color(a), &Gray::from_color(b), s);
    let grids = flow::register_flows(&pyr, s, &|_| ());
    let (forward, backward) = flow::fields(&pyr, &grids.forward, &grids.backward, s);
    Ok(FlowRegistration {
        forward,
        backward,
        timings: grids.timings,
    })
}

/// The correspondence map of a flow field: `x2 = x1 + flow` where valid.
pub fn correspondence_map(f: &FlowField) -> Result<CorrespondenceMap> {
    let w = f.width;
    let targets = f
        .flow
        .iter()
        .zip(&f.valid)
        .enumerate()
        .map(|(i, (u, v))| {
            v.then(|| {
                DVec2::new(
                    (i % w) as f64 + 0.5 + u[0] as f64,
                    (i / w) as f64 + 0.5 + u[1] as f64,
                )
            })
        })
        .collect();
    CorrespondenceMap::new(f.width as u32, f.height as u32, targets)
}

/// Registers an image pair and recovers its geometry: steps 1 to 4 of the module docs.
///
/// Errors: [`IbrError::SizeMismatch`] (different sizes), [`IbrError::Invalid`] (too small, bad
/// settings), [`IbrError::Degenerate`] when the pair does not determine an epipolar geometry
/// (textureless, identical, non-overlapping images, a plane or a pure rotation, too few
/// consistent matches); the message says which.
pub fn register_pair(
    image1: &ColorImage,
    image2: &ColorImage,
    settings: &RegistrationSettings,
) -> Result<PairRegistration> {
    register_pair_with_progress(image1, image2, settings, &|_| ())
}

/// Where a registration is, for [`register_pair_with_progress`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stage {
    /// A pyramid level of the free-motion pass is done (0 is full resolution).
    Free {
        /// The level.
        level: usize,
    },
    /// `F`, focal length and pose are known.
    Geometry,
    /// A level of the pass along the epipolar lines is done.
    Epipolar {
        /// The level.
        level: usize,
    },
    /// Finished.
    Done,
}

/// A progress report: the stage just finished and the estimated share of the work done.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    /// What was just finished.
    pub stage: Stage,
    /// Estimated share of the whole registration done, `0..=1` (by pixel counts of the levels).
    pub fraction: f32,
}

/// The share of a pass's work that levels `level..` (coarser ones included) represent, from
/// pixel counts (each level has a quarter of the pixels of the one below).
fn level_share(level: usize, levels: usize) -> f32 {
    let w = |l: usize| 0.25f32.powi(l as i32);
    let total: f32 = (0..levels).map(w).sum();
    (level..levels).map(w).sum::<f32>() / total.max(1e-6)
}

/// [`register_pair`], calling `progress` on the calling thread after every pyramid level and
/// stage (for a progress bar of a background task).
pub fn register_pair_with_progress(
    image1: &ColorImage,
    image2: &ColorImage,
    settings: &RegistrationSettings,
    progress: &dyn Fn(Progress),
) -> Result<PairRegistration> {
    settings.validate()?;
    check_images(image1, image2)?;
    let start = Instant::now();
    let fs = &settings.flow;
    let gs = &settings.geometry;
    let (g1, g2) = (Gray::from_color(image1), Gray::from_color(image2));
    // The sparse stage: when it finds a geometry its matches start the dense registration;
    // when it does not (too few distinct corners) the dense stage runs on its own.
    let sparse_start = Instant::now();
    let sparse = if settings.sparse.enabled {
        sparse::sparse_matches(&g1, &g2, &settings.sparse).ok()
    } else {
        None
    };
    let sparse_timing = sparse.as_ref().map(|m| LevelTiming {
        pass: 2,
        level: 0,
        width: g1.width,
        height: g1.height,
        control_points: m.stats.corners[0],
        seconds: sparse_start.elapsed().as_secs_f64(),
        accepted: m.stats.guided_inliers,
        cost_per_pixel: m.stats.sampson_rms,
    });
    let sparse_back = sparse.as_ref().map(|s| s.reversed());
    let pyr = flow::Pyramids::new(&g1, &g2, fs);
    let levels = pyr.levels();
    let epi_levels = if settings.geometry.epipolar_pass {
        settings.geometry.epipolar_levels.clamp(1, levels)
    } else {
        0
    };
    // Free pass, geometry and epipolar pass weighted by their rough cost.
    let (w_free, w_geo) = if epi_levels > 0 {
        (0.45, 0.05)
    } else {
        (0.9, 0.1)
    };
    let seed_fwd = |p: DVec2| {
        sparse
            .as_ref()
            .map_or(DVec2::ZERO, |m| m.displacement_at(p))
    };
    let seed_bwd = |p: DVec2| {
        sparse_back
            .as_ref()
            .map_or(DVec2::ZERO, |m| m.displacement_at(p))
    };
    let seeds: Option<(flow::Seed, flow::Seed)> = sparse
        .as_ref()
        .map(|_| (&seed_fwd as flow::Seed, &seed_bwd as flow::Seed));
    let grids = flow::register_flows_seeded(&pyr, fs, seeds, &|level| {
        progress(Progress {
            stage: Stage::Free { level },
            fraction: w_free * level_share(level, levels),
        })
    });
    let (mut forward, mut backward) = flow::fields(&pyr, &grids.forward, &grids.backward, fs);
    let mut timings: Vec<LevelTiming> = sparse_timing.into_iter().collect();
    timings.extend(grids.timings);
    let (f, inliers, st, source) =
        pair::fundamental_from_flow_and_sparse(&forward, sparse.as_ref(), gs)?;
    let (e1, e2) = crate::geometry::epipoles(&f)?;
    let size = (image1.width, image1.height);
    let (focal, k1, k2, pose) = pair::calibrate(&f, &inliers, size, size, gs)?;
    // The cameras' own F (the pose is the Euclidean fit to the matches): matches constrained to
    // its lines are exactly consistent with the cameras the correspondence layer uses.
    let f_cam = fundamental_from_relative_pose(&k1.matrix(), &k2.matrix(), &pose)?;
    progress(Progress {
        stage: Stage::Geometry,
        fraction: w_free + w_geo,
    });
    if gs.epipolar_pass {
        let (a, b, t) = epipolar::refine_along_lines(
            &pyr,
            &f_cam,
            &forward,
            &backward,
            (gs.epipolar_levels, gs.search_radius),
            fs,
            &|level| {
                progress(Progress {
                    stage: Stage::Epipolar { level },
                    fraction: w_free + w_geo + 0.5 * level_share(level, epi_levels),
                })
            },
        );
        forward = a;
        backward = b;
        timings.extend(t);
    }
    let correspondence = correspondence_map(&forward)?;
    progress(Progress {
        stage: Stage::Done,
        fraction: 1.0,
    });
    Ok(PairRegistration {
        flow: FlowRegistration {
            forward,
            backward,
            timings,
        },
        geometry: PairGeometry {
            fundamental: f,
            camera_fundamental: f_cam,
            samples: st[0] as usize,
            inliers: st[1] as usize,
            sampson_rms: st[2],
            homography_share: st[3],
            split_half_px: st[4],
            epipole1: e1,
            epipole2: e2,
            sparse: sparse.map(|m| m.stats),
            fundamental_source: source,
            focal,
            intrinsics1: k1,
            intrinsics2: k2,
            pose,
        },
        correspondence,
        seconds: start.elapsed().as_secs_f64(),
    })
}
