//! Where a scene's files are read from: the scene's directory, or an asset source.

use std::path::{Path, PathBuf};

use crate::error::{IbrError, Result};

use super::*;

/// Where a scene's layers get the files they name.
///
/// [`SceneDescription::layer_source_with`] and [`SceneDescription::build_layer_with`] read
/// colour, depth, disparity, correspondence, mask and model files through
/// [`SceneFiles::read`] (all of them listed by [`SceneDescription::layer_files`]); what is
/// opened from the local filesystem (a glTF's external buffers, a video clip and its frames,
/// photographs to register and their cache) is found through [`SceneFiles::local`].
/// [`SceneDirectory`] is the filesystem under the scene's directory; the Bevy plugin's asset
/// loader reads through its asset source.
pub trait SceneFiles {
    /// The bytes of `file` (as the scene writes it), and the name errors about it show.
    fn read(&mut self, scene: &SceneDescription, file: &Path) -> Result<(Vec<u8>, PathBuf)>;
    /// Where `file` (as the scene writes it) is on the local filesystem.
    fn local(&self, scene: &SceneDescription, file: &Path) -> PathBuf;
}

/// The files of a scene on the filesystem, relative to [`SceneDescription::base_dir`].
#[derive(Clone, Copy, Debug, Default)]
pub struct SceneDirectory;

impl SceneFiles for SceneDirectory {
    fn read(&mut self, scene: &SceneDescription, file: &Path) -> Result<(Vec<u8>, PathBuf)> {
        let path = scene.resolve(file);
        let bytes = std::fs::read(&path).map_err(|e| IbrError::io(&path, e))?;
        Ok((bytes, path))
    }

    fn local(&self, scene: &SceneDescription, file: &Path) -> PathBuf {
        scene.resolve(file)
    }
}
