//! Everything that drives a Bevy `App` with the plugin, in one test binary (each binary links
//! Bevy, so one binary links it once): the plugin's systems under `MinimalPlugins` with no
//! window, scenes with models and video, and the examples in a real window.
//!
//! `tests/plugin_alloc.rs` stays a binary of its own: its counting allocator would see the other
//! tests' allocations.

#[path = "../common/mod.rs"]
mod common;
mod environments;
mod layers;
mod photographs;
mod scene_models;
mod scenes;
mod support;
mod views;
mod window;
