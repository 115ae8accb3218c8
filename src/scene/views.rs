//! The further reference views of a depth-image layer (`second_view`, or the `views` list):
//! reading each one's colour image, camera and own depth, with errors that name the layer's
//! view and its file.

use std::path::PathBuf;

use crate::camera::{Camera, Intrinsics};
use crate::error::{IbrError, Result};
use crate::frame::ReferenceView;
use crate::io::{ColorImage, ScalarMap, check_not_at_infinity};
use crate::layer::depth::{DepthKind, DepthLayer, disparity_map_to_depth};
use crate::references::{coincident, coincident_error};

use super::build::{Budget, encoding};
use super::*;

/// One further view as read: its colour, camera, own depth (if given), and the files it came
/// from (colour image, own depth map) for later messages.
pub(super) struct OtherView {
    pub(super) color: ColorImage,
    pub(super) camera: Camera,
    pub(super) depth: Option<ScalarMap>,
    pub(super) color_path: PathBuf,
    pub(super) depth_path: Option<PathBuf>,
}

/// How messages name view `n` (1-based) of a layer: "the second view" as they always have for
/// view 2, "view `n`" beyond.
fn view_name(n: usize) -> String {
    if n == 2 {
        "the second view".into()
    } else {
        format!("view {n}")
    }
}

/// The further views a depth-image layer lists: its `second_view`, or its `views`. Both given
/// is an error.
pub(super) fn other_views<'a>(
    second_view: &'a Option<SecondViewDescription>,
    views: &'a [SecondViewDescription],
) -> Result<Vec<&'a SecondViewDescription>> {
    if second_view.is_some() && !views.is_empty() {
        return Err(IbrError::Invalid(
            "the layer gives both second_view and views: list every further view in views \
             (second_view is the shorthand for a list of one)"
                .into(),
        ));
    }
    Ok(second_view.iter().chain(views).collect())
}

/// Checks the numbers of a layer's `views` list before any file is read (a lone `second_view`
/// has its own checks): each view but a lone second one of a disparity map has a camera, valid
/// and finite, each own map a valid encoding and a positive baseline; both lists given is an
/// error. Messages name the view and its colour image.
pub(super) fn validate_views(
    second_view: &Option<SecondViewDescription>,
    views: &[SecondViewDescription],
    intrinsics: &Intrinsics,
    depth: &DepthMapDescription,
) -> Result<()> {
    other_views(second_view, views)?;
    for (k, v) in views.iter().enumerate() {
        let n = k + 2;
        let named_msg =
            |m: &dyn std::fmt::Display| format!("views: view {n} ({}): {m}", v.color.display());
        let named = |e: IbrError| IbrError::Invalid(named_msg(&e));
        match &v.camera {
            Some(c) => {
                c.camera(*intrinsics).map_err(named)?;
            }
            None if n == 2
                && views.len() == 1
                && matches!(depth.kind, DepthKind::Disparity { .. }) => {}
            None => {
                return Err(IbrError::Invalid(named_msg(
                    &"a camera is needed (only a lone second view of a disparity map may leave it \
                      out)",
                )));
            }
        }
        if let Some(d) = &v.depth {
            encoding(d.scale, d.invalid).validate().map_err(named)?;
            if let DepthKind::Disparity { baseline, doffs } = d.kind
                && !(baseline > 0.0 && baseline.is_finite() && doffs.is_finite())
            {
                return Err(IbrError::Invalid(named_msg(&format!(
                    "the stereo baseline must be positive and finite, and doffs finite (got \
                     {baseline}, {doffs})"
                ))));
            }
        }
    }
    Ok(())
}

