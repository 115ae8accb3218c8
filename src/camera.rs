//! Pinhole cameras in the vision convention, and the one conversion from Bevy's axes.
//!
//! Conventions (the same everywhere in the crate):
//! - pixel `(x, y)`: x right, y down; the centre of pixel `(i, j)` is `(i + 0.5, j + 0.5)`;
//! - a camera looks along its +Z axis with y down; a world point `X` projects to
//!   `x ~ K (R X + t)`, where [`Pose`] holds `R` and `t` (world to camera);
//! - depth is the camera-space Z of the view it is stored for.
//!
//! Bevy's cameras look along -Z with y up. [`BEVY_TO_VISION`] (`diag(1, -1, -1)`) is the only
//! place that difference is spelled out; [`Pose::from_bevy_camera`] and
//! [`Pose::from_bevy_object`] are the only functions that apply it.

use glam::{DMat3, DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::error::{IbrError, Result, ensure_finite};

/// The change of axes between Bevy (y up, looking along -Z) and the vision convention
/// (y down, looking along +Z). It is its own inverse.
pub const BEVY_TO_VISION: DMat3 = DMat3::from_diagonal(DVec3::new(1.0, -1.0, -1.0));

/// Intrinsic parameters of a pinhole camera.
///
/// `K = [[f, skew, cx], [0, aspect * f, cy], [0, 0, 1]]`, in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, in pixels.
    pub focal: f64,
    /// Ratio of the focal length along y to the one along x (1 for square pixels).
    #[serde(default = "one")]
    pub aspect: f64,
    /// Skew between the image axes (0 for a rectangular sensor).
    #[serde(default)]
    pub skew: f64,
    /// Principal point, in pixels (pixel-centre convention: the image centre of a W x H image is
    /// `(W / 2, H / 2)`).
    pub principal: DVec2,
}

fn one() -> f64 {
    1.0
}

impl Intrinsics {
    /// Square pixels, no skew.
    pub fn new(focal: f64, principal: DVec2) -> Self {
        Intrinsics {
            focal,
            aspect: 1.0,
            skew: 0.0,
            principal,
        }
    }

    /// Square pixels, no skew, principal point at the centre of a `width` x `height` image, and
    /// the focal length that gives the horizontal field of view `fov_x` (radians).
    pub fn from_fov(fov_x: f64, width: u32, height: u32) -> Self {
        let focal = 0.5 * width as f64 / (0.5 * fov_x).tan();
        Intrinsics::new(focal, DVec2::new(width as f64 * 0.5, height as f64 * 0.5))
    }

    /// The calibration matrix K.
    pub fn matrix(&self) -> DMat3 {
        // glam matrices are column-major: columns are given one after the other.
        DMat3::from_cols(
            DVec3::new(self.focal, 0.0, 0.0),
            DVec3::new(self.skew, self.aspect * self.focal, 0.0),
            DVec3::new(self.principal.x, self.principal.y, 1.0),
        )
    }

    /// K^-1, in closed form.
    pub fn inverse_matrix(&self) -> DMat3 {
        let fx = self.focal;
        let fy = self.aspect * self.focal;
        let s = self.skew;
        let (cx, cy) = (self.principal.x, self.principal.y);
        DMat3::from_cols(
            DVec3::new(1.0 / fx, 0.0, 0.0),
            DVec3::new(-s / (fx * fy), 1.0 / fy, 0.0),
            DVec3::new((s * cy - cx * fy) / (fx * fy), -cy / fy, 1.0),
        )
    }

