//! A new environment composed of independent layers (paper: "Compositing for multi-layered IBR").
//!
//! The first layer is the background and fixes the two reference viewpoints. Every layer is drawn
//! into both of them, and the drawings are merged by depth into the cached composite pair; novel
//! views are transferred from that pair and their holes filled by type.

pub mod composite;
pub mod placement;

pub use placement::Placement;
