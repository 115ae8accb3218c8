//! The per-view pipeline of one set of reference views: forward transfer, hole classification,
//! intralayer EWA fill, and the completion of what is still empty ([`crate::fill::completion`]).
//! The composite draws depth layers into its reference viewpoints with it, and
//! [`view`](crate::view) renders novel views with it (and re-exports it).
//!
//! A [`ViewRenderer`] belongs to one view (a window, an offscreen target, a frame of a headless
//! render). It owns every buffer the pipeline needs and reuses them: once the target size is
//! stable, a render allocates nothing but the few bytes of per-call task bookkeeping of the
//! task pool.
//!
//! ```
//! use bevy_layered_ibr::vision::*;
//! use bevy_layered_ibr::view::{RenderSettings, ViewRenderer};
//! use glam::{DMat3, DVec2, DVec3};
//!
//! let k = Intrinsics::new(60.0, DVec2::new(32.0, 24.0));
//! let mut pixels = Frame::new(64, 48).unwrap();
//! for i in 0..pixels.len() {
//!     pixels.color[i] = [(i % 64 * 4) as u8, (i / 64 * 5) as u8, 128, 255];
//!     pixels.depth[i] = 4.0;
//!     pixels.layer[i] = 0;
//! }
//! let reference = ReferenceView::new(Camera::new(k, Pose::IDENTITY), pixels).unwrap();
//! // Move 20 cm toward the plane: it magnifies by 4 / 3.8, leaving cracks the EWA fills.
//! let camera = Camera::new(k, Pose::new(DMat3::IDENTITY, DVec3::new(0.0, 0.0, -0.2)));
//! let mut renderer = ViewRenderer::new();
//! let view = renderer.render(&[&reference], &camera, 64, 48, &RenderSettings::default()).unwrap();
//! assert!(view.stats.holes.intralayer > 0);
//! assert_eq!(view.stats.unfilled, 0);
//! // Completion (on by default) leaves no pixel empty.
//! assert_eq!(view.frame.covered_count(), 64 * 48);
//! ```

use std::time::{Duration, Instant};

use crate::camera::Camera;
use crate::error::{IbrError, Result};
use crate::fill::completion::{COMPLETION_COLOR, CompletionFill};
use crate::fill::crack::CrackFill;
use crate::fill::ewa::{EwaFill, EwaSettings, FillStats};
use crate::frame::{Frame, ReferenceView, check_size};
use crate::holes::{DEFAULT_EXTERIOR_MARGIN, HoleCounts, HoleKind, HoleMap, classify};
use crate::references::{ReferenceMerge, ReferenceSettings, blend_angular, focus_depth, select};
use crate::transfer::{ForwardTransfer, Resample, TransferMap, TransferOrder, TransferSettings};

/// Parameters of one view's render.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RenderSettings {
    /// Visibility order of the transfer.
    pub order: TransferOrder,
    /// How covered pixels take their colour.
    pub resample: Resample,
    /// Whether intralayer holes are filled (cracks across the crack or by EWA, see
    /// [`RenderSettings::crack_fill`]).
    pub intralayer_fill: bool,
    /// Whether magnification cracks ([`HoleMap::is_crack`]) are filled linearly across the
    /// crack ([`fill::crack`](crate::fill::crack)) before the EWA fills the other intralayer
    /// holes: a speed option.
    /// Off by default: every intralayer hole goes to the EWA, as in the paper, which resamples
    /// the reference and is the more accurate (`tests/pipeline/transfer.rs`,
    /// `the_crack_fill_closes_the_cracks_and_leaves_the_rest_to_the_ewa`, measures both on a
    /// textured surface seen magnified against the exact render), but costs a kernel
    /// per pixel where the crack fill costs a few operations, and where a view magnifies most
    /// of its holes are cracks.
    pub crack_fill: bool,
    /// The EWA parameters.
    pub ewa: EwaSettings,
    /// Relative depth difference within which reference pixels count as one surface.
    pub depth_tolerance: f32,
    /// A later reference replaces an earlier one's pixel only where nearer by this fraction.
    pub merge_margin: f32,
    /// See [`TransferSettings::see_through_margin`] (0: off).
    pub see_through_margin: f32,
    /// See [`HoleMap::exterior_margin`].
    pub exterior_margin: u16,
    /// How [`ViewRenderer::render`] obtains each reference's transfer map.
    pub maps: MapSource,
    /// Whether magnified reference cells are drawn by the transfer (on by default; see
    /// [`TransferSettings::splat_cells`]). Off, every magnification crack goes to the hole
    /// classification and the EWA, as in the paper.
    pub splat_cells: bool,
    /// Whether the pixels still empty at the end of the view's pipeline (beyond every
    /// reference, out of the EWA's reach, unseen by every layer) get a value from the farther
    /// side of their hole ([`crate::fill::completion`]). On by default; off is the paper's
    /// behaviour: they show the background colour.
    pub completion: bool,
    /// How many of the reference views each render uses (near the view and together seeing its
    /// field, see [`crate::references`]; default 2) and how those that see one surface are merged (the
    /// z-test by default, or weighted by angular proximity).
    pub references: ReferenceSettings,
}