    /// Reads intrinsics back from an upper-triangular K (scaled so that `K[2][2] = 1`).
    pub fn from_matrix(k: DMat3) -> Result<Self> {
        let k22 = k.z_axis.z;
        if !k22.is_finite() || k22.abs() < 1e-12 {
            return Err(IbrError::Degenerate(
                "calibration matrix has K[2][2] = 0".into(),
            ));
        }
        let k = k * (1.0 / k22);
        if k.x_axis.y.abs() > 1e-9 * k.x_axis.x.abs() || k.x_axis.z != 0.0 || k.y_axis.z != 0.0 {
            return Err(IbrError::Invalid(
                "calibration matrix is not upper triangular".into(),
            ));
        }
        let i = Intrinsics {
            focal: k.x_axis.x,
            aspect: k.y_axis.y / k.x_axis.x,
            skew: k.y_axis.x,
            principal: DVec2::new(k.z_axis.x, k.z_axis.y),
        };
        i.validate()?;
        Ok(i)
    }

    /// Fails unless every parameter is finite and the focal lengths are positive.
    pub fn validate(&self) -> Result<()> {
        ensure_finite(
            "camera intrinsics",
            &[
                self.focal,
                self.aspect,
                self.skew,
                self.principal.x,
                self.principal.y,
            ],
        )?;
        if self.focal <= 0.0 || self.aspect <= 0.0 {
            return Err(IbrError::Invalid(format!(
                "focal length must be positive (focal {}, aspect {})",
                self.focal, self.aspect
            )));
        }
        Ok(())
    }

    /// The same camera for an image resized by `sx` horizontally and `sy` vertically (the
    /// pixel-centre convention makes this a pure scaling of K's first two rows).
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        Intrinsics {
            focal: self.focal * sx,
            aspect: self.aspect * sy / sx,
            skew: self.skew * sx,
            principal: DVec2::new(self.principal.x * sx, self.principal.y * sy),
        }
    }
}

/// A rigid transform from world to camera coordinates: `X_cam = R X_world + t`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Rotation, world to camera.
    pub rotation: DMat3,
    /// Translation, world to camera (the world origin in camera coordinates).
    pub translation: DVec3,
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

impl Pose {
    /// The camera at the world origin with the world's axes.
    pub const IDENTITY: Pose = Pose {
        rotation: DMat3::IDENTITY,
        translation: DVec3::ZERO,
    };

    /// A pose from its rotation and translation (world to camera).
    pub fn new(rotation: DMat3, translation: DVec3) -> Self {
        Pose {
            rotation,
            translation,
        }
    }

    /// The pose of a camera whose centre is `center` and whose camera-to-world rotation is
    /// `orientation` (both in the world frame, vision axes).
    pub fn from_center(orientation: DMat3, center: DVec3) -> Self {
        let r = orientation.transpose();
        Pose {
            rotation: r,
            translation: -(r * center),
        }
    }

    /// A camera at `eye` looking at `target`, with `down` the world direction that should appear
    /// downward in the image (vision convention: +y is down).
    pub fn look_at(eye: DVec3, target: DVec3, down: DVec3) -> Result<Self> {
        let z = (target - eye).normalize_or_zero();
        let x = down.cross(z).normalize_or_zero();
        if z == DVec3::ZERO || x == DVec3::ZERO {
            return Err(IbrError::Degenerate(
                "look_at: eye equals target, or the view direction is parallel to `down`".into(),
            ));
        }
        let y = z.cross(x);
        Ok(Pose::from_center(DMat3::from_cols(x, y, z), eye))
    }

    /// Converts a Bevy camera's global transform (camera to world, Bevy axes: y up, looking along
    /// -Z) into a vision pose in the same world frame.
    pub fn from_bevy_camera(rotation: DQuat, translation: DVec3) -> Self {
        // Camera-to-world in vision axes is R_bevy * S: the camera's own axes are flipped, the
        // world's are not.
        let cam_to_world = DMat3::from_quat(rotation) * BEVY_TO_VISION;
        Pose::from_center(cam_to_world, translation)
    }

    /// Converts an object transform expressed in a Bevy frame (y up, -Z forward) into the same
    /// rigid motion expressed in that frame's vision axes (y down, +Z forward): `S M S`.
    /// The result maps object points to frame points (`X_frame = R X_obj + t`).
    pub fn from_bevy_object(rotation: DQuat, translation: DVec3) -> Self {
        let s = BEVY_TO_VISION;
        Pose {
            rotation: s * DMat3::from_quat(rotation) * s,
            translation: s * translation,
        }
    }

