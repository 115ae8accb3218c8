//! Building layers and the environment from a checked scene.

use std::path::{Path, PathBuf};

use std::cell::Cell;
use std::sync::Arc;

use crate::camera::{Camera, Pose};
use crate::composite::{Environment, LayerSource};
use crate::error::{IbrError, Result};
use crate::frame::{LayerId, NO_LAYER, ReferenceView};
use crate::io::{
    ColorImage, FloatImage, MapEncoding, ScalarMap, decode_color_with, decode_pfm_with,
    decode_scalar_map_with, probe_image,
};
use crate::layer::correspondence::{CorrespondenceFormat, CorrespondenceLayer, CorrespondenceMap};
use crate::layer::cutout::{CutOut, DepthProfile, MatteMode};
use crate::layer::depth::{DepthKind, DepthLayer, SecondView};
use crate::layer::model::Model;
use crate::layer::occlusion::ConfidenceCounts;
use crate::layer::video::VideoClip;
use crate::limits::{FileScope, LAYER_BYTES_PER_PIXEL, Limits};
use crate::placement::Placement;
use crate::registration::Progress;

use super::*;

/// A layer of a scene that could not be built or drawn.
#[derive(Clone, Debug)]
pub struct LayerFailure {
    /// Its index in the scene.
    pub index: usize,
    /// Its name in the scene.
    pub name: String,
    /// Why: an [`IbrError::Layer`] naming the scene and this layer, with the cause inside.
    pub error: Arc<IbrError>,
}

impl std::fmt::Display for LayerFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &*self.error {
            e @ IbrError::Layer { .. } => write!(f, "{e}"),
            e => write!(f, "{}: {e}", layer_label(self.index, &self.name)),
        }
    }
}

/// An [`Environment`] built from a scene, with the layers that failed.
#[derive(Debug)]
pub struct SceneEnvironment {
    /// The environment, updated once: its composite is ready to render.
    pub environment: Environment,
    /// `layer_ids[i]`: the environment's id of scene layer `i` (`None` if it could not be
    /// loaded). A layer that loaded but failed to draw keeps its id and its error.
    pub layer_ids: Vec<Option<LayerId>>,
    /// The layers that failed to load or to draw, in scene order.
    pub failures: Vec<LayerFailure>,
    /// What the registration of each photographs layer found, in scene order (also for a
    /// layer that registered but then failed to draw).
    pub registrations: Vec<LayerRegistration>,
}

/// A layer turned into reference views.
#[derive(Clone, Debug, PartialEq)]
pub struct BuiltLayer {
    /// Its name in the scene.
    pub name: String,
    /// Its id (its index in the scene; 0 is the background).
    pub id: LayerId,
    /// Its reference views (one or more) in the layer's own frame, covered pixels tagged `id`
    /// (a soft cut-out's: its interior, without the edge the environment composites apart).
    pub views: Vec<ReferenceView>,
    /// For a depth-image layer, per view, how many pixels have a measured, carried or inferred
    /// depth ([`crate::layer::occlusion::Confidence`]); empty for other kinds.
    pub confidence: Vec<ConfidenceCounts>,
    /// Where the layer sits relative to the background.
    pub placement: Placement,
}

impl BuiltLayer {
    /// The views moved into the environment by the layer's placement.
    pub fn placed_views(&self) -> Result<Vec<ReferenceView>> {
        self.views
            .iter()
            .map(|v| self.placement.place_view(v))
            .collect()
    }
}

