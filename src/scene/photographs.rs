//! Photographs layers: two photos registered while the scene is built, and the accuracy report.

use std::path::PathBuf;
use std::time::Instant;

use glam::{DVec2, DVec3};

use crate::camera::{Camera, Intrinsics, Pose};
use crate::error::{IbrError, Result, ensure_finite};
use crate::frame::{LayerId, ReferenceView};
use crate::layer::correspondence::{CorrespondenceLayer, PairSettings};
use crate::limits::{Limits, open_regular_file};
use crate::registration::{
    CacheStatus, FocalEstimate, PairGeometry, Progress, RegistrationSettings, register_files_scoped,
};

use super::*;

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
            files: None,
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
            // Opened as a regular file only: a FIFO's `open` would block here.
            let file = match &self.files {
                Some(scope) => scope.open_resolved(&self.image1)?,
                None => open_regular_file(&self.image1, Limits::default().file_bytes)?,
            };
            let (w, h) = image::ImageReader::new(std::io::BufReader::new(file))
                .with_guessed_format()
                .map_err(|e| IbrError::io(&self.image1, e))?
                .into_dimensions()
                .map_err(|e| match e {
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
    /// [`register_files_with_limits`](crate::registration::register_files_with_limits)). The
    /// paths are used as they are (resolve them first), or read in
    /// [`PhotographsDescription::files`] when it is set, under the default [`Limits`].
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
        self.register_with(id, &Limits::default(), progress)
    }

    /// [`PhotographsDescription::register`] reading the photographs under `limits` (see
    /// [`register_files_with_limits`](crate::registration::register_files_with_limits)).
    pub fn register_with(
        &self,
        id: LayerId,
        limits: &Limits,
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
            register_files_scoped(p1, p2, &settings, limits, self.files.as_ref(), progress)
                .map_err(name_both)?;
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