/// Where the per-frame transfer maps of [`ViewRenderer::render`] come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum MapSource {
    /// The paper's way: the references are taken in consecutive pairs (`0, 1`, `2, 3`, ...; the
    /// background pair of a composite, or each layer's pair; of the references a render
    /// selected, [`RenderSettings::references`]), and each reference's map comes
    /// from the trilinear tensor of its pair updated for the virtual camera
    /// ([`TransferMap::by_tensor`]). An odd last one of three or more pairs with the one before
    /// it. A single reference, or one whose partner shares its centre, uses
    /// [`MapSource::Calibrated`].
    #[default]
    Tensor,
    /// Straight from the calibrated cameras ([`TransferMap::new`]): the same map up to rounding.
    Calibrated,
}

impl Default for RenderSettings {
    fn default() -> Self {
        let t = TransferSettings::default();
        RenderSettings {
            order: t.order,
            resample: t.resample,
            intralayer_fill: true,
            crack_fill: false,
            ewa: EwaSettings::default(),
            depth_tolerance: t.depth_tolerance,
            merge_margin: t.merge_margin,
            see_through_margin: t.see_through_margin,
            exterior_margin: DEFAULT_EXTERIOR_MARGIN,
            maps: MapSource::default(),
            splat_cells: t.splat_cells,
            completion: true,
            references: ReferenceSettings::default(),
        }
    }
}

impl RenderSettings {
    /// The transfer part of the settings.
    pub fn transfer(&self) -> TransferSettings {
        TransferSettings {
            order: self.order,
            resample: self.resample,
            depth_tolerance: self.depth_tolerance,
            merge_margin: self.merge_margin,
            see_through_margin: self.see_through_margin,
            splat_cells: self.splat_cells,
        }
    }
}

/// Pixel counts of one render.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RenderStats {
    /// Pixels covered by the transfer.
    pub covered: usize,
    /// Holes before filling, by kind.
    pub holes: HoleCounts,
    /// Intralayer hole pixels the EWA filled from the references.
    pub filled: usize,
    /// Intralayer hole pixels filled from the surrounding target pixels (disocclusions inside a
    /// layer).
    pub extrapolated: usize,
    /// Intralayer hole pixels the EWA left empty (0 when the fill is off: then nothing is
    /// attempted). Completion, when on, fills them after.
    pub unfilled: usize,
    /// Pixels still empty at the end of the pipeline that completion filled
    /// ([`RenderSettings::completion`]).
    pub completed: usize,
    /// Pixels left empty by the whole pipeline: they show the background colour.
    pub empty: usize,
    /// Reference views the render transferred ([`RenderSettings::references`]).
    pub references: usize,
    /// Covered pixels whose colour is the angular blend of two or more references
    /// ([`ReferenceMerge::Angular`]; 0 with the z-test).
    pub blended: usize,
}

/// Wall-clock time of each stage of the last render, measured around each stage with
/// [`Instant`] (so a parallel stage's time includes waiting for the task pool). Stages a render
/// did not run are zero. [`ViewRenderer`] fills the first three and `completion`;
/// [`EnvironmentRenderer::times`](crate::view::EnvironmentRenderer::times) all of them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Forward transfer of the references (z-buffer or painter order, cell splats, merge).
    pub transfer: Duration,
    /// Hole classification.
    pub classify: Duration,
    /// Intralayer fill: the crack fill and the EWA.
    pub intralayer: Duration,
    /// Interlayer fill (forward or inverse mapping).
    pub interlayer: Duration,
    /// 3-D model layers rasterized at hole pixels.
    pub models: Duration,
    /// Interlayer pixels no layer saw, extended from the farther bordering layer.
    pub extend: Duration,
    /// Completion of what no other fill reached.
    pub completion: Duration,
    /// Soft cut-out edges composited over the view ([`crate::layer::matte`]).
    pub matte: Duration,
}