impl SceneDescription {
    /// Reads further view `n` (2, 3, ...) of depth-image layer `index`: its colour image, its
    /// camera (for a lone second view of a disparity map without one, the rectified right
    /// camera of `first`), and its own depth or disparity map, checked to have the image's size
    /// and a usable value where the image has colour. Errors name the layer, the view and the
    /// file.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn read_other_view(
        &self,
        index: usize,
        n: usize,
        description: &SecondViewDescription,
        intrinsics: &Intrinsics,
        first: &DepthLayer,
        files: &mut dyn SceneFiles,
        budget: &Budget<'_>,
    ) -> Result<OtherView> {
        let (bytes, color_path) = files.read(self, &description.color)?;
        let color = budget.color(&bytes, &color_path)?;
        let camera = match &description.camera {
            Some(c) => c.camera(*intrinsics).map_err(|e| {
                self.in_layer(
                    index,
                    IbrError::bad_file(&color_path, format!("view {n}: its camera: {e}")),
                )
            })?,
            None if n == 2 => first.rectified_second_camera().ok_or_else(|| {
                self.in_layer(
                    index,
                    IbrError::Invalid("second_view needs a camera".into()),
                )
            })?,
            None => {
                let e = IbrError::bad_file(
                    &color_path,
                    format!(
                        "view {n} needs a camera (only a lone second view of a disparity map may leave it out)"
                    ),
                );
                return Err(self.in_layer(index, e));
            }
        };
        let Some(dd) = &description.depth else {
            return Ok(OtherView {
                color,
                camera,
                depth: None,
                color_path,
                depth_path: None,
            });
        };
        let (bytes, depth_path) = files.read(self, &dd.path)?;
        let map = budget.scalar_map(&bytes, &depth_path, &encoding(dd.scale, dd.invalid))?;
        if (map.width, map.height) != (color.width, color.height) {
            let e = IbrError::SizeMismatch {
                what: format!(
                    "depth map {} of {} (for colour image {})",
                    depth_path.display(),
                    view_name(n),
                    color_path.display()
                ),
                got_w: map.width,
                got_h: map.height,
                want_w: color.width,
                want_h: color.height,
            };
            return Err(self.in_layer(index, e));
        }
        let (map_w, map_h) = (map.width, map.height);
        let depth = match dd.kind {
            DepthKind::Depth => map,
            DepthKind::Disparity { baseline, doffs } => {
                disparity_map_to_depth(&map, &camera.intrinsics, baseline, doffs)?
            }
        };
        let usable = depth
            .values
            .iter()
            .zip(&color.pixels)
            .any(|(&z, c)| z.is_finite() && z > 0.0 && c[3] > 0);
        if !usable {
            let kind = match dd.kind {
                DepthKind::Depth => "depth",
                DepthKind::Disparity { .. } => "disparity",
            };
            let e = IbrError::bad_file(
                &depth_path,
                format!(
                    "view {n}: no pixel of the {map_w}x{map_h} {kind} map is usable where {} has \
                     colour: {} would draw nothing",
                    color_path.display(),
                    view_name(n)
                ),
            );
            return Err(self.in_layer(index, e));
        }
        Ok(OtherView {
            color,
            camera,
            depth: Some(depth),
            color_path,
            depth_path: Some(depth_path),
        })
    }

    /// With two or more further views: fails, naming the layer, the later view and its colour
    /// image, when two of the layer's cameras (view 1's and the others') share a centre
    /// ([`check_cameras`]). A single further view keeps the check its reading does (the same
    /// centre as view 1 is refused there).
    pub(super) fn check_distinct_views(
        &self,
        index: usize,
        first: &Camera,
        color_path: &std::path::Path,
        others: &[OtherView],
    ) -> Result<()> {
        if others.len() < 2 {
            return Ok(());
        }
        let cameras: Vec<Camera> = std::iter::once(*first)
            .chain(others.iter().map(|o| o.camera))
            .collect();
        let Some((i, j)) = coincident(&cameras) else {
            return Ok(());
        };
        // The message names both views; the file is the later one's colour image.
        let path = j
            .checked_sub(1)
            .and_then(|k| others.get(k))
            .map_or(color_path, |o| o.color_path.as_path());
        let e = coincident_error(&cameras, i, j);
        Err(self.in_layer(index, IbrError::bad_file(path, e.to_string())))
    }

    /// Fails, naming layer `index`, the view and its file, when a depth layer's view draws
    /// nothing usable: every depth of a view at infinity ([`check_not_at_infinity`]), or a
    /// further view without its own depth that no sample of view 1 reaches (behind its camera,
    /// at its centre, outside its image).
    pub(super) fn check_views_reach(
        &self,
        index: usize,
        views: &[ReferenceView],
        depth_path: &std::path::Path,
        others: &[OtherView],
    ) -> Result<()> {
        let mut checked = views.first().map_or(Ok(()), |v| {
            check_not_at_infinity(&v.frame, depth_path, "view 1")
        });
        for (k, (v, o)) in views.iter().skip(1).zip(others).enumerate() {
            if checked.is_err() {
                break;
            }
            let n = k + 2;
            let name = format!("view {n}");
            checked = match &o.depth_path {
                Some(own) => check_not_at_infinity(&v.frame, own, &name),
                None if v.frame.covered_count() == 0 => Err(IbrError::bad_file(
                    depth_path,
                    format!(
                        "{name} ({}): no pixel of this map puts a sample in front of the {} \
                         camera and inside its image",
                        o.color_path.display(),
                        if n == 2 {
                            "second".to_string()
                        } else {
                            format!("view {n}'s")
                        }
                    ),
                )),
                None => check_not_at_infinity(&v.frame, depth_path, &name),
            };
        }
        checked.map_err(|e| self.in_layer(index, e))
    }
}
