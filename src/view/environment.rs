//! Novel views of an environment: from the cached composite with holes filled by type, or by the
//! direct layer-by-layer method.
//!
//! One view by the cached method, in order:
//! 1. forward transfer of the composite pair, hole classification, and EWA fill of the
//!    intralayer holes ([`ViewRenderer`]). The
//!    magnification cracks of a layer are intralayer holes of that layer even where they run
//!    into a disocclusion between layers (see [`crate::holes`]), so the EWA fill closes
//!    them from that layer and no farther layer's hidden samples show through them;
//! 2. cached method: the interlayer fill (forward or inverse mapping) from the layers' hidden
//!    pixels; then 3-D model layers are rasterized at the interlayer hole pixels (depth-tested)
//!    and at the intralayer hole pixels they border alone (where the rasterized model replaces
//!    the EWA estimate of its surface);
//! 3. the interlayer pixels no layer saw are extended from the farther layer around them;
//! 4. completion ([`RenderSettings::completion`], on by default): every pixel still empty
//!    (beyond every reference, out of the EWA's reach) takes a value from the farther side of
//!    its hole ([`crate::fill::completion`]);
//! 5. the soft edges of cut-outs are composited over the filled view by their coverage
//!    ([`crate::layer::matte`]; both methods).
//!
//! No fill mixes two layers in one pixel: step 3 averages pixels of one layer only, step 2
//! copies one sample; only step 5 blends, an edge's coverage over what is behind it.
//!
//! The direct method ([`RenderMethod::Direct`]) is the paper's "each layer is reprojected
//! separately, and the reprojected layers are combined": every layer's own placed views are
//! rendered alone by the single-layer pipeline (transfer, classification, EWA fill of that
//! layer's holes) over the rectangle of the view the layer can reach, and the rectangles are
//! merged by depth (the nearest sample wins whole); then the pixels no layer covered are
//! classified, and steps 3 and 4 apply to them.

use std::time::Instant;

use glam::DVec2;

use crate::camera::Camera;
use crate::error::{IbrError, Result};
use crate::frame::{Frame, LayerId, NO_LAYER, ReferenceView, check_size};
use crate::holes::{HoleKind, HoleMap, classify};
use crate::layer::matte::{Matte, MatteCompositor};
use crate::layer::model::ModelRenderer;
use crate::single_view::{RenderSettings, RenderStats, RenderedView, StageTimes, ViewRenderer};
use crate::transfer::TransferMap;

use crate::composite::{Environment, LayerDrawing, PixelRect};
use crate::fill::interlayer::{
    InterlayerScratch, InterlayerStats, fill_forward_from, fill_inverse_from,
};
use crate::fill::layer_inverse::fill_inverse_layers;

/// How a novel view is produced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum RenderMethod {
    /// Transfer the cached composite pair, then fill holes by type (the paper's method): one
    /// transfer of the view's size, whatever the number of layers, and the layers' own data only
    /// at the interlayer holes.
    #[default]
    Cached,
    /// The paper's direct layer-by-layer method, its baseline: every layer is rendered on its
    /// own from its placed views ([`Environment::placed_views`]) by the single-layer pipeline
    /// (transfer, hole classification, EWA fill of that layer's intralayer holes, kept to the
    /// layer's outline as its drawings into the composite are), over the rectangle of the view
    /// its samples can reach, and the layers are merged by depth (per pixel the nearest sample
    /// wins, never a blend; ties to the lower layer id, as in the composite). A 3-D model layer
    /// takes part through its drawings into the reference cameras, which are its placed views.
    /// The interlayer fill does not apply (every layer shows all it has); the pixels no layer
    /// covered are classified and [`ViewSettings::extend_unseen`] still applies to them.
    ///
    /// Cost: a complete rendering of every layer, including the pixels that nearer layers then
    /// overwrite, plus one classification of the merged view: the background's render alone
    /// costs about what the cached method's whole transfer does.
    Direct,
}

