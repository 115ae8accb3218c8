//! The RON scene description: layers, a camera path and output settings.
//!
//! A scene file lists its layers (the first is the **background**: its reference views fix the
//! environment frame), a path for the virtual camera and, optionally, how to render. Paths in
//! the file are relative to the file itself. Everything is in the vision axes of the background's
//! first reference camera (x right, y down, z forward), in the units of the background's depth
//! (for a disparity map, the units of its baseline).
//!
//! ```ron
//! (
//!     layers: [
//!         (
//!             name: "motorcycle",
//!             source: DepthImage(
//!                 color: "motorcycle/left.png",
//!                 depth: (
//!                     path: "motorcycle/disp_left.pfm",
//!                     kind: Disparity(baseline: 0.193001, doffs: 31.086),
//!                 ),
//!                 intrinsics: (focal: 994.978, principal: (311.193, 254.877)),
//!                 // No camera: the rectified right camera of the disparity map.
//!                 second_view: (color: "motorcycle/right.png"),
//!             ),
//!         ),
//!         (
//!             // A cut-out (alpha mask) 3 m away, turned 20 degrees about its middle.
//!             name: "logo",
//!             source: CutOut((image: "cutouts/logo.png", depth: 3.0, focal: 2100.0)),
//!             pose: (translation: (0.9, -0.3, 0.0), rotation_deg: (0.0, 20.0, 0.0)),
//!             pivot: (0.0, 0.0, 3.0),
//!         ),
//!         (
//!             // The same two photographs registered (no disparity map), made metric by the
//!             // stereo baseline; moved left and halved in size.
//!             name: "photos",
//!             source: Photographs((
//!                 image1: "motorcycle/left.png",
//!                 image2: "motorcycle/right.png",
//!                 baseline: 0.193001,
//!                 focal: 994.978,
//!             )),
//!             pose: (translation: (-0.4, 0.0, 0.0), scale: 0.5),
//!         ),
//!         (
//!             // A glTF model in its own units (here angstrom), 1.7 m away, scaled to metres.
//!             name: "caffeine",
//!             source: Model((path: "models/caffeine.glb")),
//!             pose: (translation: (-0.22, -0.25, 1.7), scale: 0.045),
//!         ),
//!         (
//!             // Frame 3 of a matted clip; the Bevy plugin plays it from there.
//!             name: "spinning box",
//!             source: Video((clip: "video/spinning_box/clip.ron", frame: 3, looped: true)),
//!             pose: (translation: (0.3, -0.25, 1.8), scale: 0.2),
//!         ),
//!     ],
//!     camera_path: (
//!         keyframes: [
//!             (position: (0.0, 0.0, 0.0), frames: 12),
//!             (position: (-0.08, 0.0, 0.1), rotation_deg: (0.0, 3.0, 0.0), frames: 12),
//!         ],
//!         looped: true,
//!     ),
//! )
//! ```
//!
//! `Option` fields may be written without `Some(...)` (RON's `implicit_some` is on).
//!
//! A depth-image layer may have more reference views than two: `views: [(color: "b.png",
//! camera: (position: (0.5, 0.0, 0.0)), depth: (path: "b.pfm")), ...]` lists views 2, 3, ...,
//! each with its camera relative to view 1 and optionally its own depth or disparity map
//! (`second_view` is the shorthand for a list of one). Renders use the views nearest to each
//! virtual view ([`RenderSettings::references`](crate::view::RenderSettings)).
//!
//! [`SceneDescription::build_environment`] turns a scene into an [`Environment`](crate::composite::Environment): the
//! background must build, every other layer that fails to load or to draw is reported by name
//! and left out. `output` may choose the [`RenderMethod`](crate::view::RenderMethod) and the
//! [`InterlayerFill`](crate::view::InterlayerFill) along with
//! the renderer's settings. A `Photographs` layer ([`PhotographsDescription`]) is registered
//! while the environment is built (a few seconds for a 741x500 pair, at once from its cache the
//! next time) and its accuracy is reported in [`SceneEnvironment::registrations`].
//!
//! Every layer kind is built from its description in one place,
//! [`SceneDescription::layer_source_with`], which reads the files through a [`SceneFiles`]:
//! [`SceneDirectory`] for files on disk, the Bevy plugin's asset loader for its asset sources.
//!
//! Rotations are given in degrees as `(rx, ry, rz)` and mean `R = Rz(rz) Ry(ry) Rx(rx)` about
//! the environment's axes. For a camera, positive `ry` pans to the right and positive `rx`
//! tilts up. Layer kinds are [`LayerSourceDescription`] variants; a new kind is a new variant,
//! and every layer already carries its [`LayerPose`] (identity by default).

mod build;
mod files;
mod path;
mod photographs;
mod save;
mod schema;
mod validate;
mod views;

pub use build::*;
pub use files::*;
pub use path::*;
pub use photographs::*;
pub use save::*;
pub use schema::*;
pub use validate::*;
