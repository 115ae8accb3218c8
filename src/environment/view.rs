//! Novel views of an environment: from the cached composite with holes filled by type, or by the
//! direct layer-by-layer method.
//!
//! One view, in order:
//! 1. forward transfer of the references (the composite pair, or every layer's own views),
//!    hole classification, and EWA fill of the intralayer holes ([`ViewRenderer`]). The
//!    magnification cracks of a layer are intralayer holes of that layer even where they run
//!    into a disocclusion between layers (see [`crate::render::holes`]), so the EWA fill closes
//!    them from that layer and no farther layer's hidden samples show through them;
//! 2. cached method: the interlayer fill (forward or inverse mapping) from the layers' hidden
//!    pixels; then 3-D model layers are rasterized at the interlayer hole pixels (depth-tested)
//!    and at the intralayer hole pixels they border alone (where the rasterized model replaces
//!    the EWA estimate of its surface);
//! 3. the interlayer pixels no layer saw are extended from the farther layer around them.
//!
//! No step mixes two layers in one pixel: step 3 averages pixels of one layer only, step 2
//! copies one sample.

use crate::camera::Camera;
use crate::error::Result;
use crate::layer::model::ModelRenderer;
use crate::render::frame::{LayerId, NO_LAYER, ReferenceView};
use crate::render::holes::HoleKind;
use crate::render::view::{RenderSettings, RenderStats, RenderedView, ViewRenderer};

use super::Environment;
use super::composite::LayerDrawing;
use super::interlayer::{InterlayerScratch, InterlayerStats, fill_forward, fill_inverse};

/// How a novel view is produced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum RenderMethod {
    /// Transfer the cached composite pair, then fill holes by type (the paper's method).
    #[default]
    Cached,
    /// Transfer every layer's own reference views and merge by depth (the paper's baseline).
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
    /// Inverse mapping by epipolar search.
    Inverse,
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
    /// [`HoleMap::crack_count`](crate::render::holes::HoleMap::crack_count)): intralayer, filled
    /// by EWA from that layer.
    pub cracks: usize,
    /// Hole pixels drawn by rasterizing 3-D model layers there (cached method).
    pub model_fragments: usize,
}

/// Renders views of an [`Environment`], reusing its buffers from frame to frame.
#[derive(Debug, Default)]
pub struct EnvironmentRenderer {
    view: ViewRenderer,
    scratch: InterlayerScratch,
    mask: Vec<bool>,
    unseen: Vec<(u16, u32)>,
    /// Depths of the EWA-filled pixels a model may replace, put back where it does not.
    saved: Vec<(u32, f32)>,
    models: ModelRenderer,
    stats: ViewStats,
}

impl EnvironmentRenderer {
    /// A renderer with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Renders the environment from `camera` into a `width x height` view. The result's
    /// `holes` is the classification before any filling.
    pub fn render(
        &mut self,
        env: &Environment,
        camera: &Camera,
        width: u32,
        height: u32,
        settings: &ViewSettings,
    ) -> Result<&RenderedView> {
        self.stats = ViewStats::default();
        match settings.method {
            RenderMethod::Direct => {
                let refs: Vec<&ReferenceView> = env
                    .layer_ids()
                    .into_iter()
                    .flat_map(|id| env.placed_views(id).iter())
                    .collect();
                self.render_view(&refs, camera, width, height, settings)?;
            }
            RenderMethod::Cached => {
                let refs: Vec<&ReferenceView> = env.composite().views.iter().collect();
                self.render_view(&refs, camera, width, height, settings)?;
                self.interlayer_mask();
                self.fill_interlayer(env, camera, settings)?;
                if settings.interlayer != InterlayerFill::Off {
                    self.fill_models(env, camera)?;
                }
            }
        }
        let out = self.view.output_mut();
        self.stats.render = out.stats;
        self.stats.cracks = out.holes.crack_count();
        if settings.extend_unseen {
            self.stats.extended =
                extend_unseen(out, settings.render.depth_tolerance, &mut self.unseen);
        }
        Ok(self.view.output())
    }

    /// Statistics of the last render.
    pub fn stats(&self) -> ViewStats {
        self.stats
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
        self.view
            .render(refs, camera, width, height, &settings.render)?;
        Ok(())
    }

    /// Marks the interlayer hole pixels (the EWA fill leaves them empty).
    fn interlayer_mask(&mut self) {
        let out = self.view.output();
        self.mask.clear();
        self.mask.extend((0..out.frame.len()).map(|i| {
            out.holes.kind(i) == Some(HoleKind::Interlayer) && out.frame.layer[i] == NO_LAYER
        }));
    }

    fn fill_interlayer(
        &mut self,
        env: &Environment,
        camera: &Camera,
        settings: &ViewSettings,
    ) -> Result<()> {
        if settings.interlayer == InterlayerFill::Off || !self.mask.contains(&true) {
            return Ok(());
        }
        let out = self.view.output_mut();
        let ids = env.layer_ids();
        let max = ids.iter().copied().max().unwrap_or(0) as usize;
        let drawings: Vec<&[LayerDrawing]> =
            (0..=max).map(|id| env.drawings(id as LayerId)).collect();
        self.stats.interlayer = match settings.interlayer {
            InterlayerFill::Forward => fill_forward(
                &mut out.frame,
                &self.mask,
                camera,
                env.composite(),
                &drawings,
                &mut self.scratch,
            )?,
            InterlayerFill::Inverse => fill_inverse(
                &mut out.frame,
                &self.mask,
                camera,
                env.composite(),
                &drawings,
                settings.inverse_tolerance,
            )?,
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

/// Interlayer hole pixels still empty (no layer saw what they show) are filled from the farther
/// layer that borders them: each takes the mean of the covered pixels around it (the ring at
/// distance 1, or 2 when that ring has none) of
/// its anchor's layer and surface (depth within `tolerance` of the anchor's), nearest to the
/// hole's rim first, so that the fill grows inward from that layer alone. Nothing is blended
/// across layers.
fn extend_unseen(out: &mut RenderedView, tolerance: f32, todo: &mut Vec<(u16, u32)>) -> usize {
    // `todo` is the renderer's, so its capacity is reused from frame to frame.
    todo.clear();
    todo.extend(
        (0..out.frame.len())
            .filter(|&i| {
                out.frame.layer[i] == NO_LAYER && out.holes.kind(i) == Some(HoleKind::Interlayer)
            })
            .filter_map(|i| out.holes.anchor(i).map(|(_, d)| (d, i as u32))),
    );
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