    /// The inverse motion.
    pub fn inverse(&self) -> Pose {
        let rt = self.rotation.transpose();
        Pose {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// Applies the motion to a point.
    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }

    /// The camera centre in world coordinates, `-R^T t`.
    pub fn center(&self) -> DVec3 {
        -(self.rotation.transpose() * self.translation)
    }

    /// Fails unless the pose is finite and its rotation is orthonormal with determinant +1.
    pub fn validate(&self) -> Result<()> {
        let r = self.rotation;
        ensure_finite(
            "pose",
            &[
                r.x_axis.x,
                r.x_axis.y,
                r.x_axis.z,
                r.y_axis.x,
                r.y_axis.y,
                r.y_axis.z,
                r.z_axis.x,
                r.z_axis.y,
                r.z_axis.z,
                self.translation.x,
                self.translation.y,
                self.translation.z,
            ],
        )?;
        let err = (r.transpose() * r - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .map(|v| v.abs())
            .fold(0.0, f64::max);
        if err > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
            return Err(IbrError::Invalid(
                "pose rotation is not a proper rotation matrix".into(),
            ));
        }
        Ok(())
    }
}

/// A calibrated pinhole camera: intrinsics and pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Intrinsic parameters.
    pub intrinsics: Intrinsics,
    /// World-to-camera pose.
    #[serde(default)]
    pub pose: Pose,
}

impl Camera {
    /// A camera from its intrinsics and pose.
    pub fn new(intrinsics: Intrinsics, pose: Pose) -> Self {
        Camera { intrinsics, pose }
    }

    /// Fails unless intrinsics and pose are valid.
    pub fn validate(&self) -> Result<()> {
        self.intrinsics.validate()?;
        self.pose.validate()
    }

    /// The 3x4 projection matrix `K [R | t]`, as its left 3x3 block and last column.
    pub fn projection(&self) -> (DMat3, DVec3) {
        let k = self.intrinsics.matrix();
        (k * self.pose.rotation, k * self.pose.translation)
    }

    /// Homogeneous image point `K (R X + t)`; its third coordinate is the depth of `X`.
    pub fn project_homogeneous(&self, world: DVec3) -> DVec3 {
        self.intrinsics.matrix() * self.pose.transform_point(world)
    }

    /// The pixel a world point projects to, or `None` if it is not in front of the camera.
    pub fn project(&self, world: DVec3) -> Option<DVec2> {
        let h = self.project_homogeneous(world);
        (h.z > 0.0).then(|| DVec2::new(h.x / h.z, h.y / h.z))
    }

    /// The depth (camera-space Z) of a world point.
    pub fn depth_of(&self, world: DVec3) -> f64 {
        self.pose.transform_point(world).z
    }

    /// The world point seen at `pixel` with camera-space depth `depth`.
    pub fn back_project(&self, pixel: DVec2, depth: f64) -> DVec3 {
        let ray = self.intrinsics.inverse_matrix() * DVec3::new(pixel.x, pixel.y, 1.0);
        self.pose.inverse().transform_point(ray * depth)
    }

    /// The camera centre in world coordinates.
    pub fn center(&self) -> DVec3 {
        self.pose.center()
    }

    /// The pose of `other` relative to this camera: maps this camera's coordinates to `other`'s.
    pub fn relative_pose(&self, other: &Camera) -> Pose {
        other.pose.compose(&self.pose.inverse())
    }

    /// The same camera with the world moved by `motion` (world-to-world): a point `X` of the new
    /// world is `motion` applied to a point of the old one.
    pub fn with_world_motion(&self, motion: &Pose) -> Camera {
        Camera {
            intrinsics: self.intrinsics,
            pose: self.pose.compose(&motion.inverse()),
        }
    }
}