/// How interlayer holes are filled (cached method only).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum InterlayerFill {
    /// Leave them.
    Off,
    /// Forward mapping of the layers' unexposed pixels.
    #[default]
    Forward,
    /// Inverse mapping by epipolar search in the layers' drawings into the composite's
    /// reference viewpoints (the data the forward fill transfers: on exact data the two agree).
    Inverse,
    /// Inverse mapping by epipolar search in each layer's own reference views (its images and
    /// depth), as the paper describes it ([`crate::fill::layer_inverse`]): free of the
    /// composite's resampling, but every error of the layer's own depth shows in the hole.
    InverseLayers,
}

/// Settings of an environment view.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ViewSettings {
    /// Cached composite or direct.
    pub method: RenderMethod,
    /// Transfer order, intralayer (EWA) fill and their parameters.
    pub render: RenderSettings,
    /// Interlayer hole filling.
    pub interlayer: InterlayerFill,
    /// How far (pixels) a reference pixel may land from a hole pixel to be taken by the inverse
    /// method.
    pub inverse_tolerance: f64,
    /// Fill interlayer hole pixels that no layer sees (unseen from every reference viewpoint)
    /// from the farther layer that borders them, by extending it inward. Never a blend.
    pub extend_unseen: bool,
}

impl Default for ViewSettings {
    fn default() -> Self {
        ViewSettings {
            method: RenderMethod::Cached,
            render: RenderSettings::default(),
            interlayer: InterlayerFill::Forward,
            inverse_tolerance: 0.75,
            extend_unseen: true,
        }
    }
}

/// What one environment view did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ViewStats {
    /// Transfer, classification and EWA.
    pub render: RenderStats,
    /// The interlayer fill.
    pub interlayer: InterlayerStats,
    /// Interlayer pixels filled by extending the farther bordering layer.
    pub extended: usize,
    /// Hole pixels that were magnification cracks of one layer (see
    /// [`HoleMap::crack_count`](crate::holes::HoleMap::crack_count)): intralayer, filled
    /// by EWA from that layer.
    pub cracks: usize,
    /// Hole pixels drawn by rasterizing 3-D model layers there (cached method).
    pub model_fragments: usize,
    /// View pixels the soft edges of cut-outs changed (see [`crate::layer::matte`]).
    pub matte: usize,
    /// Layers rendered on their own (direct method).
    pub layers: usize,
    /// Pixels of the rectangles the layers were rendered into, summed over the layers (direct
    /// method): its work, against the view's size for the cached method.
    pub layer_pixels: usize,
    /// Layers whose render failed and were left out (direct method; see
    /// [`EnvironmentRenderer::layer_failures`]).
    pub failed_layers: usize,
    /// Pixels a layer's intralayer fill covered outside the layer and that were uncovered
    /// again (direct method): the hole in a ring-shaped cut-out, a wide notch in its outline.
    pub outside_layer: usize,
    /// Whether the last [`EnvironmentRenderer::render`] reused the render before it: same
    /// environment [revision](crate::composite::Environment::revision), camera, size and
    /// settings, so nothing was rendered and the output (and these counts) are the previous
    /// ones.
    pub reused: bool,
}

impl ViewStats {
    /// Whether the render drew nothing of any layer: no reference sample landed in the view and
    /// no model fragment was drawn (the camera looks away from the layers, they are all behind
    /// it, or its focal length puts them outside the image), so the frame is only the
    /// background colour. See [`ViewStats::warning`].
    pub fn sees_nothing(&self) -> bool {
        self.render.covered == 0 && self.model_fragments == 0
    }

    /// The warning to show for this render, if any: [`ViewStats::sees_nothing`].
    pub fn warning(&self) -> Option<&'static str> {
        self.sees_nothing().then_some(
            "the camera sees nothing: no sample of any layer lands in the view (it looks away \
             from the layers, or they are behind it); the frame is only the background colour",
        )
    }
}

/// What the last successful render was of: the same key renders the same frame.
#[derive(Clone, Copy, Debug, PartialEq)]
struct RenderKey {
    environment: (u64, u64),
    camera: Camera,
    width: u32,
    height: u32,
    settings: ViewSettings,
}

