//! What a layer is made of, and how it is drawn into the reference viewpoints.

use std::sync::Arc;

use glam::{DVec2, DVec3};

use crate::camera::{Camera, Pose};
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::holes::HoleMap;
use crate::layer::cutout::{CutOut, EdgeSample};
use crate::layer::matte::Matte;
use crate::layer::model::{Model, ModelRenderer};
use crate::layer::video::VideoClip;
use crate::single_view::{RenderSettings, ViewRenderer};
use crate::transfer::{TransferMap, TransferOrder};

use crate::drawing::{LayerDrawing, PixelRect};
use crate::placement::Placement;

/// The source of a layer: the data its reference index selected.
///
/// Sources are shared (`Arc`) so that a Bevy component, a scene and the environment can hold the
/// same pixels without copying them.
#[derive(Clone, Debug)]
pub enum LayerSource {
    /// Reference views with depth in the layer's own frame: a depth image (one view or more),
    /// an image pair with correspondence (two), one frame of a video. Any number of views, no
    /// two from one point ([`check_cameras`](crate::references::check_cameras)); a layer is
    /// drawn into each reference viewpoint from the two of its views nearest to that viewpoint
    /// (the default [`ReferenceSettings`](crate::references::ReferenceSettings)).
    Views(Arc<[ReferenceView]>),
    /// A cut-out image with a depth profile.
    CutOut(Arc<CutOut>),
    /// A 3-D model, rasterized into each reference camera (see
    /// [`Environment::add_model`](super::Environment::add_model)). Handed to
    /// [`Environment::add_layer`](super::Environment::add_layer) or
    /// [`Environment::set_source`](super::Environment::set_source) it makes a model layer, so
    /// that code dealing in sources (a scene, the Bevy plugin) can carry models too.
    Model(Arc<Model>),
}

impl LayerSource {
    /// A source from reference views.
    pub fn views(views: Vec<ReferenceView>) -> Self {
        LayerSource::Views(views.into())
    }

    /// Frame `index` of a matted video clip (its reference index): that frame's reference views,
    /// shared with the clip's cache. Stepping a video layer is
    /// [`Environment::set_source`](super::Environment::set_source) with the next frame's source.
    pub fn video(clip: &VideoClip, index: usize) -> Result<Self> {
        Ok(LayerSource::Views(clip.frame(index)?))
    }

    /// Whether the layer's depth depends on the background's (a cut-out with the
    /// [`DepthProfile::Background`](crate::layer::cutout::DepthProfile::Background) profile).
    pub(crate) fn follows_background(&self) -> bool {
        matches!(self, LayerSource::CutOut(c) if c.profile == crate::layer::cutout::DepthProfile::Background)
    }

    /// The reference views of a background layer: they are the environment's reference
    /// viewpoints.
    pub(crate) fn background_views(&self) -> Result<Vec<ReferenceView>> {
        let views = match self {
            LayerSource::Views(v) => v.to_vec(),
            LayerSource::CutOut(c) => vec![c.background_view()?],
            LayerSource::Model(_) => {
                return Err(IbrError::Invalid(
                    "the background must be made of reference views, not a 3-D model".into(),
                ));
            }
        };
        if views.is_empty() {
            return Err(IbrError::Invalid(
                "the background layer has no reference view".into(),
            ));
        }
        Ok(views)
    }

    /// The source's views in its own frame, with every covered pixel tagged `id`, and a soft
    /// cut-out's edge (empty for every other source, and for the background, layer 0). `placed`
    /// turns a layer-frame camera into the world camera that sees the placed layer (for a
    /// cut-out that follows the background beneath it), with the placement's scale.
    fn own_views(
        &self,
        id: LayerId,
        background: Option<&ReferenceView>,
        placed: Option<(&PlaceCamera, f64)>,
    ) -> Result<(Vec<ReferenceView>, Vec<EdgeSample>)> {
        let mut edge = Vec::new();
        let mut views = match self {
            LayerSource::Views(v) => v.to_vec(),
            LayerSource::CutOut(c) if id == 0 => vec![c.background_view()?],
            LayerSource::CutOut(c) => {
                let camera = placed.map(|(f, s)| (f(&c.camera()), s));
                let (view, samples) = c.reference_view_and_edge(
                    id,
                    background,
                    camera.as_ref().map(|(c, s)| (c, *s)),
                )?;
                edge = samples;
                vec![view]
            }
            // Model sources become model content when they enter the environment.
            LayerSource::Model(_) => {
                return Err(IbrError::Invalid(
                    "a 3-D model has no reference views of its own".into(),
                ));
            }
        };
        if views.is_empty() {
            return Err(IbrError::Invalid("layer has no reference view".into()));
        }
        check_views(&views)?;
        for v in &mut views {
            v.frame
                .layer
                .iter_mut()
                .filter(|l| **l != NO_LAYER)
                .for_each(|l| *l = id);
        }
        Ok((views, edge))
    }
}

