//! Where a scene's files are read from: the scene's directory, or an asset source.

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::limits::FileScope;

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
    /// The scene's folder on the local filesystem as a [`FileScope`]: what is opened from the
    /// filesystem (a video clip, photographs and their cache) is read through it, checked again
    /// once open. Default: the scene's own folder ([`SceneDescription::file_scope`]).
    fn local_scope(&self, scene: &SceneDescription) -> FileScope {
        scene.file_scope()
    }
}

/// The files of a scene on the filesystem, relative to [`SceneDescription::base_dir`] and
/// inside the folders its [`Limits::files`](crate::limits::Limits) allows; only regular files of
/// at most [`Limits::file_bytes`](crate::limits::Limits) are read.
#[derive(Clone, Copy, Debug, Default)]
pub struct SceneDirectory;

impl SceneFiles for SceneDirectory {
    fn read(&mut self, scene: &SceneDescription, file: &Path) -> Result<(Vec<u8>, PathBuf)> {
        // Checked again once open: a link swapped in after the check is not read.
        scene.file_scope().read(file)
    }

    fn local(&self, scene: &SceneDescription, file: &Path) -> PathBuf {
        scene.resolve(file)
    }

    fn local_checked(&self, scene: &SceneDescription, file: &Path) -> Result<PathBuf> {
        scene.resolve_checked(file)
    }
}