/// Renders views of an [`Environment`], reusing its buffers from frame to frame.
#[derive(Debug)]
pub struct EnvironmentRenderer {
    view: ViewRenderer,
    /// The direct method renders one layer at a time with this one, into the layer's rectangle.
    layer: ViewRenderer,
    /// Whether the direct method renders a layer over its footprint only (else the whole view).
    footprint: bool,
    failures: Vec<(LayerId, IbrError)>,
    /// The direct method's maps from a layer's rectangle back into its placed views.
    back: Vec<TransferMap>,
    scratch: InterlayerScratch,
    mask: Vec<bool>,
    unseen: Vec<(u16, u32)>,
    /// Depths of the EWA-filled pixels a model may replace, put back where it does not.
    saved: Vec<(u32, f32)>,
    models: ModelRenderer,
    mattes: MatteCompositor,
    stats: ViewStats,
    times: StageTimes,
    last: Option<RenderKey>,
}

impl Default for EnvironmentRenderer {
    fn default() -> Self {
        EnvironmentRenderer {
            view: ViewRenderer::new(),
            layer: ViewRenderer::new(),
            footprint: true,
            failures: Vec::new(),
            back: Vec::new(),
            scratch: InterlayerScratch::default(),
            mask: Vec::new(),
            unseen: Vec::new(),
            saved: Vec::new(),
            models: ModelRenderer::default(),
            mattes: MatteCompositor::new(),
            stats: ViewStats::default(),
            times: StageTimes::default(),
            last: None,
        }
    }
}

impl EnvironmentRenderer {
    /// A renderer with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether the direct method renders each layer over the rectangle of the view its samples
    /// can reach (`true`, the default) or over the whole view. Both give the same frame (the
    /// rectangle is conservative and wide enough that the hole classification sees the same
    /// neighbourhoods); the whole view is the reference the rectangles are tested against.
    pub fn set_direct_footprint(&mut self, on: bool) {
        self.footprint = on;
        self.last = None;
    }

    /// The layers the last direct render left out because their render failed, with why (a
    /// layer that failed at [`Environment::update`] has no placed views and is not listed).
    pub fn layer_failures(&self) -> &[(LayerId, IbrError)] {
        &self.failures
    }

    /// Renders the environment from `camera` into a `width x height` view. The result's
    /// `holes` is the classification before any filling by the cached method, and the
    /// classification of what no layer covered by the direct one (see
    /// [`RenderMethod::Direct`]; there the transfer record, [`RenderedView::transfer`], is
    /// empty, each layer having had its own).
    pub fn render(
        &mut self,
        env: &Environment,
        camera: &Camera,
        width: u32,
        height: u32,
        settings: &ViewSettings,
    ) -> Result<&RenderedView> {
        let key = RenderKey {
            environment: env.revision(),
            camera: *camera,
            width,
            height,
            settings: *settings,
        };
        if self.last == Some(key) {
            self.stats.reused = true;
            return Ok(self.view.output());
        }
        self.last = None;
        self.render_fresh(env, camera, width, height, settings)?;
        self.last = Some(key);
        Ok(self.view.output())
    }

    /// Forgets the last render, so that the next [`EnvironmentRenderer::render`] renders even
    /// when nothing changed.
    pub fn invalidate(&mut self) {
        self.last = None;
    }

    /// How long each stage of the last render took (all zero after a reused one, see
    /// [`ViewStats::reused`]).
    pub fn times(&self) -> StageTimes {
        self.times
    }