impl SceneDescription {
    /// Resolves a path of the scene against the scene file's directory.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() {
            path.to_path_buf()
        } else {
            self.base_dir.join(path)
        }
    }

    /// Where `file` (as the scene writes it) is, refused unless it is inside the scene's folder
    /// or a folder [`Limits::files`] allows.
    pub fn resolve_checked(&self, file: &Path) -> Result<PathBuf> {
        self.limits
            .files
            .resolve(&self.source_path, &self.base_dir, file)
    }

    /// The scene's folder as a [`FileScope`]: the files the scene names, read under its
    /// [`Limits::files`] and [`Limits::file_bytes`], checked again once open.
    pub fn file_scope(&self) -> FileScope {
        FileScope::new(&self.source_path, &self.base_dir, &self.limits)
    }

    /// Number of frames on the camera path.
    pub fn frame_count(&self) -> u32 {
        self.camera_path.frame_count()
    }

    /// The output settings (defaults when the scene gives none).
    pub fn output_settings(&self) -> OutputSettings {
        self.output.clone().unwrap_or_default()
    }

    pub(super) fn layer_at(&self, index: usize) -> Result<&LayerDescription> {
        self.layers
            .get(index)
            .ok_or_else(|| self.error(format!("no layer {index}")))
    }

    /// The files layer `index` reads through [`SceneFiles::read`], as the scene writes them (a
    /// cut-out that follows the background's depth reads the background's files too). Video
    /// clips, the files beside a glTF and photographs to register are opened from the local
    /// filesystem instead ([`SceneFiles::local`]) and are not listed.
    pub fn layer_files(&self, index: usize) -> Vec<PathBuf> {
        let Some(layer) = self.layers.get(index) else {
            return vec![];
        };
        match &layer.source {
            LayerSourceDescription::DepthImage {
                color,
                depth,
                second_view,
                views,
                ..
            } => {
                let mut files = vec![color.clone(), depth.path.clone()];
                for sv in second_view.iter().chain(views) {
                    files.push(sv.color.clone());
                    files.extend(sv.depth.iter().map(|d| d.path.clone()));
                }
                files
            }
            LayerSourceDescription::ImagePair {
                image1,
                image2,
                correspondence,
                ..
            } => vec![image1.clone(), image2.clone(), correspondence.path.clone()],
            LayerSourceDescription::CutOut(c) => {
                let mut files = vec![c.image.clone()];
                files.extend(c.mask.clone());
                if c.profile == DepthProfile::Background && index != 0 {
                    files.extend(self.layer_files(0));
                }
                files
            }
            LayerSourceDescription::Model(m) => vec![m.path.clone()],
            LayerSourceDescription::Photographs(_) | LayerSourceDescription::Video(_) => vec![],
        }
    }

    /// Reads layer `index`'s files and builds its reference views.
    pub fn build_layer(&self, index: usize) -> Result<BuiltLayer> {
        self.build_layer_with(index, &mut SceneDirectory)
    }

    /// [`SceneDescription::build_layer`] with the files read through `files`.
    pub fn build_layer_with(&self, index: usize, files: &mut dyn SceneFiles) -> Result<BuiltLayer> {
        self.built_layer(index, files)
            .map_err(|e| self.in_layer(index, e))
    }

    fn built_layer(&self, index: usize, files: &mut dyn SceneFiles) -> Result<BuiltLayer> {
        let layer = self.layer_at(index)?;
        if let LayerSourceDescription::Model(_) = &layer.source {
            return Err(self.in_layer(
                index,
                IbrError::Invalid(
                    "a 3-D model layer has no reference views of its own: it is rasterized \
                     into the environment's (see SceneDescription::layer_source)"
                        .into(),
                ),
            ));
        }
        let id = index as LayerId;
        let mut confidence = Vec::new();
        let source = self
            .source_with_confidence(
                index,
                files,
                self.background_focal(),
                &|_| (),
                &Cell::default(),
                &mut confidence,
            )?
            .0;
        let views = match source {
            LayerSource::Views(views) => {
                let mut views = views.to_vec();
                // A video frame's pixels carry the clip's ids.
                for view in &mut views {
                    view.frame
                        .layer
                        .iter_mut()
                        .filter(|l| **l != NO_LAYER)
                        .for_each(|l| *l = id);
                }
                views
            }
            LayerSource::CutOut(cutout) => {
                let background = if cutout.profile == DepthProfile::Background {
                    self.build_layer_with(0, files)?.views.into_iter().next()
                } else {
                    None
                };
                // As the environment draws them: a background by the hard threshold, another
                // layer's soft edge apart from its reference view.
                if id == 0 {
                    vec![cutout.background_view()?]
                } else {
                    vec![cutout.reference_view(id, background.as_ref())?]
                }
            }
            LayerSource::Model(_) => {
                return Err(self.in_layer(
                    index,
                    IbrError::Invalid("a 3-D model layer has no reference views".into()),
                ));
            }
        };
        Ok(BuiltLayer {
            name: layer.name.clone(),
            id,
            views,
            confidence,
            placement: layer.placement()?,
        })
    }

    /// The focal length of the background's first reference camera, as the scene gives it.
    pub fn background_focal(&self) -> Option<f64> {
        match &self.layers.first()?.source {
            LayerSourceDescription::DepthImage { intrinsics, .. } => Some(intrinsics.focal),
            LayerSourceDescription::ImagePair { intrinsics1, .. } => Some(intrinsics1.focal),
            LayerSourceDescription::Photographs(p) => p.given_focal(),
            LayerSourceDescription::CutOut(c) => c.focal,
            LayerSourceDescription::Model(_) | LayerSourceDescription::Video(_) => None,
        }
    }

    /// Reads a cut-out layer's image (and mask) into a [`CutOut`].
    pub fn load_cutout(&self, index: usize) -> Result<CutOut> {
        self.load_cutout_with(index, &mut SceneDirectory, self.background_focal())
    }

    /// [`SceneDescription::load_cutout`] with the files read through `files`, and
    /// `background_focal` for a cut-out that gives no focal length.
    pub fn load_cutout_with(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
        background_focal: Option<f64>,
    ) -> Result<CutOut> {
        let scene = Cell::default();
        self.cutout(
            index,
            files,
            background_focal,
            &Budget::new(&self.limits, &scene),
        )
        .map_err(|e| self.in_layer(index, e))
    }

    fn cutout(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
        background_focal: Option<f64>,
        budget: &Budget<'_>,
    ) -> Result<CutOut> {
        let layer = self.layer_at(index)?;
        let LayerSourceDescription::CutOut(c) = &layer.source else {
            return Err(self.in_layer(index, IbrError::Invalid("not a cut-out layer".into())));
        };
        let focal = c.focal.or(background_focal).ok_or_else(|| {
            self.in_layer(
                index,
                IbrError::Invalid("the cut-out needs a focal length".into()),
            )
        })?;
        let (bytes, image_path) = files.read(self, &c.image)?;
        let mut image = budget.color(&bytes, &image_path)?;
        let mut shown = image_path;
        if let Some(mask_path) = &c.mask {
            let (bytes, mask_path) = files.read(self, mask_path)?;
            let mask = budget.color(&bytes, &mask_path)?;
            if (mask.width, mask.height) != (image.width, image.height) {
                return Err(IbrError::SizeMismatch {
                    what: format!("cut-out mask {}", mask_path.display()),
                    got_w: mask.width,
                    got_h: mask.height,
                    want_w: image.width,
                    want_h: image.height,
                });
            }
            // The mask's alpha if it has one, else its grey level.
            let has_alpha = mask.pixels.iter().any(|p| p[3] != 255);
            for (px, m) in image.pixels.iter_mut().zip(&mask.pixels) {
                px[3] = if has_alpha {
                    m[3]
                } else {
                    ((54 * m[0] as u32 + 183 * m[1] as u32 + 19 * m[2] as u32) >> 8) as u8
                };
            }
            shown = mask_path;
        }
        let mut cutout = CutOut {
            width: image.width,
            height: image.height,
            pixels: image.pixels,
            profile: c.profile,
            depth: c.depth,
            depth_scale: c.depth_scale,
            focal,
            alpha_threshold: c.alpha_threshold,
            matte: c.matte,
        };
        cutout
            .validate()
            .map_err(|e| IbrError::bad_file(&shown, e.to_string()))?;
        // Straight colour outside the mask (under a soft matte: where nothing is covered) is
        // never shown; clear it so that files compare by what they show.
        let threshold = match cutout.matte {
            MatteMode::Hard => cutout.alpha_threshold,
            MatteMode::Soft => 1,
        };
        cutout
            .pixels
            .iter_mut()
            .filter(|p| p[3] < threshold)
            .for_each(|p| *p = [0; 4]);
        Ok(cutout)
    }

    /// The environment source of layer `index`: its reference views (depth image, image pair,
    /// photographs, video frame), its cut-out or its model, in the layer's own frame (the
    /// environment places it). A photographs layer is registered here (or read from its cache).
    pub fn layer_source(&self, index: usize) -> Result<LayerSource> {
        self.layer_source_with(index, &mut SceneDirectory)
    }

    /// [`SceneDescription::layer_source`] with the files read through `files`: the one place
    /// that turns each kind of layer description into a source, for
    /// [`SceneDescription::build_environment`] and for the Bevy plugin's asset loader.
    pub fn layer_source_with(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
    ) -> Result<LayerSource> {
        self.layer_source_counted(index, files, &Cell::default())
    }

    /// [`SceneDescription::layer_source_with`] with the images the layer reads added to
    /// `usage`, the scene's running total against [`Limits::scene_pixels`] and
    /// [`Limits::scene_bytes`]: give every layer of one scene the same cell (what
    /// [`SceneDescription::build_environment`] does). Nothing is added when the layer fails.
    pub(crate) fn layer_source_counted(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
        usage: &Cell<SceneUsage>,
    ) -> Result<LayerSource> {
        let before = usage.get();
        self.source_with(index, files, self.background_focal(), &|_| (), usage)
            .map(|(source, _)| source)
            .inspect_err(|_| usage.set(before))
    }

    /// [`SceneDescription::local_photographs`] with both photographs checked against the
    /// limits from their headers and counted into `usage` (see
    /// [`SceneDescription::layer_source_counted`]): regular files only, at most
    /// [`Limits::file_bytes`], within the image, layer and scene budgets.
    pub(crate) fn local_photographs_counted(
        &self,
        index: usize,
        files: &dyn SceneFiles,
        usage: &Cell<SceneUsage>,
    ) -> Result<PhotographsDescription> {
        let before = usage.get();
        let budget = Budget::new(&self.limits, usage);
        let p = self.local_photographs(index, files)?;
        let scope = files.local_scope(self);
        for path in [&p.image1, &p.image2] {
            scope
                .read_resolved(path)
                .and_then(|bytes| budget.charge(&bytes, path))
                .map_err(|e| self.in_layer(index, e))
                .inspect_err(|_| usage.set(before))?;
        }
        Ok(p)
    }

    /// Layer `index`'s photographs as a description whose paths are on the local filesystem
    /// (where the registration reads them and keeps its cache), each refused unless it is
    /// inside the folders [`Limits::files`] allows ([`SceneFiles::local_checked`]).
    pub fn local_photographs(
        &self,
        index: usize,
        files: &dyn SceneFiles,
    ) -> Result<PhotographsDescription> {
        let layer = self.layer_at(index)?;
        let LayerSourceDescription::Photographs(p) = &layer.source else {
            return Err(self.in_layer(index, IbrError::Invalid("not a photographs layer".into())));
        };
        self.validate_layer(index, layer)
            .map_err(|e| self.in_layer(index, e))?;
        let mut local = (**p).clone();
        let local_checked = |path| {
            files
                .local_checked(self, path)
                .map_err(|e| self.in_layer(index, e))
        };
        local.image1 = local_checked(&p.image1)?;
        local.image2 = local_checked(&p.image2)?;
        // The registration reads them (and its cache) again: checked again once open there too.
        local.files = Some(files.local_scope(self));
        Ok(local)
    }

    /// Registers photographs layer `index` ([`PhotographsDescription::register`], the cache
    /// beside its first photograph), reporting progress to `progress`.
    pub fn register_photographs(
        &self,
        index: usize,
        files: &dyn SceneFiles,
        progress: &dyn Fn(Progress),
    ) -> Result<(LayerSource, RegistrationReport)> {
        self.register_photographs_counted(index, files, progress, &Cell::default())
    }

    fn register_photographs_counted(
        &self,
        index: usize,
        files: &dyn SceneFiles,
        progress: &dyn Fn(Progress),
        usage: &Cell<SceneUsage>,
    ) -> Result<(LayerSource, RegistrationReport)> {
        let p = self.local_photographs_counted(index, files, usage)?;
        let (views, report) = p
            .register_with(index as LayerId, &self.limits, progress)
            .map_err(|e| self.in_layer(index, e))?;
        Ok((LayerSource::views(views), report))
    }

    /// Builds layer `index`'s source, with the report of its registration for a photographs
    /// layer.
    pub(super) fn source_with(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
        background_focal: Option<f64>,
        progress: &dyn Fn(Progress),
        scene_usage: &Cell<SceneUsage>,
    ) -> Result<(LayerSource, Option<RegistrationReport>)> {
        let mut unused = Vec::new();
        self.source_with_confidence(
            index,
            files,
            background_focal,
            progress,
            scene_usage,
            &mut unused,
        )
    }

    /// [`SceneDescription::source_with`], also giving, for a depth-image layer, how each of
    /// its views' pixels got its depth (`confidence` is left as it is for other kinds). Every
    /// error is the layer's ([`IbrError::Layer`]).
    fn source_with_confidence(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
        background_focal: Option<f64>,
        progress: &dyn Fn(Progress),
        scene_usage: &Cell<SceneUsage>,
        confidence: &mut Vec<ConfidenceCounts>,
    ) -> Result<(LayerSource, Option<RegistrationReport>)> {
        self.read_source(
            index,
            files,
            background_focal,
            progress,
            scene_usage,
            confidence,
        )
        .map_err(|e| self.in_layer(index, e))
    }

    fn read_source(
        &self,
        index: usize,
        files: &mut dyn SceneFiles,
        background_focal: Option<f64>,
        progress: &dyn Fn(Progress),
        scene_usage: &Cell<SceneUsage>,
        confidence: &mut Vec<ConfidenceCounts>,
    ) -> Result<(LayerSource, Option<RegistrationReport>)> {
        let budget = Budget::new(&self.limits, scene_usage);
        let layer = self.layer_at(index)?;
        self.validate_layer(index, layer)
            .map_err(|e| self.in_layer(index, e))?;
        let id = index as LayerId;
        let source = match &layer.source {
            LayerSourceDescription::DepthImage {
                color,
                depth,
                intrinsics,
                second_view,
                views,
                mesh,
            } => {
                let listed =
                    views::other_views(second_view, views).map_err(|e| self.in_layer(index, e))?;
                let (bytes, color_path) = files.read(self, color)?;
                let color = budget.color(&bytes, &color_path)?;
                let (bytes, depth_path) = files.read(self, &depth.path)?;
                let map = budget.scalar_map(
                    &bytes,
                    &depth_path,
                    &encoding(depth.scale, depth.invalid),
                )?;
                if (map.width, map.height) != (color.width, color.height) {
                    return Err(IbrError::SizeMismatch {
                        what: format!(
                            "depth map {} (for colour image {})",
                            depth_path.display(),
                            color_path.display()
                        ),
                        got_w: map.width,
                        got_h: map.height,
                        want_w: color.width,
                        want_h: color.height,
                    });
                }
                let (map_w, map_h) = (map.width, map.height);
                let d = match depth.kind {
                    DepthKind::Depth => {
                        DepthLayer::new(color, map, Camera::new(*intrinsics, Pose::IDENTITY))?
                    }
                    DepthKind::Disparity { baseline, doffs } => {
                        DepthLayer::from_disparity(color, &map, *intrinsics, baseline, doffs)?
                    }
                };
                let kind_name = match depth.kind {
                    DepthKind::Depth => "depth",
                    DepthKind::Disparity { .. } => "disparity",
                };
                // A layer with no usable depth draws nothing: say so instead of a blank frame.
                if d.reference_view(id)?.frame.covered_count() == 0 {
                    let e = IbrError::bad_file(
                        &depth_path,
                        format!(
                            "view 1: no pixel of the {map_w}x{map_h} {kind_name} map is usable \
                             (every value is NaN, infinite, invalid, or gives a depth that is not \
                             positive): the layer would draw nothing"
                        ),
                    );
                    return Err(self.in_layer(index, e));
                }
                let mut others = Vec::with_capacity(listed.len());
                for (k, sv) in listed.into_iter().enumerate() {
                    others.push(self.read_other_view(
                        index,
                        k + 2,
                        sv,
                        intrinsics,
                        &d,
                        files,
                        &budget,
                    )?);
                }
                self.check_distinct_views(index, &d.camera, &color_path, &others)?;
                let seconds: Vec<SecondView> = others
                    .iter()
                    .map(|o| SecondView {
                        color: &o.color,
                        camera: o.camera,
                        depth: o.depth.as_ref(),
                    })
                    .collect();
                // Names the layer; the message names the view.
                let views = d
                    .views_of(id, &seconds, mesh)
                    .map_err(|e| self.in_layer(index, e))?;
                *confidence = views.iter().map(|v| v.counts()).collect();
                let views: Vec<ReferenceView> = views.into_iter().map(|v| v.view).collect();
                self.check_views_reach(index, &views, &depth_path, &others)?;
                LayerSource::views(views)
            }
            LayerSourceDescription::ImagePair {
                image1,
                image2,
                correspondence,
                intrinsics1,
                camera2,
                settings,
            } => {
                let camera1 = Camera::new(*intrinsics1, Pose::IDENTITY);
                camera1.validate()?;
                let camera2 = camera2.camera(*intrinsics1)?;
                let (bytes, p1) = files.read(self, image1)?;
                let img1 = budget.color(&bytes, &p1)?;
                let (bytes, p2) = files.read(self, image2)?;
                let img2 = budget.color(&bytes, &p2)?;
                let (bytes, pc) = files.read(self, &correspondence.path)?;
                let map = match correspondence.format {
                    CorrespondenceFormat::Disparity => {
                        CorrespondenceMap::from_disparity(&budget.scalar_map(
                            &bytes,
                            &pc,
                            &encoding(correspondence.scale, correspondence.invalid),
                        )?)
                    }
                    CorrespondenceFormat::Flow => {
                        CorrespondenceMap::from_flow(&budget.pfm(&bytes, &pc)?, &pc)?
                    }
                };
                if (map.width, map.height) != (img1.width, img1.height) {
                    return Err(IbrError::SizeMismatch {
                        what: format!(
                            "correspondence map {} (for image {})",
                            pc.display(),
                            p1.display()
                        ),
                        got_w: map.width,
                        got_h: map.height,
                        want_w: img1.width,
                        want_h: img1.height,
                    });
                }
                let pair = CorrespondenceLayer::new(img1, img2, &map, camera1, camera2, settings)?;
                LayerSource::views(pair.reference_views(id)?.into())
            }
            LayerSourceDescription::Photographs(_) => {
                let (source, report) =
                    self.register_photographs_counted(index, files, progress, scene_usage)?;
                return Ok((source, Some(report)));
            }
            LayerSourceDescription::CutOut(_) => LayerSource::CutOut(Arc::new(self.cutout(
                index,
                files,
                background_focal,
                &budget,
            )?)),
            LayerSourceDescription::Model(m) => {
                let (bytes, shown) = files.read(self, &m.path)?;
                // A `.gltf`'s external buffers and images are read beside it.
                let local = files.local(self, &m.path);
                let base = local.parent().map(Path::to_path_buf).unwrap_or_default();
                let model = Model::from_slice_with(&bytes, &base, &shown, &self.limits)
                    .map_err(|e| self.in_layer(index, e))?;
                LayerSource::Model(Arc::new(model))
            }
            LayerSourceDescription::Video(v) => {
                let clip = self.load_video_with(index, files)?;
                LayerSource::video(&clip, v.frame).map_err(|e| self.in_layer(index, e))?
            }
        };
        Ok((source, None))
    }

    /// The clip of video layer `index`, read from its description file (frames are decoded
    /// when asked for).
    pub fn load_video(&self, index: usize) -> Result<VideoClip> {
        self.load_video_with(index, &SceneDirectory)
    }

    /// [`SceneDescription::load_video`] with the clip found through `files` (a clip decodes its
    /// frames from its folder on the local filesystem).
    pub fn load_video_with(&self, index: usize, files: &dyn SceneFiles) -> Result<VideoClip> {
        let layer = self.layer_at(index)?;
        let LayerSourceDescription::Video(v) = &layer.source else {
            return Err(self.in_layer(index, IbrError::Invalid("not a video layer".into())));
        };
        self.validate_layer(index, layer)
            .map_err(|e| self.in_layer(index, e))?;
        VideoClip::load_in(&files.local_scope(self), &v.clip, &self.limits)
            .map_err(|e| self.in_layer(index, e))
    }

    /// Builds the scene's [`Environment`] and draws it once. The background must build (it
    /// fixes the reference viewpoints); every other layer that cannot be loaded, or that loads
    /// but cannot be drawn (an empty mask, a pose behind the cameras, photographs that do not
    /// register), is reported by name in [`SceneEnvironment::failures`] and the rest is built.
    /// Photographs layers are registered (or read from their cache) on this thread; their
    /// reports are in [`SceneEnvironment::registrations`].
    pub fn build_environment(&self) -> Result<SceneEnvironment> {
        self.build_environment_with(&mut SceneDirectory, &|_, _| ())
    }

    /// [`SceneDescription::build_environment`] with the files read through `files`, calling
    /// `progress(layer index, progress)` while a photographs layer registers.
    pub fn build_environment_with(
        &self,
        files: &mut dyn SceneFiles,
        progress: &dyn Fn(usize, Progress),
    ) -> Result<SceneEnvironment> {
        let first = self
            .layers
            .first()
            .ok_or_else(|| self.error("the scene has no layers"))?;
        let scene_usage = Cell::default();
        let mut registrations = vec![];
        let mut record = |index: usize, report: Option<RegistrationReport>| {
            if let Some(report) = report {
                registrations.push(LayerRegistration {
                    index,
                    name: self.layers[index].name.clone(),
                    report,
                });
            }
        };
        // The background fixes the reference views: its failure is the scene's, named so.
        let background_error = |e: IbrError| self.in_layer(0, e);
        let (background, report) = self
            .source_with(
                0,
                files,
                self.background_focal(),
                &|p| progress(0, p),
                &scene_usage,
            )
            .map_err(background_error)?;
        record(0, report);
        let mut environment =
            Environment::new(first.name.clone(), background).map_err(background_error)?;
        // Cut-outs without a focal length take the background's, also where the scene does not
        // give it (photographs).
        let background_focal = environment
            .reference_cameras()
            .first()
            .map(|c| c.intrinsics.focal);
        let mut layer_ids = vec![Some(0)];
        let mut failures = vec![];
        let fail = |index: usize, error: IbrError| LayerFailure {
            index,
            name: self.layers[index].name.clone(),
            error: Arc::new(self.in_layer(index, error)),
        };
        for (index, layer) in self.layers.iter().enumerate().skip(1) {
            let added = self
                .source_with(
                    index,
                    files,
                    background_focal,
                    &|p| progress(index, p),
                    &scene_usage,
                )
                .and_then(|(source, report)| {
                    record(index, report);
                    match source {
                        LayerSource::Model(model) => {
                            environment.add_model(layer.name.clone(), model, layer.placement()?)
                        }
                        source => {
                            environment.add_layer(layer.name.clone(), source, layer.placement()?)
                        }
                    }
                });
            match added {
                Ok(id) => layer_ids.push(Some(id)),
                Err(e) => {
                    layer_ids.push(None);
                    failures.push(fail(index, e));
                }
            }
        }
        let report = environment.update();
        for (id, error) in report.failed {
            let Some(index) = layer_ids.iter().position(|&l| l == Some(id)) else {
                continue;
            };
            let error = self.in_layer_shared(index, error);
            if index == 0 {
                return Err(error);
            }
            failures.push(LayerFailure {
                index,
                name: self.layers[index].name.clone(),
                error: Arc::new(error),
            });
        }
        failures.sort_by_key(|f| f.index);
        Ok(SceneEnvironment {
            environment,
            layer_ids,
            failures,
            registrations,
        })
    }

    /// Builds every layer, failing on the first that cannot be built.
    pub fn build_layers(&self) -> Result<Vec<BuiltLayer>> {
        (0..self.layers.len())
            .map(|i| self.build_layer(i))
            .collect()
    }
}

