//! Helpers shared by every test binary; each binary includes this file with
//! `#[path = "../common/mod.rs"] mod common;`, and uses what it needs of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The crate's `assets/` folder.
pub fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets")
}

/// A file under `assets/`.
pub fn asset(rel: &str) -> PathBuf {
    assets().join(rel)
}

/// The bundled Middlebury 2014 Motorcycle pair (`assets/motorcycle/`, see its ATTRIBUTION.md):
/// its calibration, and the scene text of the layers the tests build on it. One copy here, so a
/// change to the bundled data changes every test that uses it.
pub mod motorcycle {
    /// Focal length of both cameras, pixels.
    pub const FOCAL: f64 = 994.978;
    /// Principal point of the left camera, pixels.
    pub const PRINCIPAL_LEFT: (f64, f64) = (311.193, 254.877);
    /// Principal point of the right camera: the left one moved by the disparity offset.
    pub const PRINCIPAL_RIGHT: (f64, f64) = (342.279, 254.877);
    /// The right camera's offset along x, metres.
    pub const BASELINE: f64 = 0.193001;
    /// Disparity offset between the two principal points, pixels.
    pub const DOFFS: f64 = 31.086;

    /// Scene text of an intrinsics block for the left camera.
    pub fn intrinsics_left() -> String {
        let (cx, cy) = PRINCIPAL_LEFT;
        format!("(focal: {FOCAL}, principal: ({cx}, {cy}))")
    }

    /// Scene text of the Motorcycle background as a `DepthImage` layer named `name`: the left
    /// image and its ground-truth disparity from `folder` (relative to the scene's folder, or
    /// absolute), `depth_extra` appended inside the depth block (e.g. `", scale: 2.0"`),
    /// `intrinsics` as given (e.g. [`intrinsics_left`]), the right image as its second view when
    /// `second_view`, and `layer_extra` appended inside the layer (e.g. a pose).
    pub fn depth_layer(
        name: &str,
        folder: &str,
        depth_extra: &str,
        intrinsics: &str,
        second_view: bool,
        layer_extra: &str,
    ) -> String {
        let second = if second_view {
            format!("\n                second_view: (color: \"{folder}/right.png\"),")
        } else {
            String::new()
        };
        format!(
            r#"(
            name: "{name}",
            source: DepthImage(
                color: "{folder}/left.png",
                depth: (path: "{folder}/disp_left.pfm", kind: Disparity(baseline: {BASELINE}, doffs: {DOFFS}){depth_extra}),
                intrinsics: {intrinsics},{second}
            ),
            {layer_extra}
        )"#
        )
    }

    /// Scene text of a `Photographs` source on the pair in `folder`, with the true baseline and
    /// intrinsics given (the registration recovers the rest).
    pub fn photographs(folder: &str) -> String {
        let (lx, ly) = PRINCIPAL_LEFT;
        let (rx, ry) = PRINCIPAL_RIGHT;
        format!(
            r#"Photographs((
                image1: "{folder}/left.png",
                image2: "{folder}/right.png",
                baseline: {BASELINE},
                intrinsics1: (focal: {FOCAL}, principal: ({lx}, {ly})),
                intrinsics2: (focal: {FOCAL}, principal: ({rx}, {ry})),
            ))"#
        )
    }
}
