//! Where a layer sits in the environment: a similarity transform relative to the background.
//!
//! The background's first reference camera defines the environment frame. A layer brings its own
//! reference views, seen by cameras in the layer's own frame; the user places the layer with a
//! rotation, a translation and a uniform scale (paper: "the input layer can be interactively
//! scaled, rotated, and translated relative to the other layers").
//!
//! A similarity does not need the layer's pixels to be touched: a layer point `X_l` lands at
//! `X_w = s R X_l + t`, and the layer camera `X_c = R_l X_l + t_l` sees it at
//! `s X_c = (R_l R^T) X_w + (s t_l - R_l R^T t)`. So the placed view is the same image seen by a
//! camera with that pose, with every depth multiplied by `s`.

use glam::{DMat3, DQuat, DVec3};

use crate::camera::{Camera, Pose};
use crate::error::{IbrError, Result, ensure_finite};
use crate::frame::ReferenceView;

/// A layer's pose relative to the background: `X_background = scale * rotation * X_layer +
/// translation`, in the vision axes of the background's first reference camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    /// Rotation of the layer.
    pub rotation: DMat3,
    /// Translation of the layer, in the background's units.
    pub translation: DVec3,
    /// Uniform scale; must be positive.
    pub scale: f64,
}

impl Default for Placement {
    fn default() -> Self {
        Placement::IDENTITY
    }
}

impl Placement {
    /// The layer where its own cameras say it is.
    pub const IDENTITY: Placement = Placement {
        rotation: DMat3::IDENTITY,
        translation: DVec3::ZERO,
        scale: 1.0,
    };

    /// A placement from a rotation, a translation and a scale.
    pub fn new(rotation: DQuat, translation: DVec3, scale: f64) -> Self {
        Placement {
            rotation: DMat3::from_quat(rotation),
            translation,
            scale,
        }
    }

    /// Fails unless every number is finite, the rotation is proper and the scale is positive.
    pub fn validate(&self) -> Result<()> {
        ensure_finite("layer placement scale", &[self.scale])?;
        if self.scale <= 0.0 {
            return Err(IbrError::Invalid(format!(
                "layer scale must be positive, got {}",
                self.scale
            )));
        }
        Pose::new(self.rotation, self.translation).validate()
    }

    /// Maps a point of the layer's frame into the environment.
    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.scale * (self.rotation * p) + self.translation
    }

    /// The camera that sees the placed layer as `camera` saw the unplaced one (depths scale by
    /// [`Placement::scale`]).
    pub fn place_camera(&self, camera: &Camera) -> Camera {
        let rl = camera.pose.rotation;
        let r = rl * self.rotation.transpose();
        let t = self.scale * camera.pose.translation - r * self.translation;
        Camera::new(camera.intrinsics, Pose::new(r, t))
    }

    /// The reference view of the placed layer: same pixels, moved camera, scaled depths.
    pub fn place_view(&self, view: &ReferenceView) -> Result<ReferenceView> {
        self.validate()?;
        let mut frame = view.frame.clone();
        if self.scale != 1.0 {
            let s = self.scale as f32;
            frame.depth.iter_mut().for_each(|d| *d *= s);
        }
        ReferenceView::new(self.place_camera(&view.camera), frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, rotation};
    use glam::DVec2;

    #[test]
    fn placed_camera_sees_the_moved_point_where_the_original_saw_the_original() {
        let cam = Camera::new(
            Intrinsics::new(400.0, DVec2::new(160.0, 120.0)),
            Pose::new(
                rotation(DVec3::new(0.1, 1.0, 0.2), 0.3),
                DVec3::new(0.2, -0.1, 0.5),
            ),
        );
        let p = Placement {
            rotation: rotation(DVec3::new(1.0, 0.3, -0.2), 0.7),
            translation: DVec3::new(0.5, -1.0, 2.0),
            scale: 1.7,
        };
        let placed = p.place_camera(&cam);
        for x in [DVec3::new(0.1, 0.2, 5.0), DVec3::new(-1.0, 0.4, 3.0)] {
            let a = cam.project(x).unwrap();
            let b = placed.project(p.transform_point(x)).unwrap();
            assert!((a - b).length() < 1e-9, "{a} vs {b}");
            let ratio = placed.depth_of(p.transform_point(x)) / cam.depth_of(x);
            assert!((ratio - 1.7).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_placements_are_rejected() {
        let mut p = Placement::IDENTITY;
        p.scale = 0.0;
        assert!(p.validate().is_err());
        p.scale = -1.0;
        assert!(p.validate().is_err());
        p.scale = 1.0;
        p.translation.x = f64::NAN;
        assert!(matches!(p.validate(), Err(IbrError::NonFinite(_))));
    }
}