    fn render_fresh(
        &mut self,
        env: &Environment,
        camera: &Camera,
        width: u32,
        height: u32,
        settings: &ViewSettings,
    ) -> Result<()> {
        self.stats = ViewStats::default();
        self.times = StageTimes::default();
        self.failures.clear();
        match settings.method {
            RenderMethod::Direct => self.render_direct(env, camera, width, height, settings)?,
            RenderMethod::Cached => {
                let refs: Vec<&ReferenceView> = env.composite().views.iter().collect();
                self.render_view(&refs, camera, width, height, settings)?;
                self.times = self.view.output().times;
                let t = Instant::now();
                if self.interlayer_mask() {
                    self.fill_interlayer(env, camera, settings)?;
                }
                self.times.interlayer = t.elapsed();
                if settings.interlayer != InterlayerFill::Off {
                    let t = Instant::now();
                    self.fill_models(env, camera)?;
                    self.times.models = t.elapsed();
                }
            }
        }
        let out = self.view.output_mut();
        if settings.method == RenderMethod::Cached {
            self.stats.render = out.stats;
            self.stats.cracks = out.holes.crack_count();
        }
        if settings.extend_unseen {
            let t = Instant::now();
            self.stats.extended =
                extend_unseen(out, settings.render.depth_tolerance, &mut self.unseen);
            self.times.extend = t.elapsed();
        }
        let t = Instant::now();
        self.view.finish(&settings.render);
        self.times.completion = t.elapsed();
        let done = self.view.output().stats;
        self.stats.render.completed = done.completed;
        self.stats.render.empty = done.empty;
        let t = Instant::now();
        let mattes: Vec<&Matte> = env
            .layer_ids()
            .into_iter()
            .filter_map(|id| env.matte(id))
            .collect();
        if !mattes.is_empty() {
            self.stats.matte = self.mattes.composite(
                &mut self.view.output_mut().frame,
                camera,
                &mattes,
                settings.render.depth_tolerance,
            );
        }
        self.times.matte = t.elapsed();
        Ok(())
    }

    /// Renders the environment by the direct method (see [`RenderMethod::Direct`]).
    ///
    /// The output's `holes` are the merged view's: the pixels that no layer covered, after each
    /// layer filled its own intralayer holes, classified by the layers around them. Its
    /// transfer record ([`RenderedView::transfer`]) is empty: each layer had its own, in its
    /// own rectangle. The stats sum the layers'
    /// renders (`covered`, `filled`, `extrapolated`, `unfilled` and the cracks count each
    /// layer's own pixels, so overlapping layers count once each), except `holes`, the merged
    /// view's.
    fn render_direct(
        &mut self,
        env: &Environment,
        camera: &Camera,
        width: u32,
        height: u32,
        settings: &ViewSettings,
    ) -> Result<()> {
        // What would fail every layer fails the view.
        check_size(width, height)?;
        crate::view::validate_virtual(camera)?;
        let rs = &settings.render;
        rs.ewa.validate()?;
        rs.transfer().validate()?;
        // Emptied without a render: classifying an empty view costs more than all the
        // cut-outs together.
        self.view.reset(width, height)?;
        let pad = rs.exterior_margin as u32 + FOOTPRINT_PAD;
        let mut refs: Vec<&ReferenceView> = Vec::new();
        let mut sum = RenderStats::default();
        for id in env.layer_ids() {
            let views = env.placed_views(id);
            if views.is_empty() {
                continue;
            }
            let full = PixelRect {
                x0: 0,
                y0: 0,
                x1: width,
                y1: height,
            };
            let rect = if self.footprint {
                match footprint(views, camera, width, height, pad) {
                    Some(r) => r,
                    // Nothing of the layer can land in the view.
                    None => continue,
                }
            } else {
                full
            };
            let mut crop = *camera;
            crop.intrinsics.principal -= DVec2::new(rect.x0 as f64, rect.y0 as f64);
            refs.clear();
            refs.extend(views.iter());
            let (cw, ch) = (rect.x1 - rect.x0, rect.y1 - rect.y0);
            // Each layer alone is not completed: what it leaves empty may be another layer's.
            let rendered = match self.layer.render_uncompleted(&refs, &crop, cw, ch, rs) {
                // The background's drawings are its own views, filled wherever they lack a
                // sample; the other layers' are kept to their outline, here as there.
                Ok(_) if id == 0 => Ok(0),
                Ok(_) => {
                    let layer = self.layer.output_mut();
                    keep_fill_inside(&mut layer.frame, &layer.holes, &crop, views, &mut self.back)
                }
                Err(e) => Err(e),
            };
            match rendered {
                Ok(outside) => {
                    let layer = self.layer.output();
                    self.stats.outside_layer += outside;
                    merge_by_depth(&mut self.view.output_mut().frame, &layer.frame, rect);
                    let s = layer.stats;
                    self.times.transfer += layer.times.transfer;
                    self.times.classify += layer.times.classify;
                    self.times.intralayer += layer.times.intralayer;
                    sum.covered += s.covered;
                    sum.filled += s.filled;
                    sum.extrapolated += s.extrapolated;
                    sum.unfilled += s.unfilled;
                    self.stats.cracks += layer.holes.crack_count();
                    self.stats.layers += 1;
                    self.stats.layer_pixels += (cw * ch) as usize;
                }
                Err(e) => self.failures.push((id, e)),
            }
        }
        self.stats.failed_layers = self.failures.len();
        let out = self.view.output_mut();
        let t = Instant::now();
        out.holes.set_exterior_margin(rs.exterior_margin);
        classify(&out.frame, &mut out.holes);
        sum.holes = out.holes.counts();
        self.times.classify += t.elapsed();
        out.stats = sum;
        self.stats.render = sum;
        Ok(())
    }

