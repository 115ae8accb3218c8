//! A new environment composed of independent layers (paper: "Compositing for multi-layered IBR").
//!
//! The first layer is the background and fixes the reference viewpoints (two for an image pair,
//! one for a single image with depth, as many as a list of views has). Every layer is drawn into
//! each of them; the drawings are merged by depth into the [`CachedComposite`], and novel views
//! are transferred from it with their holes filled by type
//! ([`EnvironmentRenderer`](crate::view::EnvironmentRenderer)), each from the composite views
//! nearest to it ([`crate::references`]).
//!
//! Layers are reference views with depth ([`LayerSource::Views`]: a depth image, an image pair,
//! one frame of a video, [`LayerSource::video`]), cut-outs with a depth profile
//! ([`LayerSource::CutOut`]), or 3-D models ([`Environment::add_model`]), which are rasterized
//! straight into every reference camera instead of being resampled from an image. A layer is
//! drawn into each reference view only over the rectangle it can cover there.
//!
//! Changes are cheap where the paper says they should be: [`Environment::set_placement`] marks one
//! layer dirty, and [`Environment::update`] redraws only dirty layers before re-merging. A layer
//! that fails (an empty mask, a pose behind the cameras, a NaN) keeps its error and is left out;
//! the others still render.

mod source;

use std::sync::Arc;

pub use crate::drawing::{CachedComposite, LayerDrawing, PixelRect};
use source::Content;
pub use source::LayerSource;

use crate::placement::Placement;

use crate::camera::{Camera, Pose};
use crate::error::{IbrError, Result};
use crate::frame::{LayerId, ReferenceView};
use crate::layer::matte::Matte;
use crate::layer::model::Model;

/// One layer of the environment.
#[derive(Debug)]
struct LayerSlot {
    name: String,
    source: Content,
    placement: Placement,
    dirty: bool,
    /// The placed source views (layer frame moved into the environment), for the direct method
    /// and for interlayer filling.
    placed: Vec<ReferenceView>,
    /// The layer drawn into each reference viewpoint.
    drawings: Vec<LayerDrawing>,
    /// A soft cut-out's edge, composited over each view.
    matte: Option<Matte>,
    error: Option<Arc<IbrError>>,
    draws: u64,
}

/// What [`Environment::update`] did.
#[derive(Debug, Default)]
pub struct UpdateReport {
    /// Layers that were redrawn into the reference viewpoints.
    pub redrawn: Vec<LayerId>,
    /// Layers that failed, with why (they are left out of the composite until changed).
    pub failed: Vec<(LayerId, Arc<IbrError>)>,
    /// Whether the composite was re-merged.
    pub merged: bool,
}

/// Layers, their placements, and the cached composite of them.
#[derive(Debug)]
pub struct Environment {
    layers: Vec<Option<LayerSlot>>,
    cameras: Vec<Camera>,
    size: (u32, u32),
    composite: CachedComposite,
    needs_merge: bool,
    /// Whether the next merge must redo every pixel (first merge, background redrawn, layer
    /// removed); otherwise only `changed` is re-merged.
    merge_all: bool,
    /// Per reference, the rectangle the redrawn layers covered before or after.
    changed: Vec<Option<PixelRect>>,
    drawer: source::Drawer,
    /// Which environment this is (unique in the process), for [`Environment::revision`].
    id: u64,
    /// Bumped by every change a view could show (see [`Environment::revision`]).
    revision: u64,
}

/// Ids of environments, so that a renderer can tell two of them apart.
static NEXT_ENVIRONMENT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

impl Environment {
    /// An environment whose background (layer 0) is `background`. Its reference views fix the
    /// reference viewpoints (one or more, see [`crate::references`]): they must all have the
    /// same size, valid cameras, and no two the same centre
    /// ([`check_cameras`](crate::references::check_cameras)).
    pub fn new(name: impl Into<String>, background: LayerSource) -> Result<Self> {
        let views = background.background_views()?;
        let first = &views[0];
        let size = (first.frame.width(), first.frame.height());
        for v in &views[1..] {
            if (v.frame.width(), v.frame.height()) != size {
                return Err(IbrError::SizeMismatch {
                    what: "background's second reference view".into(),
                    got_w: v.frame.width(),
                    got_h: v.frame.height(),
                    want_w: size.0,
                    want_h: size.1,
                });
            }
        }
        source::check_views(&views)?;
        let cameras = views.iter().map(|v| v.camera).collect();
        let mut env = Environment {
            layers: vec![],
            cameras,
            size,
            composite: CachedComposite::default(),
            needs_merge: true,
            merge_all: true,
            changed: Vec::new(),
            drawer: source::Drawer::default(),
            id: NEXT_ENVIRONMENT.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            revision: 0,
        };
        env.layers.push(Some(LayerSlot::new(
            name.into(),
            Content::Source(background),
            Placement::IDENTITY,
        )));
        Ok(env)
    }

