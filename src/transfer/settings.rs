//! How a transfer resamples and orders its samples.

use crate::error::{IbrError, Result};

/// Which reference pixel shows where several land on one target pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum TransferOrder {
    /// McMillan and Bishop's occlusion-compatible painter order (sequential, no depth test).
    OcclusionCompatible,
    /// Nearest depth wins; parallel over rows.
    #[default]
    ZBuffer,
}

/// How a covered target pixel takes its colour from the reference.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Resample {
    /// The colour of the reference pixel that landed there.
    Nearest,
    /// The reference sampled bilinearly at the exact preimage of the target pixel centre (same
    /// layer, depth-continuous taps only).
    #[default]
    Bilinear,
}

/// Parameters of the forward transfer.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TransferSettings {
    /// Visibility order.
    pub order: TransferOrder,
    /// Colour resampling of covered pixels.
    pub resample: Resample,
    /// Relative depth difference below which two reference pixels count as one surface (for the
    /// bilinear taps).
    pub depth_tolerance: f32,
    /// A later reference replaces a pixel an earlier one covered only where it is nearer by this
    /// fraction of the depth.
    pub merge_margin: f32,
    /// A covered pixel inside a gap of at most two pixels in a nearer surface (nearer samples of
    /// one layer on both sides along a row, column or diagonal, nearer by more than this
    /// fraction of its depth) is a far sample seen through a crack of the magnified near
    /// surface; it is uncovered so that the hole fill completes the near surface. 0 turns the
    /// test off.
    pub see_through_margin: f32,
    /// On by default. Where the view magnifies the first reference (a reference cell covers more than
    /// [`CELL_MIN_AREA`] target pixels), splat each reference cell whose four corners lie on one
    /// surface over the target pixels it covers, each with the bilinear colour at its exact
    /// preimage, instead of the one pixel its sample lands in (z-buffer order, bilinear
    /// resampling). The magnification cracks the EWA would fill are then not left at all; the
    /// colour is the one the EWA's tent gives them (see
    /// [`EwaSettings::bilinear_when_magnified`](crate::fill::ewa::EwaSettings)), at a fraction
    /// of the cost. Cells across a silhouette are not splatted; their holes go to the
    /// classification and the fills as before.
    pub splat_cells: bool,
}

/// The least area (target pixels) of a reference cell's image for [`TransferSettings::splat_cells`]
/// to splat it: below it the cracks are sparse and the EWA fills them.
pub const CELL_MIN_AREA: f32 = 1.25;

/// The largest entry of the transfer's Jacobian (target pixels per reference pixel) for which a
/// cell is splatted; beyond it (a magnification of more than this) the hole fill takes over.
pub(super) const CELL_MAX_STRETCH: f32 = 4.0;

impl Default for TransferSettings {
    fn default() -> Self {
        TransferSettings {
            order: TransferOrder::default(),
            resample: Resample::default(),
            depth_tolerance: 0.05,
            merge_margin: 0.02,
            see_through_margin: 0.1,
            splat_cells: true,
        }
    }
}

impl TransferSettings {
    /// Fails for negative or non-finite tolerances.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("depth_tolerance", self.depth_tolerance),
            ("merge_margin", self.merge_margin),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(IbrError::Invalid(format!(
                    "transfer setting {name} = {v} is outside [0, 1)"
                )));
            }
        }
        Ok(())
    }
}
