//! The rendering pipeline's tests in one binary (each test binary links Bevy through the crate,
//! so one binary links it once): geometry, layers and models, transfer, hole classification and
//! fills, reference selection, whole environments, soft cut-out edges, and property tests of the
//! renderer's invariants. Run one file's tests with a filter, e.g.
//! `cargo test --release --test pipeline transfer::`.

#[path = "../common/mod.rs"]
mod common;
mod environment;
mod geometry;
mod holes;
mod invariants;
mod layers;
mod model;
mod references;
mod soft_edges;
mod support;
mod transfer;