    /// Adds a layer and returns its id; it is drawn at the next [`Environment::update`].
    pub fn add_layer(
        &mut self,
        name: impl Into<String>,
        source: LayerSource,
        placement: Placement,
    ) -> Result<LayerId> {
        let id = self
            .layers
            .iter()
            .skip(1)
            .position(Option::is_none)
            .map(|i| i + 1)
            .unwrap_or(self.layers.len());
        if id >= crate::frame::NO_LAYER as usize {
            return Err(IbrError::Invalid("too many layers".into()));
        }
        let slot = LayerSlot::new(name.into(), Content::from(source), placement);
        self.revision += 1;
        if id == self.layers.len() {
            self.layers.push(Some(slot));
        } else {
            self.layers[id] = Some(slot);
        }
        Ok(id as LayerId)
    }

    /// Removes a layer (not the background).
    pub fn remove_layer(&mut self, id: LayerId) -> Result<()> {
        if id == 0 {
            return Err(IbrError::Invalid(
                "the background layer cannot be removed".into(),
            ));
        }
        self.slot_mut(id)?;
        self.layers[id as usize] = None;
        self.revision += 1;
        self.needs_merge = true;
        self.merge_all = true;
        Ok(())
    }

    /// Moves, turns or scales a layer; only it is redrawn at the next update. The background's
    /// placement is fixed (it defines the frame) and cannot be changed.
    pub fn set_placement(&mut self, id: LayerId, placement: Placement) -> Result<()> {
        if id == 0 && placement != Placement::IDENTITY {
            return Err(IbrError::Invalid(
                "the background defines the frame and cannot be moved".into(),
            ));
        }
        let slot = self.slot_mut(id)?;
        if slot.placement != placement {
            slot.placement = placement;
            slot.dirty = true;
        }
        Ok(())
    }

    /// Replaces a layer's source (a new frame of a video, a reloaded file); only it is redrawn.
    /// Replacing the background's source must keep its reference cameras and size.
    pub fn set_source(&mut self, id: LayerId, source: LayerSource) -> Result<()> {
        if id == 0 {
            let views = source.background_views()?;
            let same_size = views
                .iter()
                .all(|v| (v.frame.width(), v.frame.height()) == self.size);
            if views.len() != self.cameras.len() || !same_size {
                return Err(IbrError::Invalid(
                    "a new background source must have the same reference views and size".into(),
                ));
            }
            source::check_views(&views)?;
            self.cameras = views.iter().map(|v| v.camera).collect();
        }
        let slot = self.slot_mut(id)?;
        slot.source = Content::from(source);
        slot.dirty = true;
        Ok(())
    }

    /// Adds a 3-D model layer and returns its id. A model is rasterized straight into each
    /// reference camera (no resampling of an image), and into the pixels of a view's
    /// interlayer holes that it covers. `placement` puts the model's frame (its own vision axes,
    /// see [`crate::layer::model`]) in the environment, like any layer's.
    pub fn add_model(
        &mut self,
        name: impl Into<String>,
        model: Arc<Model>,
        placement: Placement,
    ) -> Result<LayerId> {
        let id = self.add_layer(name, LayerSource::views(vec![]), placement)?;
        self.slot_mut(id)?.source = Content::Model(model);
        Ok(id)
    }

    /// Replaces a layer's source with a 3-D model (see [`Environment::add_model`]); only it is
    /// redrawn. The background cannot be a model.
    pub fn set_model(&mut self, id: LayerId, model: Arc<Model>) -> Result<()> {
        if id == 0 {
            return Err(IbrError::Invalid(
                "the background must be made of reference views, not a 3-D model".into(),
            ));
        }
        let slot = self.slot_mut(id)?;
        slot.source = Content::Model(model);
        slot.dirty = true;
        Ok(())
    }

