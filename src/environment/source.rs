//! What a layer is made of, and how it is drawn into the reference viewpoints.

use std::sync::Arc;

use crate::camera::Camera;
use crate::error::{IbrError, Result};
use crate::layer::cutout::CutOut;
use crate::render::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::render::view::{RenderSettings, ViewRenderer};

use super::composite::LayerDrawing;
use super::placement::Placement;

/// The source of a layer: the data its reference index selected.
///
/// Sources are shared (`Arc`) so that a Bevy component, a scene and the environment can hold the
/// same pixels without copying them.
#[derive(Clone, Debug)]
pub enum LayerSource {
    /// Reference views with depth in the layer's own frame: a depth image (one view), an image
    /// pair with correspondence (two), one frame of a video.
    Views(Arc<[ReferenceView]>),
    /// A cut-out image with a depth profile.
    CutOut(Arc<CutOut>),
}

impl LayerSource {
    /// A source from reference views.
    pub fn views(views: Vec<ReferenceView>) -> Self {
        LayerSource::Views(views.into())
    }

    /// The reference views of a background layer: they are the environment's reference
    /// viewpoints.
    pub(crate) fn background_views(&self) -> Result<Vec<ReferenceView>> {
        let views = match self {
            LayerSource::Views(v) => v.to_vec(),
            LayerSource::CutOut(c) => vec![c.reference_view(0, None)?],
        };
        match views.len() {
            0 => Err(IbrError::Invalid(
                "the background layer has no reference view".into(),
            )),
            1 | 2 => Ok(views),
            n => Err(IbrError::Invalid(format!(
                "the background layer has {n} reference views; it must have one or two"
            ))),
        }
    }

    /// The source's views in its own frame, with every covered pixel tagged `id`.
    fn own_views(
        &self,
        id: LayerId,
        background: Option<&ReferenceView>,
    ) -> Result<Vec<ReferenceView>> {
        let mut views = match self {
            LayerSource::Views(v) => v.to_vec(),
            LayerSource::CutOut(c) => vec![c.reference_view(id, background)?],
        };
        if views.is_empty() {
            return Err(IbrError::Invalid("layer has no reference view".into()));
        }
        for v in &mut views {
            v.frame
                .layer
                .iter_mut()
                .filter(|l| **l != NO_LAYER)
                .for_each(|l| *l = id);
        }
        Ok(views)
    }
}

/// Draws layers into the reference viewpoints, reusing one renderer's buffers.
#[derive(Debug, Default)]
pub(crate) struct Drawer {
    renderer: ViewRenderer,
}

impl Drawer {
    /// Places the layer and draws it into every reference camera. Returns the placed views and
    /// one drawing per camera.
    pub(crate) fn draw(
        &mut self,
        id: LayerId,
        source: &LayerSource,
        placement: &Placement,
        background: Option<&ReferenceView>,
        cameras: &[Camera],
        size: (u32, u32),
    ) -> Result<(Vec<ReferenceView>, Vec<LayerDrawing>)> {
        placement.validate()?;
        let own = source.own_views(id, background)?;
        let placed = own
            .iter()
            .map(|v| placement.place_view(v))
            .collect::<Result<Vec<_>>>()?;
        if id == 0 {
            // The background's views are the reference views: no resampling.
            let drawings = placed
                .iter()
                .map(|v| LayerDrawing::new(v.frame.clone()))
                .collect();
            return Ok((placed, drawings));
        }
        ensure_in_front(&placed, cameras)?;
        let refs: Vec<&ReferenceView> = placed.iter().collect();
        let settings = RenderSettings::default();
        let mut drawings = Vec::with_capacity(cameras.len());
        for camera in cameras {
            let out = self
                .renderer
                .render(&refs, camera, size.0, size.1, &settings)?;
            drawings.push(LayerDrawing::new(out.frame.clone()));
        }
        Ok((placed, drawings))
    }
}

/// Fails when no covered pixel of the placed layer lies in front of the first reference camera:
/// the user has put the layer behind the viewer.
fn ensure_in_front(placed: &[ReferenceView], cameras: &[Camera]) -> Result<()> {
    let Some(reference) = cameras.first() else {
        return Ok(());
    };
    let mut any = false;
    for v in placed {
        let f: &Frame = &v.frame;
        let w = f.width() as usize;
        // Stops at the first pixel in front, so a full scan happens only for a failing layer.
        for i in 0..f.len() {
            if f.layer[i] == NO_LAYER {
                continue;
            }
            let px = glam::DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let world = v.camera.back_project(px, f.depth[i] as f64);
            if reference.depth_of(world) > 0.0 {
                any = true;
                break;
            }
        }
        if any {
            break;
        }
    }
    if any {
        Ok(())
    } else {
        Err(IbrError::Degenerate(
            "the layer is entirely behind the reference cameras".into(),
        ))
    }
}
