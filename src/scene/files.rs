//! Where a scene's files are read from: the scene's directory, or an asset source.

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::limits::{open_regular_file, read_opened_file};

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
    /// [`SceneFiles::local`], refused with an error naming the scene when `file` leaves the
    /// folders the scene's [`Limits::files`](crate::limits::Limits) allows (lexically or through
    /// a symbolic link; see [`FileAccess::resolve`](crate::limits::FileAccess::resolve)).
    fn local_checked(&self, scene: &SceneDescription, file: &Path) -> Result<PathBuf> {
        scene.resolve_checked(file)?;
        Ok(self.local(scene, file))
    }
}

/// The files of a scene on the filesystem, relative to [`SceneDescription::base_dir`] and
/// inside the folders its [`Limits::files`](crate::limits::Limits) allows; only regular files of
/// at most [`Limits::file_bytes`](crate::limits::Limits) are read.
#[derive(Clone, Copy, Debug, Default)]
pub struct SceneDirectory;

impl SceneFiles for SceneDirectory {
    fn read(&mut self, scene: &SceneDescription, file: &Path) -> Result<(Vec<u8>, PathBuf)> {
        let path = scene.resolve_checked(file)?;
        let max = scene.limits.file_bytes;
        // Checked again once open: a link swapped in after the check is not read.
        let opened = open_regular_file(&path, max)?;
        scene
            .limits
            .files
            .confine_opened(&scene.source_path, &scene.base_dir, file, &opened)?;
        let bytes = read_opened_file(opened, &path, max)?;
        Ok((bytes, path))
    }

    fn local(&self, scene: &SceneDescription, file: &Path) -> PathBuf {
        scene.resolve(file)
    }

    fn local_checked(&self, scene: &SceneDescription, file: &Path) -> Result<PathBuf> {
        scene.resolve_checked(file)
    }
}