/// Rotation about `axis` (need not be unit) by `angle` radians.
pub fn rotation(axis: DVec3, angle: f64) -> DMat3 {
    DMat3::from_axis_angle(axis.normalize_or(DVec3::Z), angle)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        let k = Intrinsics {
            focal: 500.0,
            aspect: 1.1,
            skew: 0.3,
            principal: DVec2::new(160.5, 120.0),
        };
        let pose = Pose::new(
            rotation(DVec3::new(0.2, 1.0, -0.3), 0.4),
            DVec3::new(0.3, -0.2, 1.5),
        );
        Camera::new(k, pose)
    }

    #[test]
    fn inverse_intrinsics_is_the_inverse() {
        let k = cam().intrinsics;
        let err = (k.matrix() * k.inverse_matrix() - DMat3::IDENTITY).to_cols_array();
        assert!(err.iter().all(|e| e.abs() < 1e-12), "{err:?}");
        assert_eq!(Intrinsics::from_matrix(k.matrix()).unwrap(), k);
    }

    #[test]
    fn back_projection_inverts_projection() {
        let c = cam();
        let x = DVec3::new(0.4, -0.7, 6.0);
        let p = c.project(x).unwrap();
        let back = c.back_project(p, c.depth_of(x));
        assert!((back - x).length() < 1e-10);
    }

    #[test]
    fn points_behind_do_not_project() {
        let c = Camera::new(Intrinsics::new(100.0, DVec2::ZERO), Pose::IDENTITY);
        assert!(c.project(DVec3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn bevy_camera_looking_down_minus_z_is_the_identity_view() {
        // A Bevy camera at the origin with the identity rotation looks along -Z with y up.
        let pose = Pose::from_bevy_camera(DQuat::IDENTITY, DVec3::ZERO);
        let c = Camera::new(Intrinsics::new(100.0, DVec2::new(50.0, 50.0)), pose);
        // A point ahead (Bevy -Z) and up (Bevy +Y) lands above the principal point (smaller y).
        let p = c.project(DVec3::new(0.0, 1.0, -5.0)).unwrap();
        assert!((p.x - 50.0).abs() < 1e-12 && p.y < 50.0);
        let q = c.project(DVec3::new(1.0, 0.0, -5.0)).unwrap();
        assert!(q.x > 50.0);
    }

    #[test]
    fn bevy_object_motion_is_conjugated() {
        let q = DQuat::from_axis_angle(DVec3::Y, 0.5);
        let t = DVec3::new(1.0, 2.0, 3.0);
        let p = Pose::from_bevy_object(q, t);
        let x_bevy = DVec3::new(0.3, -0.4, 2.0);
        let moved_bevy = q * x_bevy + t;
        let moved_vision = p.transform_point(BEVY_TO_VISION * x_bevy);
        assert!((BEVY_TO_VISION * moved_bevy - moved_vision).length() < 1e-12);
    }

    #[test]
    fn invalid_inputs_are_rejected() {
        let mut k = cam().intrinsics;
        k.focal = f64::NAN;
        assert!(matches!(k.validate(), Err(IbrError::NonFinite(_))));
        k.focal = -3.0;
        assert!(k.validate().is_err());
        let mut p = Pose::IDENTITY;
        p.rotation = DMat3::from_diagonal(DVec3::new(1.0, 1.0, 2.0));
        assert!(p.validate().is_err());
        assert!(Pose::look_at(DVec3::ONE, DVec3::ONE, DVec3::Y).is_err());
    }

    #[test]
    fn relative_pose_maps_between_cameras() {
        let a = cam();
        let b = Camera::new(
            a.intrinsics,
            Pose::new(rotation(DVec3::X, 0.1), DVec3::new(-1.0, 0.0, 0.2)),
        );
        let rel = a.relative_pose(&b);
        let x = DVec3::new(0.5, 0.2, 4.0);
        let in_a = a.pose.transform_point(x);
        assert!((rel.transform_point(in_a) - b.pose.transform_point(x)).length() < 1e-12);
    }
}
