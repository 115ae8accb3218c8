//! Novel views of an environment: from the cached composite with holes filled by type, or by the
//! direct layer-by-layer method.

use crate::camera::Camera;
use crate::error::Result;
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
    /// from the farther layer that borders them, by extending its nearest pixel. Never a blend.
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
}

/// Renders views of an [`Environment`], reusing its buffers from frame to frame.
#[derive(Debug, Default)]
pub struct EnvironmentRenderer {
    view: ViewRenderer,
    scratch: InterlayerScratch,
    mask: Vec<bool>,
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
                self.view
                    .render(&refs, camera, width, height, &settings.render)?;
            }
            RenderMethod::Cached => {
                let refs: Vec<&ReferenceView> = env.composite().views.iter().collect();
                self.view
                    .render(&refs, camera, width, height, &settings.render)?;
                self.fill_interlayer(env, camera, settings)?;
            }
        }
        let out = self.view.output_mut();
        self.stats.render = out.stats;
        if settings.extend_unseen {
            self.stats.extended = extend_unseen(out);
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

    fn fill_interlayer(
        &mut self,
        env: &Environment,
        camera: &Camera,
        settings: &ViewSettings,
    ) -> Result<()> {
        if settings.interlayer == InterlayerFill::Off {
            return Ok(());
        }
        let out = self.view.output_mut();
        self.mask.clear();
        self.mask.extend((0..out.frame.len()).map(|i| {
            out.holes.kind(i) == Some(HoleKind::Interlayer) && out.frame.layer[i] == NO_LAYER
        }));
        if !self.mask.contains(&true) {
            return Ok(());
        }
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
}

/// Interlayer hole pixels still empty take the colour of their anchor, the farthest covered
/// pixel their hole search reached first: the layer behind is extended, nothing is blended.
fn extend_unseen(out: &mut RenderedView) -> usize {
    let mut n = 0;
    for i in 0..out.frame.len() {
        if out.frame.layer[i] != NO_LAYER || out.holes.kind(i) != Some(HoleKind::Interlayer) {
            continue;
        }
        let Some((a, _)) = out.holes.anchor(i) else {
            continue;
        };
        if out.frame.layer[a] == NO_LAYER {
            continue;
        }
        out.frame.color[i] = out.frame.color[a];
        out.frame.depth[i] = out.frame.depth[a];
        out.frame.layer[i] = out.frame.layer[a];
        n += 1;
    }
    n
}