    /// Statistics of the last render.
    pub fn stats(&self) -> ViewStats {
        self.stats
    }

    /// The indices (into the composite's reference views) of the references the last cached
    /// render was transferred from, increasing ([`ViewRenderer::selected`]); its interlayer fill
    /// reads only those.
    pub fn selected(&self) -> &[usize] {
        self.view.selected()
    }

    /// The last render.
    pub fn output(&self) -> &RenderedView {
        self.view.output()
    }

    /// Transfer and classification, then the intralayer fill: the cracks of each layer across
    /// the crack, the other intralayer holes by EWA ([`ViewRenderer`]).
    fn render_view(
        &mut self,
        refs: &[&ReferenceView],
        camera: &Camera,
        width: u32,
        height: u32,
        settings: &ViewSettings,
    ) -> Result<()> {
        // Completed at the end of the environment's pipeline, after the interlayer fill.
        self.view
            .render_uncompleted(refs, camera, width, height, &settings.render)
    }

    /// Marks the interlayer hole pixels (the EWA fill leaves them empty), visiting only
    /// those; returns whether there is one.
    fn interlayer_mask(&mut self) -> bool {
        let out = self.view.output();
        self.mask.clear();
        self.mask.resize(out.frame.len(), false);
        let mut any = false;
        for p in out.holes.pixels_of_kind(HoleKind::Interlayer) {
            let p = p as usize;
            if out.frame.layer.get(p) == Some(&NO_LAYER) {
                self.mask[p] = true;
                any = true;
            }
        }
        any
    }

    fn fill_interlayer(
        &mut self,
        env: &Environment,
        camera: &Camera,
        settings: &ViewSettings,
    ) -> Result<()> {
        if settings.interlayer == InterlayerFill::Off {
            return Ok(());
        }
        // Only the references the view was transferred from: the others' hidden pixels would
        // cost a transfer each, and the view was not rendered from them.
        let used = self.view.selected().to_vec();
        let out = self.view.output_mut();
        let ids = env.layer_ids();
        let max = ids.iter().copied().max().unwrap_or(0) as usize;
        let drawings: Vec<&[LayerDrawing]> =
            (0..=max).map(|id| env.drawings(id as LayerId)).collect();
        self.stats.interlayer = match settings.interlayer {
            InterlayerFill::Forward => fill_forward_from(
                &mut out.frame,
                &self.mask,
                camera,
                env.composite(),
                &drawings,
                &used,
                &mut self.scratch,
            )?,
            InterlayerFill::Inverse => fill_inverse_from(
                &mut out.frame,
                &self.mask,
                camera,
                env.composite(),
                &drawings,
                &used,
                settings.inverse_tolerance,
            )?,
            InterlayerFill::InverseLayers => {
                let placed: Vec<&[ReferenceView]> = (0..=max)
                    .map(|id| env.placed_views(id as LayerId))
                    .collect();
                fill_inverse_layers(
                    &mut out.frame,
                    &self.mask,
                    camera,
                    &placed,
                    settings.inverse_tolerance,
                )?
            }
            InterlayerFill::Off => InterlayerStats::default(),
        };
        Ok(())
    }