/// [`check_cameras`](crate::references::check_cameras) for a source's views: any number of
/// them, each with a valid camera, no two from one point.
pub(crate) fn check_views(views: &[ReferenceView]) -> Result<()> {
    let cameras: Vec<Camera> = views.iter().map(|v| v.camera).collect();
    crate::references::check_cameras(&cameras)
}

/// What a layer is: a source of views (or a cut-out), or a 3-D model drawn by rasterization.
#[derive(Clone, Debug)]
pub(crate) enum Content {
    Source(LayerSource),
    Model(Arc<Model>),
}

impl From<LayerSource> for Content {
    fn from(source: LayerSource) -> Self {
        match source {
            LayerSource::Model(m) => Content::Model(m),
            s => Content::Source(s),
        }
    }
}

impl Content {
    pub(crate) fn follows_background(&self) -> bool {
        matches!(self, Content::Source(s) if s.follows_background())
    }
}

/// `placement` (relative to the environment frame, whose world-to-frame pose is `frame`) as the
/// map from the layer into the world.
pub(crate) fn in_world(placement: &Placement, frame: &Pose) -> Placement {
    let inv = frame.inverse();
    Placement {
        rotation: inv.rotation * placement.rotation,
        translation: inv.transform_point(placement.translation),
        scale: placement.scale,
    }
}

/// Turns a camera of a layer's own frame into the world camera that sees the placed layer.
type PlaceCamera<'a> = dyn Fn(&Camera) -> Camera + 'a;

/// What [`Drawer::draw`] makes of a layer: its placed views (in world coordinates, as the
/// reference cameras are), one drawing per reference camera, and a soft cut-out's edge.
pub(crate) type Drawn = (Vec<ReferenceView>, Vec<LayerDrawing>, Option<Matte>);

/// Draws layers into the reference viewpoints, reusing one renderer's buffers.
#[derive(Debug, Default)]
pub(crate) struct Drawer {
    renderer: ViewRenderer,
    models: ModelRenderer,
}

/// Extra reference pixels drawn around a layer's projected samples, beyond their spacing: the
/// EWA fill may reach a little past the last sample centres.
const DRAW_MARGIN: f64 = 2.0;

/// Largest sample spacing (reference pixels) taken into the drawn rectangle's margin; wider gaps
/// are depth discontinuities, not surface.
const MAX_SPACING: f64 = 16.0;

