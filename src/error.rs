//! The crate's error type.
//!
//! Every fallible entry point returns [`Result`]. Errors carry enough context to act on: the file
//! that failed and why, the layer that is degenerate, the geometry that cannot be estimated.
//! Nothing reachable from user data panics.

use std::path::PathBuf;
use std::sync::Arc;

/// Errors of the library.
#[derive(Debug, thiserror::Error)]
pub enum IbrError {
    /// A file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// A file was read but its contents are not what they should be.
    #[error("{path}: {reason}")]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Two inputs that must agree in size do not.
    #[error("size mismatch: {what} is {got_w}x{got_h}, expected {want_w}x{want_h}")]
    SizeMismatch {
        /// Which input.
        what: String,
        /// Its width.
        got_w: u32,
        /// Its height.
        got_h: u32,
        /// The expected width.
        want_w: u32,
        /// The expected height.
        want_h: u32,
    },
    /// A number that must be finite (a pose, a depth, an intrinsic) is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(String),
    /// Geometry that cannot be estimated or used: too few or collinear matches, coincident
    /// cameras, a virtual camera at the reference centre, a singular matrix.
    #[error("degenerate geometry: {0}")]
    Degenerate(String),
    /// A parameter outside its valid range (a zero size, a negative scale, ...).
    #[error("invalid parameter: {0}")]
    Invalid(String),
    /// An asset loaded through Bevy's asset server (a scene file) failed to load.
    #[error("the {what} asset {path} failed to load: {reason}")]
    AssetFailed {
        /// What kind of asset (`scene`, ...).
        what: String,
        /// Its asset path.
        path: String,
        /// What the asset server said.
        reason: String,
    },
    /// More than one layer is marked as the background; the marked layer that was already the
    /// background stays, the others get this error.
    #[error("a second layer has the Background marker; only one layer can be the background")]
    SecondBackground,
    /// An index past the end of what it indexes: a reference index of a layer source, a video
    /// frame, a layer of a scene.
    #[error("{what} {index} is out of range (there are {len})")]
    IndexOutOfRange {
        /// What the index selects, with the file or source it indexes where there is one.
        what: String,
        /// The index asked for.
        index: usize,
        /// How many there are.
        len: usize,
    },
    /// An input over one of the [`crate::limits::Limits`]: refused before it is allocated.
    #[error(
        "{file}: {what} is {value}, over the limit of {limit} (raise Limits::{setting} to allow it)"
    )]
    Limit {
        /// The file (or the option) that asked for it.
        file: PathBuf,
        /// What was too large.
        what: String,
        /// The field of [`crate::limits::Limits`] that sets the limit.
        setting: &'static str,
        /// How much the input asked for.
        value: u64,
        /// The limit.
        limit: u64,
    },
    /// A layer of a scene that failed (for the background, the whole scene fails with it): the
    /// scene, the layer (`layer 0 (background "wall")`, `layer 2 ("logo")`) and the error, kept
    /// as it was so it can still be matched ([`IbrError::innermost`]). Every error about one
    /// layer of a scene (its numbers, its files, its draw) has this shape.
    #[error("scene {scene}: {layer}: {source}")]
    Layer {
        /// The scene file.
        scene: PathBuf,
        /// The layer, as errors name it ([`crate::scene::layer_label`]).
        layer: String,
        /// What went wrong (shared: the environment keeps a failed layer's draw error too).
        #[source]
        source: Arc<IbrError>,
    },
    /// A scene description that does not parse or refers to something that does not exist.
    #[error("scene {path}: {reason}")]
    Scene {
        /// The scene file (or `<memory>`).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// Result with [`IbrError`].
pub type Result<T, E = IbrError> = std::result::Result<T, E>;

impl IbrError {
    /// Wraps an I/O error with the file it came from.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        IbrError::Io {
            path: path.into(),
            source,
        }
    }

    /// The error inside any [`IbrError::Layer`] wrappers.
    pub fn innermost(&self) -> &IbrError {
        match self {
            IbrError::Layer { source, .. } => source.innermost(),
            e => e,
        }
    }

    /// A file whose contents are wrong.
    pub fn bad_file(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        IbrError::BadFile {
            path: path.into(),
            reason: reason.into(),
        }
    }
}

/// Fails with [`IbrError::NonFinite`] unless every value is finite.
pub(crate) fn ensure_finite(what: &str, values: &[f64]) -> Result<()> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(IbrError::NonFinite(what.to_string()))
    }
}
