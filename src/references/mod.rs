//! Which of a set of reference views a virtual view is rendered from
//! ([`ReferenceSettings::count`]: near ones in position and viewing direction that together see
//! the view's field), and how
//! references that see the same surface are merged ([`ReferenceMerge`]).
//!
//! A layer, and the background whose viewpoints the cached composite uses, may hold any number
//! of reference views. Per render, [`ViewRenderer::render`](crate::view::ViewRenderer::render)
//! keeps the [`ReferenceSettings::count`] best ones ([`select`]: the pair that is near by
//! [`score`] and together sees the view's field, then the nearest by [`score`]; all of them, in
//! their order, when there are no more than that), transfers each (the trilinear tensor of
//! consecutive selected pairs, see [`MapSource::Tensor`](crate::view::MapSource::Tensor)) and
//! merges them by depth.
//!
//! The score of a reference for a virtual camera is the angle, at a *focus point* on the
//! virtual camera's optical axis, between the rays to the two centres (how far apart the two
//! cameras are as seen from the surface, which is what decides how much of the surface the
//! reference sees as the view does), plus the angle between the two optical axes (a reference
//! beside the view that looks elsewhere sees little of what the view sees). The focus point
//! lies at the median depth, along the view's axis, of the scene points the references' samples
//! show ([`focus_depth`]). A reference that has
//! the focus point behind it scores [`BEHIND`] more than any that has it in front.

mod angular;

pub use angular::angular_weight;
pub(crate) use angular::blend_angular;

use glam::DVec3;

use crate::camera::Camera;
use crate::error::{IbrError, Result};
use crate::frame::{NO_LAYER, ReferenceView};

/// How many reference views a render uses, and how it merges those that see one surface.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReferenceSettings {
    /// How many of the reference views (the nearest by [`score`]) each render transfers; at
    /// least 1. Default 2: the paper's pair.
    pub count: usize,
    /// How the transferred references are merged where they see the same surface.
    pub merge: ReferenceMerge,
}

impl Default for ReferenceSettings {
    fn default() -> Self {
        ReferenceSettings {
            count: 2,
            merge: ReferenceMerge::ZTest,
        }
    }
}

impl ReferenceSettings {
    /// Fails for a count of 0.
    pub fn validate(&self) -> Result<()> {
        if self.count == 0 {
            return Err(IbrError::Invalid(
                "references.count must be at least 1 (the number of reference views a render \
                 uses)"
                    .into(),
            ));
        }
        Ok(())
    }
}

/// How the selected references are merged where two of them see the same surface (their
/// depths agree within [`RenderSettings::depth_tolerance`](crate::view::RenderSettings)).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ReferenceMerge {
    /// The z-test of the transfer: one reference's sample wins each pixel whole (earlier ones
    /// have priority within [`RenderSettings::merge_margin`](crate::view::RenderSettings)).
    #[default]
    ZTest,
    /// View-dependent weighting: a pixel that two or more references see on the surface the
    /// z-test kept takes the mean of their colours, each weighted by [`angular_weight`], so the
    /// reference seen from nearest the view's ray counts most (for a view on the line between two
    /// references, about linear interpolation along it). Costs one look-up per reference at
    /// every covered pixel.
    Angular,
}

/// Score added to a reference that has the focus point behind it (more than any two angles
/// can sum to): it is chosen only when too few references have the point in front.
pub const BEHIND: f64 = 4.0 * std::f64::consts::PI;

/// The unit optical axis of `camera` in world coordinates (its +Z).
fn axis(camera: &Camera) -> DVec3 {
    camera.pose.rotation.transpose().col(2).normalize_or_zero()
}

/// The angle between two vectors, in radians (0 when either is zero), accurate near 0 and pi.
pub(crate) fn angle_between(a: DVec3, b: DVec3) -> f64 {
    a.cross(b).length().atan2(a.dot(b))
}

