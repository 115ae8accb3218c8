//! Every frame, every active view: transfer its environment's composite and fill the holes
//! ([`IbrSystems::RenderViews`]), then write the result into the view's image
//! ([`IbrSystems::Upload`]).

use std::sync::Arc;
use std::time::Instant;

use bevy::app::{App, Plugin};
use bevy::asset::{AssetId, Assets};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::InternedScheduleLabel;
use bevy::image::Image;
use bevy::log::{error, warn};
use bevy::transform::components::Transform;

use crate::error::{IbrError, Result};

use super::IbrSystems;
use super::components::{
    IbrView, IbrViewImage, IbrViewOutput, VIEW_IMAGE_FORMAT, ViewOverlay, new_view_image,
};
use super::environment::{IbrEnvironment, ViewOf};
use super::stats::{IbrStats, ViewFrameStats};

/// Renders every [`IbrView`] ([`IbrSystems::RenderViews`]) and writes it into its image
/// ([`IbrSystems::Upload`]).
pub struct IbrViewsPlugin {
    /// The schedule the systems run in.
    pub schedule: InternedScheduleLabel,
}

impl Plugin for IbrViewsPlugin {
    fn build(&self, app: &mut App) {
        super::configure_sets(app, self.schedule);
        app.init_resource::<IbrStats>().add_systems(
            self.schedule,
            (
                render_views
                    .run_if(any_with_component::<IbrView>)
                    .in_set(IbrSystems::RenderViews),
                upload_views
                    .run_if(any_with_component::<IbrView>)
                    .in_set(IbrSystems::Upload),
            ),
        );
    }
}

/// Triggered on a view entity when its render fails with another error than in its last frame
/// (so once when it starts failing, not every frame), for an observer to react without polling
/// [`IbrViewOutput::error`], which holds the error while it lasts. The view shows its background
/// colour meanwhile and renders again as soon as the cause is gone.
#[derive(EntityEvent, Clone, Debug)]
pub struct ViewFailed {
    /// The view entity.
    pub entity: Entity,
    /// Why it failed.
    pub error: Arc<IbrError>,
}

/// Transfers and fills every active view from its environment's composite.
fn render_views(
    mut commands: Commands,
    environments: Query<&IbrEnvironment>,
    mut views: Query<(
        Entity,
        &IbrView,
        &Transform,
        Option<&ViewOf>,
        &mut IbrViewOutput,
    )>,
    mut stats: ResMut<IbrStats>,
) {
    for (entity, view, transform, of, mut output) in &mut views {
        if !view.active {
            continue;
        }
        let output = &mut *output;
        let start = Instant::now();
        let state = of.and_then(|of| environments.get(of.0).ok());
        let result = render_one(state, view, transform, output);
        let render = start.elapsed();

        let ok = result.is_ok();
        match result {
            Ok(()) => {
                let stats = output.renderer.stats();
                // Once when the view starts seeing nothing, not every frame.
                if let Some(warning) = stats.warning()
                    && !(output.rendered && output.stats.sees_nothing())
                {
                    warn!("bevy_layered_ibr: view {entity}: {warning}");
                }
                output.error = None;
                output.stats = stats;
            }
            Err(e) => {
                let message = e.to_string();
                let error = Arc::new(e);
                if output.error.as_ref().map(|e| e.to_string()) != Some(message.clone()) {
                    error!("bevy_layered_ibr: view {entity}: {message}");
                    commands.trigger(ViewFailed {
                        entity,
                        error: error.clone(),
                    });
                }
                output.error = Some(error);
                output.stats = Default::default();
            }
        }
        // Whether the image still shows this render: the renderer reused its last frame, which
        // was written (the upload stage decides with the view's and image's own changes).
        output.reused = ok && output.rendered && output.renderer.stats().reused;
        output.rendered = ok;
        output.render_time = render;
        output.upload_time = Default::default();
        output.stats_slot = Some(stats.views.len());
        stats.record_view(ViewFrameStats {
            entity,
            render,
            upload: Default::default(),
            stats: output.stats,
            ok,
        });
    }
}

