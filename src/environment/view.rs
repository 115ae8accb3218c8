//! Novel views of an environment: from the cached composite with holes filled by type, or by the
//! direct layer-by-layer method.
//!
//! One view, in order:
//! 1. forward transfer of the references (the composite pair, or every layer's own views),
//!    hole classification, and EWA fill of the intralayer holes ([`ViewRenderer`]);
//! 2. the interlayer hole pixels that are only magnification cracks of one surface (that
//!    surface, one layer at continuous depth, on both sides within two pixels) get an estimate
//!    across the crack: long cracks join holes of every kind into one component that touches
//!    several layers, and without the estimate the hidden samples of a farther layer would show
//!    through the cracks of a nearer one;
//! 3. cached method: the interlayer fill (forward or inverse mapping) from the layers' hidden
//!    pixels; a sample replaces a crack estimate only when it is not behind it; 3-D model
//!    layers are then rasterized at the interlayer hole pixels (depth-tested);
//! 4. the interlayer pixels no layer saw are extended from the farther layer around them.
//!
//! No step mixes two layers in one pixel: steps 2 and 4 average pixels of one layer only, step 3
//! copies one sample.

use crate::camera::Camera;
use crate::error::Result;
use crate::layer::model::ModelRenderer;
use crate::render::frame::{Frame, LayerId, NO_LAYER, ReferenceView};
use crate::render::holes::HoleKind;
use crate::render::transfer::{task_count, task_pool};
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
    /// Fill the interlayer hole pixels that are magnification cracks of one surface (that
    /// surface on both sides within two pixels) across the crack, before the interlayer fill.
    pub fill_cracks: bool,
}

impl Default for ViewSettings {
    fn default() -> Self {
        ViewSettings {
            method: RenderMethod::Cached,
            render: RenderSettings::default(),
            interlayer: InterlayerFill::Forward,
            inverse_tolerance: 0.75,
            extend_unseen: true,
            fill_cracks: true,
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
    /// Interlayer hole pixels that were magnification cracks of one surface (one layer, at
    /// continuous depth, on both sides within two pixels), filled across the crack from that
    /// surface before the interlayer fill.
    pub cracks: usize,
    /// Interlayer hole pixels drawn by rasterizing 3-D model layers there (cached method).
    pub model_fragments: usize,
}

/// Renders views of an [`Environment`], reusing its buffers from frame to frame.
#[derive(Debug, Default)]
pub struct EnvironmentRenderer {
    view: ViewRenderer,
    scratch: InterlayerScratch,
    mask: Vec<bool>,
    cracks: Vec<Vec<CrackFill>>,
    unseen: Vec<(u16, u32)>,
    cracks_filled: usize,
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
                self.view
                    .render(&refs, camera, width, height, &settings.render)?;
                self.interlayer_mask(settings);
            }
            RenderMethod::Cached => {
                let refs: Vec<&ReferenceView> = env.composite().views.iter().collect();
                self.view
                    .render(&refs, camera, width, height, &settings.render)?;
                self.interlayer_mask(settings);
                self.fill_interlayer(env, camera, settings)?;
            }
        }
        let out = self.view.output_mut();
        self.stats.render = out.stats;
        self.stats.cracks = self.cracks_filled;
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