    /// Rasterizes the 3-D model layers at the interlayer hole pixels, depth-tested against what
    /// the interlayer fill put there, and at the pixels of the intralayer holes that a model
    /// layer alone borders, where the model replaces the EWA estimate of its own surface. A
    /// model needs no hidden samples: it is drawn at the hole pixels themselves.
    fn fill_models(&mut self, env: &Environment, camera: &Camera) -> Result<()> {
        let ids = env.layer_ids();
        let models: Vec<(LayerId, &std::sync::Arc<crate::layer::model::Model>, _)> = ids
            .iter()
            .filter(|&&id| env.layer_error(id).is_none())
            .filter_map(|&id| Some((id, env.model(id)?, env.world_placement(id)?)))
            .collect();
        if models.is_empty() {
            return Ok(());
        }
        let out = self.view.output_mut();
        self.saved.clear();
        for c in out.holes.components() {
            let border = out.holes.border_layers(c);
            if c.kind != HoleKind::Intralayer || !models.iter().any(|m| border == [m.0]) {
                continue;
            }
            for &p in out.holes.component_pixels(c) {
                let i = p as usize;
                if out.frame.layer[i] != NO_LAYER {
                    self.saved.push((p, out.frame.depth[i]));
                    out.frame.depth[i] = f32::INFINITY;
                }
                self.mask[i] = true;
            }
        }
        for (id, model, placement) in models {
            let stats = self.models.render_masked(
                model,
                camera,
                &placement,
                id,
                &self.mask,
                &mut out.frame,
            )?;
            self.stats.model_fragments += stats.fragments;
        }
        for &(p, z) in &self.saved {
            let d = &mut out.frame.depth[p as usize];
            if *d == f32::INFINITY {
                *d = z;
            }
        }
        Ok(())
    }
}

/// Pixels added around a layer's projected footprint beyond the hole classification's exterior
/// margin: the landing pixel of a sample is the floor of its position, and the transfer maps
/// from the trilinear tensor agree with the calibrated projection used for the footprint only up
/// to rounding. Past the margin, a layer's surroundings in its rectangle reach the exterior core
/// as they do in the whole view, so its holes are classified (and filled) alike.
const FOOTPRINT_PAD: u32 = 3;

/// The rectangle of a `width x height` view from `camera` that a layer's placed `views` can
/// cover: every sample of a view lies in the frustum slab spanned by its image rectangle between
/// the least and the greatest depth of its samples, whose projection is inside the convex hull
/// of the projected corners of the slab. Widened by `pad`, clipped to the view; the whole view
/// when a corner is at or behind the camera (or the box is not finite); `None` when the box
/// misses the view.
fn footprint(
    views: &[ReferenceView],
    camera: &Camera,
    width: u32,
    height: u32,
    pad: u32,
) -> Option<PixelRect> {
    let whole = PixelRect {
        x0: 0,
        y0: 0,
        x1: width,
        y1: height,
    };
    let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
    for v in views {
        let Some((zmin, zmax)) = depth_range(&v.frame) else {
            continue;
        };
        let (w, h) = (v.frame.width() as f64, v.frame.height() as f64);
        for z in [zmin, zmax] {
            for corner in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)] {
                let world = v
                    .camera
                    .back_project(DVec2::new(corner.0, corner.1), z as f64);
                if !(camera.depth_of(world) > 0.0) {
                    return Some(whole);
                }
                let Some(p) = camera.project(world).filter(|p| p.is_finite()) else {
                    return Some(whole);
                };
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
    }
    if !(lo.x <= hi.x && lo.y <= hi.y) {
        // No view has a sample.
        return None;
    }
    let pad = pad as f64;
    let (w, h) = (width as f64, height as f64);
    let x0 = (lo.x.floor() - pad).clamp(0.0, w);
    let y0 = (lo.y.floor() - pad).clamp(0.0, h);
    let x1 = (hi.x.floor() + 1.0 + pad).clamp(0.0, w);
    let y1 = (hi.y.floor() + 1.0 + pad).clamp(0.0, h);
    (x1 > x0 && y1 > y0).then_some(PixelRect {
        x0: x0 as u32,
        y0: y0 as u32,
        x1: x1 as u32,
        y1: y1 as u32,
    })
}