/// Writes every view rendered this frame into its image.
fn upload_views(
    mut views: Query<(Entity, Ref<IbrView>, Mut<IbrViewImage>, &mut IbrViewOutput)>,
    mut images: ResMut<Assets<Image>>,
    mut stats: ResMut<IbrStats>,
) {
    for (entity, view, mut image, mut output) in &mut views {
        let Some(slot) = output.stats_slot.take() else {
            continue;
        };
        // An unchanged view (same environment, camera, size and settings: the renderer reused
        // its last frame) whose image already holds that frame is not written again, so the
        // image is not marked modified and not uploaded.
        let unchanged = output.reused
            && !view.is_changed()
            && !image.is_changed()
            && images.get(&image.0).is_some();
        let start = Instant::now();
        let written = if unchanged {
            Ok(())
        } else {
            write_image(&mut images, &mut image, &view, &output, output.rendered)
        };
        let upload = start.elapsed();
        if let Err(e) = written {
            warn!("bevy_layered_ibr: view {entity}: {e}");
        }
        output.upload_time = upload;
        stats.record_upload(slot, upload);
    }
}

fn render_one(
    state: Option<&IbrEnvironment>,
    view: &IbrView,
    transform: &Transform,
    output: &mut IbrViewOutput,
) -> Result<()> {
    let state = state.ok_or_else(|| {
        IbrError::Invalid("the view's ViewOf names no entity with an IbrEnvironment".into())
    })?;
    let env = state.environment().ok_or_else(|| {
        IbrError::Invalid("no environment: no background layer has loaded".into())
    })?;
    let camera = view.camera(transform)?;
    output
        .renderer
        .render(env, &camera, view.width, view.height, &view.settings)?;
    Ok(())
}

/// Writes the view's last render (or its background colour after a failure) into its image, in
/// place. The image is (re)created only when it is missing or has another size or format.
fn write_image(
    images: &mut Assets<Image>,
    // A `Mut`, so that only a new handle marks the component changed.
    handle: &mut Mut<IbrViewImage>,
    view: &IbrView,
    output: &IbrViewOutput,
    rendered: bool,
) -> Result<()> {
    let (w, h) = (view.width, view.height);
    let bytes = w as usize * h as usize * 4;
    // The default handle is Bevy's shared placeholder image (white, used by sprites without a
    // texture): never write into it, give the view its own image instead.
    if handle.0.id() == AssetId::default() {
        handle.0 = images.add(new_view_image(w, h, view.background));
    }
    let usable = images.get(&handle.0).is_some_and(|img| {
        img.width() == w
            && img.height() == h
            && img.texture_descriptor.format == VIEW_IMAGE_FORMAT
            && img.data.as_ref().is_some_and(|d| d.len() == bytes)
    });
    if !usable {
        let fresh = new_view_image(w, h, view.background);
        if let Some(mut img) = images.get_mut(&handle.0) {
            // Keep the user's handle (and sampler) so whatever shows it keeps showing it.
            let sampler = img.sampler.clone();
            *img = fresh;
            img.sampler = sampler;
        } else {
            handle.0 = images.add(fresh);
        }
    }
    let Some(mut img) = images.get_mut(&handle.0) else {
        return Err(IbrError::Invalid("the view image vanished".into()));
    };
    let Some(data) = img.data.as_mut() else {
        return Err(IbrError::Invalid("the view image has no CPU data".into()));
    };
    let out = data.as_mut_slice();
    if !rendered {
        for px in out.chunks_exact_mut(4) {
            px.copy_from_slice(&view.background);
        }
        return Ok(());
    }
    let r = output.renderer.output();
    match view.overlay {
        ViewOverlay::Off => r.frame.write_rgba8(out, view.background),
        ViewOverlay::Holes => {
            r.holes.write_rgba(&r.frame, out);
            Ok(())
        }
    }
}
