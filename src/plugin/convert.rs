//! Bevy `Transform`s to the library's placements and poses, and back.
//!
//! The environment frame is the background's first reference camera. In Bevy it is seen with
//! Bevy's axes (y up, looking along -Z), in the library with the vision axes (y down, +Z).
//! [`Pose::from_bevy_object`] is the one function that changes axes; since the change is its own
//! inverse it serves both directions here.

use bevy::math::{DQuat, DVec3, Quat, Vec3};
use bevy::transform::components::Transform;

use crate::camera::Pose;
use crate::error::{IbrError, Result, ensure_finite};
use crate::placement::Placement;

/// Relative difference between the scale factors of a transform below which it counts as
/// uniform (f32 transforms composed a few times drift by about this much).
const UNIFORM_SCALE_TOLERANCE: f64 = 1e-5;

/// The placement of a layer whose entity has `transform` (relative to the background, Bevy axes).
/// Fails for non-finite numbers, a scale that is not uniform and positive, or a zero rotation.
pub fn placement_from_transform(transform: &Transform) -> Result<Placement> {
    let (rotation, translation) = rigid_parts(transform)?;
    let s = transform.scale.as_dvec3();
    let scale = s.x;
    if !(scale > 0.0) {
        return Err(IbrError::Invalid(format!(
            "layer Transform scale must be positive, got {}",
            transform.scale
        )));
    }
    if (s.y - scale).abs() > UNIFORM_SCALE_TOLERANCE * scale
        || (s.z - scale).abs() > UNIFORM_SCALE_TOLERANCE * scale
    {
        return Err(IbrError::Invalid(format!(
            "layer Transform scale must be uniform (a similarity), got {}",
            transform.scale
        )));
    }
    let pose = Pose::from_bevy_object(rotation, translation);
    let placement = Placement {
        rotation: pose.rotation,
        translation: pose.translation,
        scale,
    };
    placement.validate()?;
    Ok(placement)
}

/// The `Transform` (Bevy axes) that [`placement_from_transform`] turns into `placement`.
pub fn transform_from_placement(placement: &Placement) -> Transform {
    let bevy = Pose::from_bevy_object(DQuat::from_mat3(&placement.rotation), placement.translation);
    Transform {
        translation: bevy.translation.as_vec3(),
        rotation: DQuat::from_mat3(&bevy.rotation).normalize().as_quat(),
        scale: Vec3::splat(placement.scale as f32),
    }
}

/// The world-to-camera pose (vision axes) of a view whose entity has `transform`: the camera's
/// placement in the environment, inverted. Scale is ignored.
pub fn camera_pose_from_transform(transform: &Transform) -> Result<Pose> {
    let (rotation, translation) = rigid_parts(transform)?;
    let camera_to_world = Pose::from_bevy_object(rotation, translation);
    Ok(camera_to_world.inverse())
}

/// The `Transform` of a view entity whose camera has `pose` (world to camera, vision axes).
pub fn transform_from_camera_pose(pose: &Pose) -> Transform {
    let to_world = pose.inverse();
    let bevy = Pose::from_bevy_object(DQuat::from_mat3(&to_world.rotation), to_world.translation);
    Transform {
        translation: bevy.translation.as_vec3(),
        rotation: DQuat::from_mat3(&bevy.rotation).normalize().as_quat(),
        scale: Vec3::ONE,
    }
}

fn rigid_parts(transform: &Transform) -> Result<(DQuat, DVec3)> {
    let q: Quat = transform.rotation;
    let t = transform.translation.as_dvec3();
    let s = transform.scale.as_dvec3();
    ensure_finite(
        "Transform",
        &[
            q.x as f64, q.y as f64, q.z as f64, q.w as f64, t.x, t.y, t.z, s.x, s.y, s.z,
        ],
    )?;
    let q = q.as_dquat();
    if q.length_squared() < 1e-12 {
        return Err(IbrError::Invalid(
            "Transform rotation is a zero quaternion".into(),
        ));
    }
    Ok((q.normalize(), t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec2};

    use crate::camera::{Camera, Intrinsics};

    #[test]
    fn identity_transform_is_the_identity() {
        let p = placement_from_transform(&Transform::IDENTITY).unwrap();
        assert_eq!(p, Placement::IDENTITY);
        let pose = camera_pose_from_transform(&Transform::IDENTITY).unwrap();
        assert!((pose.rotation - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-15));
        assert_eq!(pose.translation, DVec3::ZERO);
    }

    #[test]
    fn bevy_moves_become_vision_moves() {
        // Up in Bevy is -y in vision, forward (-Z in Bevy) is +z in vision.
        let t = Transform::from_xyz(0.5, 0.25, -2.0);
        let p = placement_from_transform(&t).unwrap();
        assert_eq!(p.translation, DVec3::new(0.5, -0.25, 2.0));
        // A view moved up sees the scene lower in its image (larger y).
        let k = Intrinsics::new(100.0, DVec2::new(50.0, 50.0));
        let cam = Camera::new(k, camera_pose_from_transform(&t).unwrap());
        let x = cam.project(DVec3::new(0.5, 0.0, 6.0)).unwrap();
        assert!((x.x - 50.0).abs() < 1e-9 && x.y > 50.0, "{x}");
        // Turning left about Bevy's up axis (positive yaw) is a negative turn about vision +y.
        let yaw = 0.3f32;
        let r = placement_from_transform(&Transform::from_rotation(Quat::from_rotation_y(yaw)))
            .unwrap()
            .rotation;
        let want = DMat3::from_rotation_y(-(yaw as f64));
        assert!(r.abs_diff_eq(want, 1e-7), "{r} vs {want}");
    }

    #[test]
    fn conversions_round_trip() {
        let t = Transform {
            translation: Vec3::new(0.3, -0.2, 1.5),
            rotation: Quat::from_euler(bevy::math::EulerRot::YXZ, 0.4, -0.2, 0.1),
            scale: Vec3::splat(1.25),
        };
        let back = transform_from_placement(&placement_from_transform(&t).unwrap());
        assert!(back.translation.abs_diff_eq(t.translation, 1e-6));
        assert!(back.rotation.dot(t.rotation).abs() > 1.0 - 1e-6);
        assert!(back.scale.abs_diff_eq(t.scale, 1e-6));
        let pose = camera_pose_from_transform(&t).unwrap();
        let again = camera_pose_from_transform(&transform_from_camera_pose(&pose)).unwrap();
        assert!((again.translation - pose.translation).length() < 1e-6);
        assert!(again.rotation.abs_diff_eq(pose.rotation, 1e-6));
    }

    #[test]
    fn bad_transforms_are_errors() {
        let mut t = Transform::from_scale(Vec3::new(1.0, 2.0, 1.0));
        assert!(placement_from_transform(&t).is_err());
        t.scale = Vec3::splat(-1.0);
        assert!(placement_from_transform(&t).is_err());
        t.scale = Vec3::ONE;
        t.translation.x = f32::NAN;
        assert!(matches!(
            placement_from_transform(&t),
            Err(IbrError::NonFinite(_))
        ));
        assert!(camera_pose_from_transform(&t).is_err());
        let zero = Transform::from_rotation(Quat::from_xyzw(0.0, 0.0, 0.0, 0.0));
        assert!(placement_from_transform(&zero).is_err());
    }
}