/// Uncovers the pixels of a layer rendered alone (from `camera`) that its intralayer fill
/// covered although they lie outside the layer, and returns how many. In the layer's own render
/// whatever its outline encloses is bordered by the layer alone, so the hole in a ring-shaped
/// cut-out or a notch narrower than the exterior margin is an intralayer hole and the fill
/// extends the layer over it; merged by depth, that would hide what shows through. (In the
/// composite the drawings are kept to the layer's outline alike, and such a hole there shows
/// what is behind.) A filled pixel stays when its centre, at its filled depth, comes back to a
/// covered pixel of one of the layer's placed `views`. Cracks (runs of at most two pixels
/// between samples of the layer) are left filled: they are the sampling gaps of a magnified
/// surface, and checking their hundreds of thousands of pixels would cost more than it finds.
fn keep_fill_inside(
    frame: &mut Frame,
    holes: &HoleMap,
    camera: &Camera,
    views: &[ReferenceView],
    back: &mut Vec<TransferMap>,
) -> Result<usize> {
    back.clear();
    for v in views {
        back.push(TransferMap::new(camera, &v.camera)?);
    }
    let w = frame.width() as usize;
    let mut n = 0;
    for p in holes.pixels_of_kind(HoleKind::Intralayer) {
        let i = p as usize;
        if holes.is_crack(i) || !frame.is_covered(i) || !(frame.depth[i] > 0.0) {
            continue;
        }
        let px = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let rho = 1.0 / frame.depth[i] as f64;
        let inside = views.iter().zip(back.iter()).any(|(v, m)| {
            let Some((q, _)) = m.apply(px, rho) else {
                return false;
            };
            let f = &v.frame;
            let (vw, vh) = (f.width() as f64, f.height() as f64);
            // The fill reaches a little past the last samples at the image border (the gap
            // between a view's last samples and the frame edge): within a pixel of the image,
            // the border pixel decides.
            let m = EDGE_REACH;
            if !(q.x >= -m && q.y >= -m && q.x < vw + m && q.y < vh + m) {
                return false;
            }
            let qx = q.x.floor().clamp(0.0, vw - 1.0);
            let qy = q.y.floor().clamp(0.0, vh - 1.0);
            f.is_covered(f.index(qx as u32, qy as u32))
        });
        if !inside {
            frame.layer[i] = NO_LAYER;
            frame.color[i] = [0; 4];
            frame.depth[i] = 0.0;
            n += 1;
        }
    }
    Ok(n)
}

/// How far (reference pixels) outside a view's image the preimage of a filled pixel may lie and
/// still count as inside, at the border pixel.
const EDGE_REACH: f64 = 1.0;