/// Pixels and estimated bytes the images a scene's layers read so far take: the running total
/// checked against [`Limits::scene_pixels`] and [`Limits::scene_bytes`] (see
/// [`SceneDescription::layer_source_counted`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct SceneUsage {
    pixels: u64,
    bytes: u64,
}

/// The images one layer reads, counted against the layer's and the scene's limits from their
/// headers before each is decoded.
pub(super) struct Budget<'a> {
    limits: &'a Limits,
    scene: &'a Cell<SceneUsage>,
    layer: Cell<SceneUsage>,
}

impl<'a> Budget<'a> {
    fn new(limits: &'a Limits, scene: &'a Cell<SceneUsage>) -> Self {
        Budget {
            limits,
            scene,
            layer: Cell::default(),
        }
    }

    /// Checks the image's header and counts it; nothing is charged when a limit is exceeded.
    fn charge(&self, bytes: &[u8], path: &Path) -> Result<()> {
        let header = probe_image(bytes, path, self.limits)?;
        let pixels = header.pixels();
        let add = |u: SceneUsage| SceneUsage {
            pixels: u.pixels.saturating_add(pixels),
            bytes: u
                .bytes
                .saturating_add(pixels.saturating_mul(LAYER_BYTES_PER_PIXEL)),
        };
        let (layer, scene) = (add(self.layer.get()), add(self.scene.get()));
        let l = self.limits;
        let size = format!("{}x{}", header.width, header.height);
        Limits::check(
            path,
            format!("the pixels this layer reads, with this {size} image,"),
            "layer_pixels",
            layer.pixels,
            l.layer_pixels,
        )?;
        Limits::check(
            path,
            format!("the estimated memory of this layer, with this {size} image, in bytes,"),
            "layer_bytes",
            layer.bytes,
            l.layer_bytes,
        )?;
        Limits::check(
            path,
            format!("the pixels the scene's layers read, with this {size} image,"),
            "scene_pixels",
            scene.pixels,
            l.scene_pixels,
        )?;
        Limits::check(
            path,
            format!(
                "the estimated memory of the scene's layers, with this {size} image, in bytes,"
            ),
            "scene_bytes",
            scene.bytes,
            l.scene_bytes,
        )?;
        self.layer.set(layer);
        self.scene.set(scene);
        Ok(())
    }

    pub(super) fn color(&self, bytes: &[u8], path: &Path) -> Result<ColorImage> {
        self.charge(bytes, path)?;
        decode_color_with(bytes, path, self.limits)
    }

    pub(super) fn scalar_map(
        &self,
        bytes: &[u8],
        path: &Path,
        encoding: &MapEncoding,
    ) -> Result<ScalarMap> {
        self.charge(bytes, path)?;
        decode_scalar_map_with(bytes, path, encoding, self.limits)
    }

    fn pfm(&self, bytes: &[u8], path: &Path) -> Result<FloatImage> {
        self.charge(bytes, path)?;
        decode_pfm_with(bytes, path, self.limits)
    }
}

pub(super) fn encoding(scale: f64, invalid: Option<u16>) -> MapEncoding {
    MapEncoding { scale, invalid }
}