/// How far `reference` is from `view` for rendering it (smaller is nearer; see the module docs):
/// the angle at the focus point `focus` depth units along `view`'s optical axis between the rays
/// to the two centres, plus the angle between the optical axes, plus [`BEHIND`] when the focus
/// point is not in front of `reference`.
pub fn score(reference: &Camera, view: &Camera, focus: f64) -> f64 {
    let d = axis(view);
    let point = view.center() + d * focus;
    let position = angle_between(point - reference.center(), point - view.center());
    let direction = angle_between(axis(reference), d);
    let behind = if reference.depth_of(point) > 0.0 {
        0.0
    } else {
        BEHIND
    };
    position + direction + behind
}

/// Samples per axis [`focus_depth`] reads of each view.
pub const FOCUS_SAMPLES: usize = 32;

/// The median depth, along `view`'s optical axis, of the scene points the covered samples of
/// `views` show (on a grid of about [`FOCUS_SAMPLES`]² pixels each), counting only the points in
/// front of `view`; `None` when there is none. The focus point then lies on the scene whatever
/// the view's distance from the references: measured in the references' own depths instead, a
/// view far behind them would put it between the view and the references (or behind them), and
/// one far ahead of them beyond the scene.
pub fn focus_depth(views: &[&ReferenceView], view: &Camera) -> Option<f64> {
    let mut depths: Vec<f64> = Vec::with_capacity(views.len() * FOCUS_SAMPLES * FOCUS_SAMPLES);
    for v in views {
        let f = &v.frame;
        let (w, h) = (f.width() as usize, f.height() as usize);
        let (sx, sy) = (w.div_ceil(FOCUS_SAMPLES), h.div_ceil(FOCUS_SAMPLES));
        for y in (sy / 2..h).step_by(sy.max(1)) {
            for x in (sx / 2..w).step_by(sx.max(1)) {
                let i = y * w + x;
                let z = f.depth[i];
                if f.layer[i] != NO_LAYER && z > 0.0 && z.is_finite() {
                    let pixel = glam::DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
                    let d = view.depth_of(v.camera.back_project(pixel, z as f64));
                    if d > 0.0 && d.is_finite() {
                        depths.push(d);
                    }
                }
            }
        }
    }
    if depths.is_empty() {
        return None;
    }
    let mid = depths.len() / 2;
    let (_, m, _) = depths.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Rays per axis of the view on which [`select`] measures how much of the view a pair of
/// references sees ([`COVERAGE_SAMPLES`]² in all).
pub const COVERAGE_SAMPLES: usize = 16;

/// Which of the [`COVERAGE_SAMPLES`]² rays of a `size` view (a grid over its image, each put at
/// `focus` depth) `reference` has in front of it and inside its image, one bit per ray.
fn coverage(reference: &ReferenceView, view: &Camera, size: (u32, u32), focus: f64) -> [u64; 4] {
    let mut bits = [0u64; 4];
    let (rw, rh) = (
        reference.frame.width() as f64,
        reference.frame.height() as f64,
    );
    let n = COVERAGE_SAMPLES;
    for gy in 0..n {
        for gx in 0..n {
            let px = glam::DVec2::new(
                (gx as f64 + 0.5) * size.0 as f64 / n as f64,
                (gy as f64 + 0.5) * size.1 as f64 / n as f64,
            );
            let p = view.back_project(px, focus);
            let seen = reference.camera.depth_of(p) > 0.0
                && reference
                    .camera
                    .project(p)
                    .is_some_and(|q| q.x >= 0.0 && q.y >= 0.0 && q.x < rw && q.y < rh);
            if seen {
                let k = gy * n + gx;
                bits[k / 64] |= 1 << (k % 64);
            }
        }
    }
    bits
}

/// The indices of the `count` references that best render `view` (a `size` image), written to
/// `out` in increasing index order; all of them, in order, when there are no more than
/// `count`. `focus` is the focus depth ([`focus_depth`]); without one the mean distance of the
/// reference centres from the view's stands in for it.
///
/// One reference: the nearest by [`score`]. Two or more: first the pair of least `score(a) +
/// score(b) + pi * unseen(a, b)`, `unseen` the fraction of the view's rays (a grid of
/// [`COVERAGE_SAMPLES`]² put at the focus depth) that neither has inside its image. A view beside
/// its nearest references on one side is thus rendered from a pair that together see all of it
/// (say one on each side) when the nearest two would leave a band outside both, and where
/// both see it all the pair is the nearest two; pi weighs a pair that sees none of the view as
/// one reference turned to look the other way. The others follow by [`score`]. Ties go to the
/// lower indices.
pub fn select(
    references: &[&ReferenceView],
    view: &Camera,
    size: (u32, u32),
    focus: Option<f64>,
    count: usize,
    out: &mut Vec<usize>,
) {
    out.clear();
    out.extend(0..references.len());
    if references.len() <= count {
        return;
    }
    let focus = focus.unwrap_or_else(|| {
        let c = view.center();
        references
            .iter()
            .map(|r| (r.camera.center() - c).length())
            .sum::<f64>()
            / references.len() as f64
    });
    let scores: Vec<f64> = references
        .iter()
        .map(|r| score(&r.camera, view, focus))
        .collect();
    out.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
    if count >= 2 {
        let seen: Vec<[u64; 4]> = references
            .iter()
            .map(|r| coverage(r, view, size, focus))
            .collect();
        let rays = (COVERAGE_SAMPLES * COVERAGE_SAMPLES) as f64;
        let mut best: Option<(f64, usize, usize)> = None;
        for a in 0..references.len() {
            for b in a + 1..references.len() {
                let both: u32 = (0..4).map(|k| (seen[a][k] | seen[b][k]).count_ones()).sum();
                let unseen = 1.0 - both as f64 / rays;
                let cost = scores[a] + scores[b] + std::f64::consts::PI * unseen;
                if best.is_none_or(|(c, _, _)| cost < c) {
                    best = Some((cost, a, b));
                }
            }
        }
        if let Some((_, a, b)) = best {
            // The pair first, the others after it in the order of their scores.
            out.retain(|&i| i != a && i != b);
            out.splice(0..0, [a, b]);
        }
    }
    out.truncate(count);
    out.sort_unstable();
}

/// Relative distance under which two reference centres count as one: a pair of them gives the
/// trilinear tensor no baseline, and two views from one point add nothing a single one lacks.
pub const COINCIDENT: f64 = 1e-9;

/// Checks a layer's reference views (as a list of cameras, 1-based in messages as views are
/// everywhere): at least one, every camera valid (no NaN, a rotation), and no two at the same
/// centre (within [`COINCIDENT`] of the larger distance from the origin, or of 1). The error
/// names the view (`reference view 3`) and, for coincident ones, both.
pub fn check_cameras(cameras: &[Camera]) -> Result<()> {
    if cameras.is_empty() {
        return Err(IbrError::Invalid(
            "the reference view list is empty: a layer needs at least one view".into(),
        ));
    }
    for (i, c) in cameras.iter().enumerate() {
        c.validate().map_err(|e| match e {
            IbrError::NonFinite(m) => {
                IbrError::NonFinite(format!("camera of reference view {}: {m}", i + 1))
            }
            IbrError::Invalid(m) => {
                IbrError::Invalid(format!("camera of reference view {}: {m}", i + 1))
            }
            e => e,
        })?;
    }
    match coincident(cameras) {
        Some((i, j)) => Err(coincident_error(cameras, i, j)),
        None => Ok(()),
    }
}

/// The first pair `(i, j)`, `i < j` (0-based), of `cameras` whose centres coincide (within
/// [`COINCIDENT`] of the larger distance from the origin, or of 1).
pub fn coincident(cameras: &[Camera]) -> Option<(usize, usize)> {
    for (i, a) in cameras.iter().enumerate() {
        for (j, b) in cameras.iter().enumerate().skip(i + 1) {
            let (ca, cb) = (a.center(), b.center());
            let scale = ca.length().max(cb.length()).max(1.0);
            if (ca - cb).length() <= COINCIDENT * scale {
                return Some((i, j));
            }
        }
    }
    None
}

/// The error for views `i` and `j` (0-based) of `cameras` at one centre, naming both 1-based.
pub(crate) fn coincident_error(cameras: &[Camera], i: usize, j: usize) -> IbrError {
    let what = if cameras[i] == cameras[j] {
        "are the same camera"
    } else {
        "have the same centre"
    };
    IbrError::Degenerate(format!(
        "reference views {} and {} {what} ({:?}): a layer's views must be taken from distinct \
         points",
        i + 1,
        j + 1,
        cameras[i].center().to_array()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use crate::frame::Frame;
    use glam::{DMat3, DVec2};

    fn k() -> Intrinsics {
        Intrinsics::new(100.0, DVec2::new(32.0, 24.0))
    }

    /// A camera at `eye` looking at `target` (y down).
    fn looking(eye: DVec3, target: DVec3) -> Camera {
        Camera::new(k(), Pose::look_at(eye, target, DVec3::Y).unwrap())
    }

    /// A 64x48 reference from `camera` whose every pixel lies at depth `z`.
    fn reference(camera: Camera, z: f32) -> ReferenceView {
        let mut f = Frame::new(64, 48).unwrap();
        f.depth.fill(z);
        f.layer.fill(0);
        ReferenceView::new(camera, f).unwrap()
    }

    /// `n` cameras on a horizontal circle of radius `r` about the origin, looking at it; camera
    /// `i` at angle `i * 2 pi / n`.
    fn ring(n: usize, r: f64) -> Vec<ReferenceView> {
        (0..n)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / n as f64;
                let eye = DVec3::new(r * a.sin(), 0.0, -r * a.cos());
                reference(looking(eye, DVec3::ZERO), r as f32)
            })
            .collect()
    }

    fn picked(refs: &[ReferenceView], view: &Camera, count: usize) -> Vec<usize> {
        let r: Vec<&ReferenceView> = refs.iter().collect();
        let mut out = vec![];
        select(&r, view, (64, 48), focus_depth(&r, view), count, &mut out);
        out
    }

    #[test]
    fn on_a_ring_the_nearest_references_are_picked() {
        let refs = ring(8, 5.0);
        // Between cameras 2 and 3 (45 degrees apart), nearer to 3.
        let a = 2.6 * std::f64::consts::TAU / 8.0;
        let eye = DVec3::new(5.0 * a.sin(), 0.0, -5.0 * a.cos());
        let view = looking(eye, DVec3::ZERO);
        assert_eq!(picked(&refs, &view, 2), vec![2, 3]);
        assert_eq!(picked(&refs, &view, 1), vec![3]);
        // The third nearest is 4 (1.4 steps away) before 1 (1.6 steps).
        assert_eq!(picked(&refs, &view, 3), vec![2, 3, 4]);
        // Across the ring's start: between 7 and 0.
        let a = -0.3 * std::f64::consts::TAU / 8.0;
        let eye = DVec3::new(5.0 * a.sin(), 0.0, -5.0 * a.cos());
        assert_eq!(picked(&refs, &looking(eye, DVec3::ZERO), 2), vec![0, 7]);
    }

    #[test]
    fn the_score_is_the_angle_at_the_focus_point_plus_the_turn() {
        let refs = ring(8, 5.0);
        let view = refs[0].camera;
        // From the view itself: 0. From the next camera on the ring: 45 degrees at the centre
        // (the focus point), plus 45 degrees between the axes.
        assert!(score(&refs[0].camera, &view, 5.0).abs() < 1e-12);
        let s = score(&refs[1].camera, &view, 5.0);
        assert!((s - std::f64::consts::FRAC_PI_2).abs() < 1e-9, "{s}");
        // The camera opposite has the centre in front (at 180 degrees) and looks back: 2 pi.
        let s = score(&refs[4].camera, &view, 5.0);
        assert!((s - std::f64::consts::TAU).abs() < 1e-9, "{s}");
        // A camera that has the focus point behind it scores more than any in front.
        let away = Camera::new(
            k(),
            Pose::from_center(DMat3::IDENTITY, DVec3::new(0.0, 0.0, 1.0)),
        );
        let toward = looking(DVec3::new(0.0, 0.0, -5.0), DVec3::ZERO);
        assert!(score(&away, &toward, 5.0) > BEHIND);
    }

    #[test]
    fn along_a_line_of_cameras_the_nearest_positions_win() {
        // Five cameras on the x axis, all looking down +Z at a wall 10 units away.
        let refs: Vec<ReferenceView> = (0..5)
            .map(|i| {
                let c = DVec3::new(i as f64, 0.0, 0.0);
                reference(
                    Camera::new(k(), Pose::from_center(DMat3::IDENTITY, c)),
                    10.0,
                )
            })
            .collect();
        let at = |x: f64| {
            Camera::new(
                k(),
                Pose::from_center(DMat3::IDENTITY, DVec3::new(x, 0.0, 0.0)),
            )
        };
        assert_eq!(picked(&refs, &at(2.3), 2), vec![2, 3]);
        assert_eq!(picked(&refs, &at(2.3), 3), vec![1, 2, 3]);
        assert_eq!(picked(&refs, &at(-1.0), 2), vec![0, 1]);
        assert_eq!(picked(&refs, &at(7.0), 2), vec![3, 4]);
        // Ahead of camera 4 toward the wall, turned away from camera 0's side: still 3, 4.
        let turned = Camera::new(
            k(),
            Pose::from_center(
                crate::camera::rotation(DVec3::Y, 0.3),
                DVec3::new(3.8, 0.0, 2.0),
            ),
        );
        assert_eq!(picked(&refs, &turned, 2), vec![3, 4]);
        // With no more references than the count, all of them in order.
        assert_eq!(picked(&refs[..2], &at(7.0), 2), vec![0, 1]);
    }

    #[test]
    fn a_pair_that_sees_the_whole_view_beats_the_nearest_two_that_leave_a_band() {
        // Looking down +Z at a wall 10 units away, 64 pixels at focal 100: a camera at x sees
        // the wall over x +- 3.2. The view at 0; references at -0.4 and -0.8 (the nearest two,
        // both to the left: the wall beyond 2.8 is outside both) and at +1.0.
        let at = |x: f64| Camera::new(k(), Pose::from_center(DMat3::IDENTITY, DVec3::X * x));
        let refs: Vec<ReferenceView> = [-0.4, -0.8, 1.0]
            .iter()
            .map(|&x| reference(at(x), 10.0))
            .collect();
        let view = at(0.0);
        assert_eq!(picked(&refs, &view, 2), vec![0, 2]);
        assert_eq!(picked(&refs, &view, 1), vec![0]);
        // With the right one far off, the band costs less than the angle: the nearest two.
        let far: Vec<ReferenceView> = [-0.4, -0.8, 6.0]
            .iter()
            .map(|&x| reference(at(x), 10.0))
            .collect();
        assert_eq!(picked(&far, &view, 2), vec![0, 1]);
        // Where the nearest two see all of the view, they are the pair.
        let both: Vec<ReferenceView> = [-0.4, 0.5, 1.0]
            .iter()
            .map(|&x| reference(at(x), 10.0))
            .collect();
        assert_eq!(picked(&both, &view, 2), vec![0, 1]);
    }

    #[test]
    fn the_focus_depth_is_the_median_sample_depth() {
        let a = reference(Camera::new(k(), Pose::IDENTITY), 3.0);
        let mut b = reference(
            Camera::new(k(), Pose::from_center(DMat3::IDENTITY, DVec3::X)),
            7.0,
        );
        // b is uncovered in its top third: fewer 7s than 3s, so the median is 3.
        for i in 0..64 * 16 {
            b.frame.layer[i] = NO_LAYER;
        }
        let view = a.camera;
        assert_eq!(focus_depth(&[&a, &b], &view), Some(3.0));
        assert_eq!(focus_depth(&[&b, &b, &a], &view), Some(7.0));
        // Measured along the view's axis: from 2 units behind the references, 5 and 9.
        let behind = Camera::new(k(), Pose::from_center(DMat3::IDENTITY, -2.0 * DVec3::Z));
        assert_eq!(focus_depth(&[&b, &b, &a], &behind), Some(9.0));
        // Points behind the view do not count: from 5 units ahead, only b's remain (at 2).
        let ahead = Camera::new(k(), Pose::from_center(DMat3::IDENTITY, 5.0 * DVec3::Z));
        let d = focus_depth(&[&a, &b], &ahead).unwrap();
        assert!((d - 2.0).abs() < 1e-5, "{d}");
        b.frame.layer.fill(NO_LAYER);
        assert_eq!(focus_depth(&[&b], &view), None);
    }

    #[test]
    fn a_view_far_behind_or_ahead_of_the_references_picks_the_nearest_in_position() {
        // Five cameras on the x axis looking down +Z at a wall 10 units away; views far behind
        // them (the wall 40 units away) and close to the wall, both beside cameras 3 and 4. Had
        // the focus point been put at the references' own depth (10) along the view's axis,
        // the first would put it 20 units behind the references, where the farthest camera in x
        // makes the smallest angle with the view.
        let refs: Vec<ReferenceView> = (0..5)
            .map(|i| {
                let c = DVec3::new(i as f64, 0.0, 0.0);
                reference(
                    Camera::new(k(), Pose::from_center(DMat3::IDENTITY, c)),
                    10.0,
                )
            })
            .collect();
        let at = |x: f64, z: f64| {
            Camera::new(
                k(),
                Pose::from_center(DMat3::IDENTITY, DVec3::new(x, 0.0, z)),
            )
        };
        for z in [-30.0, -200.0, 8.0] {
            assert_eq!(picked(&refs, &at(3.6, z), 2), vec![3, 4], "z {z}");
            assert_eq!(picked(&refs, &at(0.2, z), 2), vec![0, 1], "z {z}");
        }
        let r: Vec<&ReferenceView> = refs.iter().collect();
        let d = focus_depth(&r, &at(3.6, -30.0)).unwrap();
        assert!((d - 40.0).abs() < 1e-4, "{d}");
    }

    #[test]
    fn bad_reference_lists_are_refused_naming_the_view() {
        let c = |x: f64| {
            Camera::new(
                k(),
                Pose::from_center(DMat3::IDENTITY, DVec3::new(x, 0.0, 0.0)),
            )
        };
        assert!(check_cameras(&[c(0.0), c(1.0), c(2.0)]).is_ok());
        let e = check_cameras(&[]).unwrap_err().to_string();
        assert!(e.contains("reference view list is empty"), "{e}");
        let e = check_cameras(&[c(0.0), c(1.0), c(0.0)])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("reference views 1 and 3 are the same camera"),
            "{e}"
        );
        let mut turned = c(1.0);
        turned.pose = Pose::from_center(crate::camera::rotation(DVec3::Y, 0.2), DVec3::X);
        let e = check_cameras(&[c(0.0), c(1.0), turned])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("reference views 2 and 3 have the same centre"),
            "{e}"
        );
        let mut nan = c(2.0);
        nan.intrinsics.focal = f64::NAN;
        let e = check_cameras(&[c(0.0), nan]).unwrap_err().to_string();
        assert!(e.contains("camera of reference view 2"), "{e}");
        assert!(matches!(
            check_cameras(&[c(0.0), nan]),
            Err(IbrError::NonFinite(_))
        ));
        let e = ReferenceSettings {
            count: 0,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("references.count"));
    }
}