impl Drawer {
    /// Places the layer and draws it into every reference camera (see [`Drawn`]).
    ///
    /// `frame` is the pose of the environment frame, the background's first reference camera:
    /// placements are relative to it.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn draw(
        &mut self,
        id: LayerId,
        content: &Content,
        placement: &Placement,
        background: Option<&ReferenceView>,
        cameras: &[Camera],
        size: (u32, u32),
    ) -> Result<Drawn> {
        match content {
            Content::Source(s) => self.draw_source(id, s, placement, background, cameras, size),
            Content::Model(m) => {
                let (placed, drawings) = self.draw_model(id, m, placement, cameras, size)?;
                Ok((placed, drawings, None))
            }
        }
    }

    /// Rasterizes a model into every reference camera, over the rectangle its bounds project
    /// to. The placed views are those drawings with their (cropped) cameras.
    fn draw_model(
        &mut self,
        id: LayerId,
        model: &Model,
        placement: &Placement,
        cameras: &[Camera],
        size: (u32, u32),
    ) -> Result<(Vec<ReferenceView>, Vec<LayerDrawing>)> {
        placement.validate()?;
        let frame_pose = cameras.first().map_or(Pose::IDENTITY, |c| c.pose);
        let world = in_world(placement, &frame_pose);
        let (lo, hi) = model.bounds();
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(IbrError::Invalid(format!(
                "the model {} has nothing to draw",
                model.source().display()
            )));
        }
        let corners: Vec<DVec3> = (0..8)
            .map(|k| {
                let c = DVec3::new(
                    if k & 1 == 0 { lo.x } else { hi.x },
                    if k & 2 == 0 { lo.y } else { hi.y },
                    if k & 4 == 0 { lo.z } else { hi.z },
                );
                world.transform_point(c)
            })
            .collect();
        if !corners
            .iter()
            .any(|&c| cameras.iter().any(|cam| cam.depth_of(c) > 0.0))
        {
            return Err(IbrError::Degenerate(
                "the model is entirely behind the reference cameras".into(),
            ));
        }
        let (w, h) = (size.0 as f64, size.1 as f64);
        let mut placed = Vec::with_capacity(cameras.len());
        let mut drawings = Vec::with_capacity(cameras.len());
        for camera in cameras {
            let near = self.models.settings.near as f64;
            let projected: Option<Vec<DVec2>> = corners
                .iter()
                .map(|&c| {
                    (camera.depth_of(c) > near)
                        .then(|| camera.project(c))
                        .flatten()
                })
                .collect();
            // A box that reaches behind the camera may cover anything.
            let (x0, y0, x1, y1) = match projected {
                Some(p) => {
                    let lo = p.iter().fold(DVec2::splat(f64::INFINITY), |a, &b| a.min(b));
                    let hi = p
                        .iter()
                        .fold(DVec2::splat(f64::NEG_INFINITY), |a, &b| a.max(b));
                    (
                        (lo.x - 1.0).floor().clamp(0.0, w),
                        (lo.y - 1.0).floor().clamp(0.0, h),
                        (hi.x + 1.0).ceil().clamp(0.0, w),
                        (hi.y + 1.0).ceil().clamp(0.0, h),
                    )
                }
                None => (0.0, 0.0, w, h),
            };
            if !(x1 > x0 && y1 > y0) {
                drawings.push(LayerDrawing::new(Frame::new(1, 1)?));
                continue;
            }
            let mut crop = *camera;
            crop.intrinsics.principal -= DVec2::new(x0, y0);
            let (cw, ch) = ((x1 - x0) as u32, (y1 - y0) as u32);
            let mut frame = Frame::new(cw, ch)?;
            self.models
                .render(model, &crop, &world, cw, ch, id, &mut frame)?;
            let drawing = LayerDrawing::with_origin(frame, (x0 as u32, y0 as u32));
            if drawing.bounds.is_some() {
                placed.push(ReferenceView::new(crop, drawing.frame.clone())?);
            }
            drawings.push(drawing);
        }
        Ok((placed, drawings))
    }

    /// Places a source's views and draws them into every reference camera.
    fn draw_source(
        &mut self,
        id: LayerId,
        source: &LayerSource,
        placement: &Placement,
        background: Option<&ReferenceView>,
        cameras: &[Camera],
        size: (u32, u32),
    ) -> Result<Drawn> {
        placement.validate()?;
        let frame_pose = cameras.first().map_or(Pose::IDENTITY, |c| c.pose);
        let to_world = |c: &Camera| {
            let mut p = placement.place_camera(c);
            p.pose = p.pose.compose(&frame_pose);
            p
        };
        let (own, edge) = if id == 0 {
            source.own_views(id, None, None)?
        } else {
            source.own_views(id, background, Some((&to_world, placement.scale)))?
        };
        if id == 0 {
            // The background's views are the reference views: no resampling.
            let drawings = own
                .iter()
                .map(|v| LayerDrawing::new(v.frame.clone()))
                .collect();
            return Ok((own, drawings, None));
        }
        let placed = own
            .iter()
            .map(|v| {
                let mut p = placement.place_view(v)?;
                p.camera.pose = p.camera.pose.compose(&frame_pose);
                Ok(p)
            })
            .collect::<Result<Vec<_>>>()?;
        ensure_in_front(&placed, cameras)?;
        let matte = match source {
            LayerSource::CutOut(c) if !edge.is_empty() => {
                // The edge's depths scale with the placement, as the placed view's do.
                let s = placement.scale as f32;
                let samples = edge
                    .into_iter()
                    .map(|e| EdgeSample {
                        depth: e.depth * s,
                        ..e
                    })
                    .collect();
                Some(Matte::new(c.clone(), placed[0].camera, id, samples))
            }
            _ => None,
        };
        let refs: Vec<&ReferenceView> = placed.iter().collect();
        let settings = RenderSettings {
            order: TransferOrder::ZBuffer,
            ..RenderSettings::default()
        };
        let mut drawings = Vec::with_capacity(cameras.len());
        for camera in cameras {
            let Some(rect) = drawn_rect(&placed, camera, size)? else {
                // Outside this reference's field of view: an empty drawing.
                drawings.push(LayerDrawing::new(Frame::new(1, 1)?));
                continue;
            };
            let mut crop = *camera;
            crop.intrinsics.principal -= DVec2::new(rect.x0 as f64, rect.y0 as f64);
            let (cw, ch) = (rect.x1 - rect.x0, rect.y1 - rect.y0);
            self.renderer.render(&refs, &crop, cw, ch, &settings)?;
            let out = self.renderer.output_mut();
            keep_filled_inside(&mut out.frame, &out.holes, &crop, &placed);
            drawings.push(LayerDrawing::with_origin(
                out.frame.clone(),
                (rect.x0, rect.y0),
            ));
        }
        Ok((placed, drawings, matte))
    }
}