impl StageTimes {
    /// The sum of the stages.
    pub fn total(&self) -> Duration {
        self.transfer
            + self.classify
            + self.intralayer
            + self.interlayer
            + self.models
            + self.extend
            + self.completion
            + self.matte
    }
}

/// The result of [`ViewRenderer::render`].
#[derive(Debug)]
pub struct RenderedView {
    /// The view: transferred, then intralayer holes filled (when enabled), then completed
    /// (when enabled; without completion, interlayer and exterior holes are still uncovered).
    pub frame: Frame,
    /// The holes as the transfer left them, before any filling.
    pub holes: HoleMap,
    /// Counts.
    pub stats: RenderStats,
    /// How long each stage took.
    pub times: StageTimes,
    transfer: ForwardTransfer,
    completion: CompletionFill,
}

impl RenderedView {
    /// The transfer's per-pixel record of which reference pixel covers each target pixel.
    pub fn transfer(&self) -> &ForwardTransfer {
        &self.transfer
    }

    /// The pixels completion filled in the last render (see [`RenderSettings::completion`]).
    pub fn completed_pixels(&self) -> &[u32] {
        self.completion.completed()
    }

    /// The hole picture: [`HoleMap::to_rgba`] (each hole pixel in its kind's
    /// [`HoleKind::color`], covered pixels grey), with the pixels completion filled in
    /// [`COMPLETION_COLOR`].
    pub fn hole_picture(&self) -> Vec<u8> {
        let mut out = self.holes.to_rgba(&self.frame);
        for &p in self.completion.completed() {
            if let Some(px) = out.get_mut(p as usize * 4..p as usize * 4 + 4) {
                px.copy_from_slice(&COMPLETION_COLOR);
            }
        }
        out
    }

    /// Fills the pixels still empty from the farther side of their holes
    /// ([`crate::fill::completion`]), records how many in the stats (`completed`, `empty`), and
    /// returns that count. The candidates are the hole pixels of the classification.
    pub(crate) fn complete(&mut self, tolerance: f32) -> usize {
        let n = self
            .completion
            .fill(&mut self.frame, self.holes.hole_pixels_by_row(), tolerance);
        self.stats.completed = n;
        self.count_empty();
        n
    }

    /// Forgets the last completion (completion off) and counts the empty pixels.
    pub(crate) fn skip_completion(&mut self) {
        self.completion.clear();
        self.stats.completed = 0;
        self.count_empty();
    }

    fn count_empty(&mut self) {
        self.stats.empty = self
            .holes
            .hole_pixels_by_row()
            .iter()
            .filter(|&&p| !self.frame.is_covered(p as usize))
            .count();
    }

    /// Whether pixel `i` was a hole after the transfer and is covered now.
    pub fn was_filled(&self, i: usize) -> bool {
        self.holes.kind(i).is_some() && self.frame.is_covered(i)
    }

    /// The frame as the transfer left it (holes as `background`), as RGBA8 bytes.
    pub fn unfilled_rgba8(&self, background: [u8; 4]) -> Vec<u8> {
        let mut out = self.frame.to_rgba8(background);
        for (i, px) in out.chunks_exact_mut(4).enumerate() {
            if self.holes.kind(i).is_some() {
                px.copy_from_slice(&background);
            }
        }
        out
    }

    /// Pixels of a hole kind that are still uncovered.
    pub fn remaining(&self, kind: HoleKind) -> usize {
        self.holes
            .pixels_of_kind(kind)
            .filter(|&p| !self.frame.is_covered(p as usize))
            .count()
    }
}

/// Renders one view from reference views, reusing its buffers from call to call.
#[derive(Debug)]
pub struct ViewRenderer {
    out: RenderedView,
    cracks: CrackFill,
    ewa: EwaFill,
    sources: Vec<TransferMap>,
    /// The indices of the references the last render selected.
    selected: Vec<usize>,
}

impl Default for ViewRenderer {
    fn default() -> Self {
        ViewRenderer::new()
    }
}

impl ViewRenderer {
    /// A renderer with empty buffers (they are sized by the first render).
    pub fn new() -> Self {
        // Replaced by the first render's size.
        let frame = Frame::new(1, 1).expect("1x1 is a valid frame size");
        ViewRenderer {
            out: RenderedView {
                frame,
                holes: HoleMap::new(),
                stats: RenderStats::default(),
                times: StageTimes::default(),
                transfer: ForwardTransfer::new(),
                completion: CompletionFill::new(),
            },
            cracks: CrackFill::new(),
            ewa: EwaFill::new(),
            sources: Vec::new(),
            selected: Vec::new(),
        }
    }