    /// Marks the interlayer hole pixels still empty, and fills those that are cracks of one
    /// surface (when enabled). Crack pixels stay in the mask: the interlayer fill may still
    /// replace them with a hidden sample that is not behind the surface around the crack.
    fn interlayer_mask(&mut self, settings: &ViewSettings) {
        let out = self.view.output_mut();
        self.mask.clear();
        self.mask.extend((0..out.frame.len()).map(|i| {
            out.holes.kind(i) == Some(HoleKind::Interlayer) && out.frame.layer[i] == NO_LAYER
        }));
        // A long crack of a magnified surface links holes of every kind into one component
        // that touches several layers; its pixels are no disocclusion: the surface around them
        // continues through. Taking them out first keeps the other layers' hidden samples from
        // showing through the cracks of a nearer one.
        self.cracks_filled = if settings.fill_cracks {
            fill_cracks(
                &mut out.frame,
                &self.mask,
                settings.render.depth_tolerance,
                &mut self.cracks,
            )
        } else {
            0
        };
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
        // A model needs no hidden samples: it is rasterized at the hole pixels themselves,
        // depth-tested against what the fill put there.
        for id in ids {
            let (Some(model), Some(placement)) = (env.model(id), env.world_placement(id)) else {
                continue;
            };
            if env.layer_error(id).is_some() {
                continue;
            }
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
        Ok(())
    }
}

/// A crack pixel's estimate: pixel index, colour, depth, layer.
type CrackFill = (u32, [u8; 4], f32, LayerId);

/// The directions a crack is looked across: along the row, the column and both diagonals.
const ACROSS: [(i64, i64); 4] = [(1, 0), (0, 1), (1, 1), (1, -1)];

/// Fills the pixels of `mask` that lie in a crack of one surface: along some direction the
/// nearest covered pixels on both sides, within two pixels, belong to one layer at continuous
/// depth (relative difference at most `tolerance`). The pixel is interpolated linearly between
/// them along the shortest such direction. Decisions are taken on the frame as it was (rows
/// are examined in parallel on the compute task pool); returns the number of pixels filled.
fn fill_cracks(
    frame: &mut Frame,
    mask: &[bool],
    tolerance: f32,
    bands: &mut Vec<Vec<CrackFill>>,
) -> usize {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let tasks = task_count(h);
    let per = h.div_ceil(tasks).max(1);
    // One list per band, kept from frame to frame so that their capacity is reused.
    let band_count = mask.chunks(per * w).len();
    bands.resize_with(band_count.max(bands.len()), Vec::new);
    let f: &Frame = frame;
    task_pool().scope(|scope| {
        for (band, (rows, out)) in mask.chunks(per * w).zip(bands.iter_mut()).enumerate() {
            scope.spawn(async move {
                out.clear();
                let y0 = band * per;
                for (k, _) in rows.iter().enumerate().filter(|(_, m)| **m) {
                    let t = y0 * w + k;
                    if let Some(fill) = crack_estimate(f, t, tolerance) {
                        out.push(fill);
                    }
                }
            });
        }
    });
    let mut filled = 0;
    for band in bands.iter().take(band_count) {
        for &(t, c, z, l) in band {
            let t = t as usize;
            frame.color[t] = c;
            frame.depth[t] = z;
            frame.layer[t] = l;
        }
        filled += band.len();
    }
    filled
}

/// The estimate across a crack at uncovered pixel `t`, if it is one (see [`fill_cracks`]).
#[inline]
fn crack_estimate(f: &Frame, t: usize, tolerance: f32) -> Option<CrackFill> {
    let (w, h) = (f.width() as i64, f.height() as i64);
    let (x, y) = (t as i64 % w, t as i64 / w);
    // The first covered pixel at distance 1 or 2 along (dx, dy).
    let side = |dx: i64, dy: i64| -> Option<(i64, usize)> {
        for k in 1..=2 {
            let (qx, qy) = (x + k * dx, y + k * dy);
            if qx < 0 || qy < 0 || qx >= w || qy >= h {
                return None;
            }
            let q = (qy * w + qx) as usize;
            if f.layer[q] != NO_LAYER {
                return Some((k, q));
            }
        }
        None
    };
    let mut best: Option<(i64, usize, usize, i64)> = None;
    for (dx, dy) in ACROSS {
        let Some((ka, a)) = side(-dx, -dy) else {
            continue;
        };
        let Some((kb, b)) = side(dx, dy) else {
            continue;
        };
        let (za, zb) = (f.depth[a], f.depth[b]);
        if f.layer[a] != f.layer[b] || (za - zb).abs() > tolerance * za.max(zb) {
            continue;
        }
        let span = ka + kb;
        if best.is_none_or(|b| span < b.0) {
            best = Some((span, a, b, kb));
        }
        if span == 2 {
            break;
        }
    }
    let (span, a, b, kb) = best?;
    // Linear between the two sides: the nearer side weighs more.
    let wa = kb as f32 / span as f32;
    let (ca, cb) = (f.color[a], f.color[b]);
    let c =
        std::array::from_fn(|ch| (ca[ch] as f32 * wa + cb[ch] as f32 * (1.0 - wa)).round() as u8);
    Some((
        t as u32,
        c,
        f.depth[a] * wa + f.depth[b] * (1.0 - wa),
        f.layer[a],
    ))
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
