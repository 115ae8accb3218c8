//! An asset source that opens only regular files, for the scenes the plugin loads.
//!
//! Bevy's own file reader opens an asset's path before any loader runs, so a scene path that is
//! a FIFO blocks its load forever (the `open` waits for a writer) and a device such as
//! `/dev/zero` is read until memory runs out. [`regular_file_source`] is Bevy's platform-default
//! source (its writer and watcher) with [`RegularFileReader`] as its reader, which reads every
//! asset and `.meta` file as the library reads its own files ([`FileScope`]): a FIFO, device,
//! socket or directory is refused before it is opened for reading, at most
//! [`Limits::file_bytes`] are read, and paths stay inside the source's folder (lexically and
//! through symbolic links, checked again once the file is open) unless [`Limits::files`] allows
//! more. A refused asset fails its load with an error naming the file, so an [`IbrScene`] of it
//! gets its [`SceneSpawned`] event with that error instead of waiting.
//!
//! Asset sources are fixed when Bevy's `AssetPlugin` is built, so it is registered before
//! `DefaultPlugins` (or `AssetPlugin`):
//!
//! ```no_run
//! use bevy::asset::io::AssetSourceId;
//! use bevy::prelude::*;
//! use bevy_layered_ibr::limits::Limits;
//! use bevy_layered_ibr::plugin::*;
//!
//! App::new()
//!     .register_asset_source(
//!         AssetSourceId::Default,
//!         regular_file_source("assets", Limits::default()),
//!     )
//!     .add_plugins((MinimalPlugins, AssetPlugin::default(), bevy::image::ImagePlugin::default()))
//!     .add_plugins(LayeredIbrPlugin::default())
//!     .run();
//! ```
//!
//! [`IbrScene`]: super::IbrScene
//! [`SceneSpawned`]: super::SceneSpawned

use std::path::{Path, PathBuf};
use std::sync::Arc;

use bevy::asset::io::file::FileAssetReader;
use bevy::asset::io::{
    AssetReader, AssetReaderError, AssetSourceBuilder, PathStream, Reader, VecReader,
};

use crate::error::IbrError;
use crate::limits::{FileScope, Limits};

/// An [`AssetReader`] over a folder that reads only regular files, within [`Limits::file_bytes`]
/// and inside the folder (or where [`Limits::files`] allows): see the module's documentation.
/// Directories are listed as Bevy's file reader lists them.
pub struct RegularFileReader {
    files: FileScope,
    directories: FileAssetReader,
}

impl RegularFileReader {
    /// The reader of `path`, found as Bevy's file reader finds it (under `BEVY_ASSET_ROOT`,
    /// `CARGO_MANIFEST_DIR` or the executable's folder), under `limits`.
    pub fn new(path: impl AsRef<Path>, limits: &Limits) -> Self {
        let directories = FileAssetReader::new(path);
        let root = directories.root_path().clone();
        RegularFileReader {
            files: FileScope::new(&root, &root, limits),
            directories,
        }
    }

    /// The folder assets are read from.
    pub fn root(&self) -> &Path {
        &self.files.base
    }

    fn read_bytes(&self, path: &Path) -> Result<VecReader, AssetReaderError> {
        // Read whole (as the scene loader does with what it is given): the file is open only
        // here, after its type and size were checked on the open handle.
        match self.files.read(path) {
            Ok((bytes, _)) => Ok(VecReader::new(bytes)),
            Err(IbrError::Io { path, source }) if source.kind() == std::io::ErrorKind::NotFound => {
                Err(AssetReaderError::NotFound(path))
            }
            Err(e) => Err(AssetReaderError::Io(Arc::new(std::io::Error::other(
                e.to_string(),
            )))),
        }
    }
}

/// Bevy's `foo.bar` -> `foo.bar.meta`.
fn meta_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".meta");
    PathBuf::from(name)
}

impl AssetReader for RegularFileReader {
    async fn read<'a>(&'a self, path: &'a Path) -> Result<impl Reader + 'a, AssetReaderError> {
        self.read_bytes(path)
    }

    async fn read_meta<'a>(&'a self, path: &'a Path) -> Result<impl Reader + 'a, AssetReaderError> {
        self.read_bytes(&meta_path(path))
    }

    async fn read_directory<'a>(
        &'a self,
        path: &'a Path,
    ) -> Result<Box<PathStream>, AssetReaderError> {
        self.directories.read_directory(path).await
    }

    async fn is_directory<'a>(&'a self, path: &'a Path) -> Result<bool, AssetReaderError> {
        self.directories.is_directory(path).await
    }
}

/// Bevy's platform-default asset source for the folder `path` (what `AssetPlugin::file_path`
/// names), with [`RegularFileReader`] under `limits` as its reader; register it as the default
/// source (or a named one) before `AssetPlugin`: see the module's documentation.
pub fn regular_file_source(path: &str, limits: Limits) -> AssetSourceBuilder {
    let folder = path.to_owned();
    AssetSourceBuilder::platform_default(path, None)
        .with_reader(move || Box::new(RegularFileReader::new(&folder, &limits)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meta_paths_are_bevys() {
        assert_eq!(
            meta_path(Path::new("a/s.ibr.ron")),
            Path::new("a/s.ibr.ron.meta")
        );
        assert_eq!(meta_path(Path::new("foo")), Path::new("foo.meta"));
    }
}