    /// Renders `references` into a `width x height` view from `camera`: the
    /// [`ReferenceSettings::count`] best for the view ([`crate::references::select`]; all of
    /// them when there are no more), merged in their order in `references` (earlier ones have
    /// priority, see [`TransferSettings::merge_margin`]), each reference's map from its pair's
    /// trilinear tensor or from the cameras as [`RenderSettings::maps`] says. With
    /// [`ReferenceMerge::Angular`] the pixels two or more of them see on one surface are then
    /// blended by angular proximity ([`crate::references`]).
    ///
    /// Fails for an invalid camera (NaN, not a rotation), a size of 0 or over
    /// [`MAX_DIMENSION`](crate::frame::MAX_DIMENSION), or invalid settings.
    pub fn render(
        &mut self,
        references: &[&ReferenceView],
        camera: &Camera,
        width: u32,
        height: u32,
        settings: &RenderSettings,
    ) -> Result<&RenderedView> {
        validate_virtual(camera)?;
        settings.references.validate()?;
        let count = settings.references.count;
        // Only a list longer than the count is scored (and only then is a list allocated).
        let chosen: Option<Vec<&ReferenceView>> = (references.len() > count).then(|| {
            select(
                references,
                camera,
                (width, height),
                focus_depth(references, camera),
                count,
                &mut self.selected,
            );
            self.selected.iter().map(|&i| references[i]).collect()
        });
        if chosen.is_none() {
            self.selected.clear();
            self.selected.extend(0..references.len());
        }
        let used = chosen.as_deref().unwrap_or(references);
        let mut maps = std::mem::take(&mut self.sources);
        maps.clear();
        for (i, r) in used.iter().enumerate() {
            let partner = partner(i, used.len())
                .map(|p| used[p])
                .filter(|_| settings.maps == MapSource::Tensor);
            let by_tensor =
                partner.and_then(|p| TransferMap::by_tensor(&r.camera, &p.camera, camera).ok());
            match by_tensor.map_or_else(|| TransferMap::new(&r.camera, camera), Ok) {
                Ok(m) => maps.push(m),
                Err(e) => {
                    self.sources = maps;
                    // Views are numbered from 1 in every message, as the scene numbers them.
                    let n = self.selected.get(i).copied().unwrap_or(i) + 1;
                    return Err(IbrError::Invalid(format!("reference view {n}: {e}")));
                }
            }
        }
        let result = self.render_maps_inner(used, &maps, width, height, settings);
        if result.is_ok() && settings.references.merge == ReferenceMerge::Angular {
            let t = Instant::now();
            let out = &mut self.out;
            out.stats.blended =
                blend_angular(&mut out.frame, used, camera, settings.depth_tolerance);
            out.times.transfer += t.elapsed();
        }
        self.sources = maps;
        result?;
        self.finish(settings);
        Ok(&self.out)
    }

    /// The indices (into the `references` of the last [`ViewRenderer::render`]) of the
    /// reference views it selected and transferred, in increasing order.
    pub fn selected(&self) -> &[usize] {
        &self.selected
    }

    /// [`ViewRenderer::render`] without the completion: the stage a caller that fills more
    /// after (the environment's interlayer fill) runs first, completing at its own end with
    /// [`ViewRenderer::finish`].
    pub(crate) fn render_uncompleted(
        &mut self,
        references: &[&ReferenceView],
        camera: &Camera,
        width: u32,
        height: u32,
        settings: &RenderSettings,
    ) -> Result<()> {
        let no = RenderSettings {
            completion: false,
            ..*settings
        };
        self.render(references, camera, width, height, &no)?;
        Ok(())
    }

    /// The end of the pipeline: completion when [`RenderSettings::completion`] is on, and the
    /// count of pixels left empty.
    pub(crate) fn finish(&mut self, settings: &RenderSettings) {
        let t = Instant::now();
        if settings.completion {
            self.out.complete(settings.depth_tolerance);
        } else {
            self.out.skip_completion();
        }
        self.out.times.completion = t.elapsed();
    }