    /// The model of a 3-D model layer.
    pub fn model(&self, id: LayerId) -> Option<&Arc<Model>> {
        match self.slot(id).map(|s| &s.source) {
            Some(Content::Model(m)) => Some(m),
            _ => None,
        }
    }

    /// The source of a layer made of views or a cut-out (`None` for a model or an absent id).
    pub fn source(&self, id: LayerId) -> Option<&LayerSource> {
        match self.slot(id).map(|s| &s.source) {
            Some(Content::Source(s)) => Some(s),
            _ => None,
        }
    }

    /// A layer's placement as it maps the layer into the world of the reference cameras (the
    /// placement is relative to the background's first camera; this composes the two).
    pub fn world_placement(&self, id: LayerId) -> Option<Placement> {
        let frame = self.cameras.first().map_or(Pose::IDENTITY, |c| c.pose);
        self.placement(id).map(|p| source::in_world(&p, &frame))
    }

    /// Redraws the dirty layers into the reference viewpoints and re-merges the composite if
    /// anything changed. A failing layer is reported and left out; the others are unaffected.
    ///
    /// The background is drawn first; when it changes, the layers whose depth profile follows
    /// the background ([`DepthProfile::Background`](crate::layer::cutout::DepthProfile)) are
    /// redrawn with it.
    pub fn update(&mut self) -> UpdateReport {
        let report = self.update_inner();
        if report.merged || !report.redrawn.is_empty() || !report.failed.is_empty() {
            self.revision += 1;
        }
        report
    }

    fn update_inner(&mut self) -> UpdateReport {
        let mut report = UpdateReport::default();
        if self.layers.is_empty() {
            return report;
        }
        let (first, rest) = self.layers.split_at_mut(1);
        if let Some(bg) = first[0].as_mut().filter(|s| s.dirty) {
            Self::redraw(
                &mut self.drawer,
                0,
                bg,
                None,
                &self.cameras,
                self.size,
                &mut report,
            );
            self.needs_merge = true;
            self.merge_all = true;
            for slot in rest.iter_mut().flatten() {
                if slot.source.follows_background() {
                    slot.dirty = true;
                }
            }
        }
        let background = first[0].as_ref().and_then(|s| s.placed.first());
        for (k, slot) in rest.iter_mut().enumerate() {
            let Some(slot) = slot.as_mut().filter(|s| s.dirty) else {
                continue;
            };
            let id = (k + 1) as LayerId;
            let before: Vec<Option<PixelRect>> = slot.drawings.iter().map(|d| d.bounds).collect();
            Self::redraw(
                &mut self.drawer,
                id,
                slot,
                background,
                &self.cameras,
                self.size,
                &mut report,
            );
            // What the layer covered before and covers now is all that can change.
            self.changed.resize(self.cameras.len(), None);
            for (r, changed) in self.changed.iter_mut().enumerate() {
                let now = slot.drawings.get(r).and_then(|d| d.bounds);
                for b in [before.get(r).copied().flatten(), now]
                    .into_iter()
                    .flatten()
                {
                    *changed = Some(match *changed {
                        None => b,
                        Some(c) => PixelRect {
                            x0: c.x0.min(b.x0),
                            y0: c.y0.min(b.y0),
                            x1: c.x1.max(b.x1),
                            y1: c.y1.max(b.y1),
                        },
                    });
                }
            }
            self.needs_merge = true;
        }
        if self.needs_merge {
            let drawings: Vec<Option<&[LayerDrawing]>> = self
                .layers
                .iter()
                .map(|s| {
                    s.as_ref()
                        .filter(|s| !s.drawings.is_empty())
                        .map(|s| s.drawings.as_slice())
                })
                .collect();
            self.changed.resize(self.cameras.len(), None);
            let merged = if self.merge_all {
                self.composite.merge(&self.cameras, self.size, &drawings)
            } else {
                self.composite
                    .merge_within(&self.cameras, self.size, &drawings, &self.changed)
            };
            match merged {
                Ok(()) => {
                    self.needs_merge = false;
                    self.merge_all = false;
                    self.changed.iter_mut().for_each(|c| *c = None);
                    report.merged = true;
                }
                Err(e) => report.failed.push((0, Arc::new(e))),
            }
        }
        report
    }