/// The least and greatest depth of a frame's samples (covered, finite, positive).
fn depth_range(f: &Frame) -> Option<(f32, f32)> {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for (&z, &l) in f.depth.iter().zip(&f.layer) {
        if l != NO_LAYER && z > 0.0 && z.is_finite() {
            lo = lo.min(z);
            hi = hi.max(z);
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// Merges one layer's render, the rectangle `rect` of the view, into `out` by depth: where the
/// layer has a sample nearer than what `out` holds (or `out` holds none), the sample replaces
/// it whole (colour, depth, layer); ties go to the lower layer id, as in the composite.
fn merge_by_depth(out: &mut Frame, layer: &Frame, rect: PixelRect) {
    let w = out.width() as usize;
    let lw = layer.width() as usize;
    let (x0, x1) = (rect.x0 as usize, rect.x1 as usize);
    for (ly, y) in (rect.y0 as usize..rect.y1 as usize).enumerate() {
        let row = y * w + x0..y * w + x1;
        let lrow = ly * lw..ly * lw + (x1 - x0);
        let (color, depth, ids) = (
            &mut out.color[row.clone()],
            &mut out.depth[row.clone()],
            &mut out.layer[row],
        );
        let (lc, ld, ll) = (
            &layer.color[lrow.clone()],
            &layer.depth[lrow.clone()],
            &layer.layer[lrow],
        );
        for k in 0..ids.len() {
            let (l, o) = (ll[k], ids[k]);
            if l == NO_LAYER {
                continue;
            }
            if o == NO_LAYER || ld[k] < depth[k] || (ld[k] == depth[k] && l < o) {
                color[k] = lc[k];
                depth[k] = ld[k];
                ids[k] = l;
            }
        }
    }
}

/// Interlayer hole pixels still empty (no layer saw what they show) are filled from the farther
/// layer that borders them: each takes the mean of the covered pixels around it (the ring at
/// distance 1, or 2 when that ring has none) of
/// its anchor's layer and surface (depth within `tolerance` of the anchor's), nearest to the
/// hole's rim first, so that the fill grows inward from that layer alone. Nothing is blended
/// across layers.
fn extend_unseen(out: &mut RenderedView, tolerance: f32, todo: &mut Vec<(u16, u32)>) -> usize {
    // `todo` is the renderer's, so its capacity is reused from frame to frame.
    // Only the interlayer components' pixels are visited: work per hole pixel, not per frame
    // pixel. Sorted by (distance, pixel), the order does not depend on how they were listed.
    todo.clear();
    for c in out.holes.components() {
        if c.kind != HoleKind::Interlayer {
            continue;
        }
        todo.extend(
            out.holes
                .component_pixels(c)
                .iter()
                .filter(|&&i| out.frame.layer[i as usize] == NO_LAYER)
                .filter_map(|&i| out.holes.anchor(i as usize).map(|(_, d)| (d, i))),
        );
    }
    todo.sort_unstable();
    let f = &mut out.frame;
    let (w, h) = (f.width() as i64, f.height() as i64);
    let mut n = 0;
    for &(_, i) in todo.iter() {
        let i = i as usize;
        let Some((a, _)) = out.holes.anchor(i) else {
            continue;
        };
        if f.layer[a] == NO_LAYER {
            continue;
        }
        let (la, za) = (f.layer[a], f.depth[a]);
        let (x, y) = (i as i64 % w, i as i64 / w);
        let (mut acc, mut wsum, mut zsum) = ([0.0f32; 4], 0.0f32, 0.0f32);
        // The ring at distance 1, or 2 when that has nothing of the layer.
        for r in 1..=2i64 {
            for dy in -r..=r {
                for dx in -r..=r {
                    let (qx, qy) = (x + dx, y + dy);
                    if dx.abs().max(dy.abs()) != r || qx < 0 || qy < 0 || qx >= w || qy >= h {
                        continue;
                    }
                    let q = (qy * w + qx) as usize;
                    if f.layer[q] != la || (f.depth[q] - za).abs() > tolerance * za {
                        continue;
                    }
                    let wt = 1.0 / (dx * dx + dy * dy) as f32;
                    for ch in 0..4 {
                        acc[ch] += wt * f.color[q][ch] as f32;
                    }
                    wsum += wt;
                    zsum += wt * f.depth[q];
                }
            }
            if wsum > 0.0 {
                break;
            }
        }
        if wsum > 0.0 {
            f.color[i] = acc.map(|v| (v / wsum).round() as u8);
            f.depth[i] = zsum / wsum;
        } else {
            f.color[i] = f.color[a];
            f.depth[i] = za;
        }
        f.layer[i] = la;
        n += 1;
    }
    n
}
