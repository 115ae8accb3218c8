//! The virtual camera's path: keyframes and their interpolation.

use glam::{DMat3, DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::camera::{Intrinsics, Pose};

use super::*;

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

impl CameraPath {
    /// Number of frames on the path.
    pub fn frame_count(&self) -> u32 {
        // A validated scene's count fits ([`Limits::path_frames`](crate::limits::Limits)).
        self.frame_count_u64().min(u32::MAX as u64) as u32
    }

    /// [`CameraPath::frame_count`] without saturation (what validation checks).
    pub fn frame_count_u64(&self) -> u64 {
        let n = self.keyframes.len();
        if n == 0 {
            return 0;
        }
        let segments = if self.looped { n } else { n - 1 };
        let inner: u64 = self.keyframes[..segments]
            .iter()
            .map(|k| k.frames as u64)
            .sum();
        if self.looped { inner } else { inner + 1 }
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

pub(super) fn interpolate(a: &Keyframe, b: &Keyframe, t: f64) -> Pose {
    let pa = DVec3::from_array(a.position);
    let pb = DVec3::from_array(b.position);
    let qa = DQuat::from_mat3(&rotation_from_degrees(a.rotation_deg));
    let qb = DQuat::from_mat3(&rotation_from_degrees(b.rotation_deg));
    let q = qa.slerp(qb, t);
    Pose::from_center(DMat3::from_quat(q), pa.lerp(pb, t))
}