    /// [`ViewRenderer::render`] with the transfer maps given (for example from the trilinear
    /// tensor, [`TransferMap::from_tensor`]); `maps[i]` carries `references[i]` into the view.
    /// Every reference is transferred ([`RenderSettings::references`] does not apply: there is
    /// no virtual camera to score them against).
    pub fn render_with_maps(
        &mut self,
        references: &[&ReferenceView],
        maps: &[TransferMap],
        width: u32,
        height: u32,
        settings: &RenderSettings,
    ) -> Result<&RenderedView> {
        // Every reference given is used: the maps fix them (no selection, no angular merge).
        self.selected.clear();
        self.selected.extend(0..references.len());
        self.render_maps_inner(references, maps, width, height, settings)?;
        self.finish(settings);
        Ok(&self.out)
    }

    fn render_maps_inner(
        &mut self,
        references: &[&ReferenceView],
        maps: &[TransferMap],
        width: u32,
        height: u32,
        settings: &RenderSettings,
    ) -> Result<()> {
        check_size(width, height)?;
        if references.len() != maps.len() {
            return Err(IbrError::Invalid(format!(
                "{} reference views and {} transfer maps",
                references.len(),
                maps.len()
            )));
        }
        settings.ewa.validate()?;
        let transfer_settings = settings.transfer();
        transfer_settings.validate()?;
        let out = &mut self.out;
        if out.frame.width() != width || out.frame.height() != height {
            out.frame.resize(width, height)?;
        }
        out.times = StageTimes::default();
        let t = Instant::now();
        out.transfer
            .run(&mut out.frame, references, maps, &transfer_settings)?;
        out.times.transfer = t.elapsed();
        let t = Instant::now();
        out.holes.set_exterior_margin(settings.exterior_margin);
        classify(&out.frame, &mut out.holes);
        let counts = out.holes.counts();
        out.times.classify = t.elapsed();
        let t = Instant::now();
        let fill_cracks = settings.intralayer_fill && settings.crack_fill;
        let cracks = if fill_cracks {
            self.cracks.fill(&mut out.frame, &out.holes)
        } else {
            0
        };
        let fill = if settings.intralayer_fill && counts.intralayer > cracks {
            // The cracks just filled are hidden from the EWA (as exterior holes, which it
            // skips) and given back their kind after, whatever the EWA's result.
            if fill_cracks {
                out.holes.set_crack_kind(HoleKind::Exterior);
            }
            let result = self.ewa.fill(
                &mut out.frame,
                &out.holes,
                &out.transfer,
                references,
                &settings.ewa,
            );
            if fill_cracks {
                out.holes.set_crack_kind(HoleKind::Intralayer);
            }
            result?
        } else {
            FillStats::default()
        };
        out.times.intralayer = t.elapsed();
        out.stats = RenderStats {
            covered: out.frame.len() - counts.total(),
            holes: counts,
            filled: fill.filled + cracks,
            extrapolated: fill.extrapolated,
            unfilled: fill.unfilled,
            completed: 0,
            empty: 0,
            references: references.len(),
            blended: 0,
        };
        Ok(())
    }

    /// Sizes the output to `width x height` and empties it (no sample, an empty transfer
    /// record, zero counts) without transferring or classifying: for a caller that composes
    /// the frame itself, like the environment's direct method.
    pub fn reset(&mut self, width: u32, height: u32) -> Result<()> {
        self.out.frame.resize(width, height)?;
        self.out
            .transfer
            .run(&mut self.out.frame, &[], &[], &TransferSettings::default())?;
        self.out.stats = RenderStats::default();
        self.out.times = StageTimes::default();
        self.out.completion.clear();
        Ok(())
    }

    /// The last render's result.
    pub fn output(&self) -> &RenderedView {
        &self.out
    }

    /// The last render's result, for a later stage that fills more (the interlayer fill).
    pub(crate) fn output_mut(&mut self) -> &mut RenderedView {
        &mut self.out
    }
}

/// [`Camera::validate`] for the virtual camera of a view, its errors saying so.
pub(crate) fn validate_virtual(camera: &Camera) -> Result<()> {
    camera.validate().map_err(|e| match e {
        IbrError::NonFinite(m) => IbrError::NonFinite(format!("virtual camera: {m}")),
        IbrError::Invalid(m) => IbrError::Invalid(format!("virtual camera: {m}")),
        e => e,
    })
}

/// The partner of reference `i` of `n` in the tensor's pairs: its neighbour in the pair
/// `(2k, 2k + 1)`, and for an odd last one of three or more the one before it (so that every
/// reference of a selection gets a tensor). `None` for a single reference.
fn partner(i: usize, n: usize) -> Option<usize> {
    if i ^ 1 < n {
        Some(i ^ 1)
    } else {
        i.checked_sub(1)
    }
}