    fn redraw(
        drawer: &mut source::Drawer,
        id: LayerId,
        slot: &mut LayerSlot,
        background: Option<&ReferenceView>,
        cameras: &[Camera],
        size: (u32, u32),
        report: &mut UpdateReport,
    ) {
        slot.dirty = false;
        slot.draws += 1;
        match drawer.draw(id, &slot.source, &slot.placement, background, cameras, size) {
            Ok((placed, drawings, matte)) => {
                slot.placed = placed;
                slot.drawings = drawings;
                slot.matte = matte;
                slot.error = None;
                report.redrawn.push(id);
            }
            Err(e) => {
                let e = Arc::new(e);
                slot.placed.clear();
                slot.drawings.clear();
                slot.matte = None;
                slot.error = Some(e.clone());
                report.failed.push((id, e));
            }
        }
    }

    /// A process-wide identity of this environment and a count of the changes made to it: two
    /// calls that return the same pair see the same layers, placements, drawings and composite,
    /// so a view of it from the same camera with the same settings would render the same
    /// frame. Every `&mut` call that can change a layer moves the count on (even one that
    /// fails or changes nothing), and so does an [`Environment::update`] that redrew, failed
    /// or re-merged anything. [`EnvironmentRenderer`](crate::view::EnvironmentRenderer) uses
    /// it to skip views that did not change.
    pub fn revision(&self) -> (u64, u64) {
        (self.id, self.revision)
    }

    /// The cached composite (valid after the first [`Environment::update`]).
    pub fn composite(&self) -> &CachedComposite {
        &self.composite
    }

    /// The background's reference cameras.
    pub fn reference_cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// Size of the reference views.
    pub fn reference_size(&self) -> (u32, u32) {
        self.size
    }

    /// Ids of the layers present (including failed ones).
    pub fn layer_ids(&self) -> Vec<LayerId> {
        (0..self.layers.len())
            .filter(|&i| self.layers[i].is_some())
            .map(|i| i as LayerId)
            .collect()
    }

    /// A layer's name.
    pub fn layer_name(&self, id: LayerId) -> Option<&str> {
        self.slot(id).map(|s| s.name.as_str())
    }

    /// A layer's placement.
    pub fn placement(&self, id: LayerId) -> Option<Placement> {
        self.slot(id).map(|s| s.placement)
    }

    /// Why a layer failed at its last draw, if it did.
    pub fn layer_error(&self, id: LayerId) -> Option<&IbrError> {
        self.slot(id).and_then(|s| s.error.as_deref())
    }

    /// How many times a layer has been drawn into the reference viewpoints.
    pub fn draw_count(&self, id: LayerId) -> u64 {
        self.slot(id).map_or(0, |s| s.draws)
    }

    /// A layer's drawings into the reference viewpoints (empty when absent or failed).
    pub fn drawings(&self, id: LayerId) -> &[LayerDrawing] {
        self.slot(id).map_or(&[], |s| s.drawings.as_slice())
    }

    /// A layer's source views placed in the environment (empty when absent or failed).
    pub fn placed_views(&self, id: LayerId) -> &[ReferenceView] {
        self.slot(id).map_or(&[], |s| s.placed.as_slice())
    }

    /// A layer's soft edge (a cut-out with [`MatteMode::Soft`](crate::layer::cutout::MatteMode)
    /// and partly covered pixels), composited over every view of the environment; `None` for
    /// every other layer.
    pub fn matte(&self, id: LayerId) -> Option<&Matte> {
        self.slot(id).and_then(|s| s.matte.as_ref())
    }

    fn slot(&self, id: LayerId) -> Option<&LayerSlot> {
        self.layers.get(id as usize).and_then(Option::as_ref)
    }

    /// The slot of layer `id`, about to be changed (the revision moves on).
    fn slot_mut(&mut self, id: LayerId) -> Result<&mut LayerSlot> {
        self.revision += 1;
        self.layers
            .get_mut(id as usize)
            .and_then(Option::as_mut)
            .ok_or_else(|| IbrError::Invalid(format!("no layer with id {id}")))
    }
}

impl LayerSlot {
    fn new(name: String, source: Content, placement: Placement) -> Self {
        LayerSlot {
            name,
            source,
            placement,
            dirty: true,
            placed: vec![],
            drawings: vec![],
            matte: None,
            error: None,
            draws: 0,
        }
    }
}