/// The rectangle of a reference view (`camera`, `size`) that the placed layer can cover: the
/// projections of its samples, widened by their spacing and [`DRAW_MARGIN`], clipped to the
/// view. `None` when nothing lands in it.
fn drawn_rect(
    placed: &[ReferenceView],
    camera: &Camera,
    size: (u32, u32),
) -> Result<Option<PixelRect>> {
    let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
    let mut spacing = 0.0f64;
    let mut above: Vec<Option<DVec2>> = Vec::new();
    let mut row: Vec<Option<DVec2>> = Vec::new();
    for v in placed {
        let map = TransferMap::new(&v.camera, camera)?;
        let f = &v.frame;
        let w = f.width() as usize;
        above.clear();
        above.resize(w, None);
        for y in 0..f.height() as usize {
            row.clear();
            for x in 0..w {
                let i = y * w + x;
                let d = f.depth[i] as f64;
                let p = if f.layer[i] != NO_LAYER && d > 0.0 {
                    map.apply(DVec2::new(x as f64 + 0.5, y as f64 + 0.5), 1.0 / d)
                        .map(|(p, _)| p)
                } else {
                    None
                };
                if let Some(p) = p {
                    lo = lo.min(p);
                    hi = hi.max(p);
                    for q in [row.last().copied().flatten(), above[x]]
                        .into_iter()
                        .flatten()
                    {
                        let s = (p - q).abs().max_element();
                        if s < MAX_SPACING {
                            spacing = spacing.max(s);
                        }
                    }
                }
                row.push(p);
            }
            std::mem::swap(&mut above, &mut row);
        }
    }
    if !(lo.x <= hi.x && lo.y <= hi.y) {
        return Ok(None);
    }
    let m = spacing.ceil() + DRAW_MARGIN;
    let (w, h) = (size.0 as f64, size.1 as f64);
    let x0 = (lo.x - m).floor().clamp(0.0, w);
    let y0 = (lo.y - m).floor().clamp(0.0, h);
    let x1 = (hi.x + m).ceil().clamp(0.0, w);
    let y1 = (hi.y + m).ceil().clamp(0.0, h);
    if !(x1 > x0 && y1 > y0) {
        return Ok(None);
    }
    Ok(Some(PixelRect {
        x0: x0 as u32,
        y0: y0 as u32,
        x1: x1 as u32,
        y1: y1 as u32,
    }))
}

/// Uncovers the hole pixels the intralayer fill covered whose preimage lies outside the layer:
/// a drawing must not grow the layer's mask. (The fill extends a surface into gaps it finds
/// around it; in a drawing of one layer the gap between two arms of a cut-out, or the hole in a
/// ring, is no surface.) A filled pixel is kept when the nearest source pixel its centre comes
/// back to, at its filled depth, is covered in one of the layer's views.
fn keep_filled_inside(
    frame: &mut Frame,
    holes: &HoleMap,
    camera: &Camera,
    placed: &[ReferenceView],
) {
    let w = frame.width() as usize;
    for i in 0..frame.len() {
        if holes.kind(i).is_none() || frame.layer[i] == NO_LAYER {
            continue;
        }
        let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let world = camera.back_project(px, frame.depth[i] as f64);
        let inside = placed.iter().any(|v| {
            let Some(q) = v.camera.project(world) else {
                return false;
            };
            let (qx, qy) = (q.x.floor(), q.y.floor());
            qx >= 0.0
                && qy >= 0.0
                && qx < v.frame.width() as f64
                && qy < v.frame.height() as f64
                && v.frame.is_covered(v.frame.index(qx as u32, qy as u32))
        });
        if !inside {
            frame.layer[i] = NO_LAYER;
            frame.color[i] = [0; 4];
            frame.depth[i] = 0.0;
        }
    }
}

/// Fails when no covered pixel of the placed layer lies in front of any reference camera: the
/// user has put the layer behind the viewer.
fn ensure_in_front(placed: &[ReferenceView], cameras: &[Camera]) -> Result<()> {
    for v in placed {
        let f: &Frame = &v.frame;
        let w = f.width() as usize;
        // Stops at the first pixel in front, so a full scan happens only for a failing layer.
        for i in 0..f.len() {
            if f.layer[i] == NO_LAYER {
                continue;
            }
            let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let world = v.camera.back_project(px, f.depth[i] as f64);
            if cameras.iter().any(|c| c.depth_of(world) > 0.0) {
                return Ok(());
            }
        }
    }
    Err(IbrError::Degenerate(
        "the layer is entirely behind the reference cameras".into(),
    ))
}
