//! Resource limits and file access, checked before anything large is allocated or read.
//!
//! Every reader of the crate (images, depth maps, PFMs, scenes, glTF models, video clips) works
//! under a [`Limits`]; the functions that take none use [`Limits::default`]. A value over a limit
//! is an [`IbrError::Limit`] that names the file, what was too large, its size and the setting to
//! raise. The defaults are generous for real data (an 8192x8192 photograph, a 16-million-vertex
//! model) and keep a hostile file from taking more than a few gigabytes; an application that
//! needs more raises them.
//!
//! Files are read only when they are regular files ([`read_regular_file`]): a FIFO, a device or
//! a directory is refused before it is opened for reading, and no file is read past
//! [`Limits::file_bytes`]. Relative paths of a scene, a clip or a glTF resolve inside the folder
//! of the file that names them ([`FileAccess::resolve`]), and every file one of them names is
//! read through a [`FileScope`], which checks the file again once it is open.

use std::io::Read;
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{IbrError, Result};

/// Estimated bytes a layer keeps per pixel of its inputs once built (colour, depth, coverage, the
/// per-reference drawings and the unexposed lists): what the memory limits are counted in.
pub const LAYER_BYTES_PER_PIXEL: u64 = 24;

/// Size limits; every field can be raised (or lowered) by the application.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Bytes read from one file (default 512 MiB).
    pub file_bytes: u64,
    /// Pixels of one decoded image, PNG, JPEG or PFM, checked from its header (default
    /// 64 Mi = 8192 x 8192).
    pub image_pixels: u64,
    /// Bytes one image takes while it is decoded: the decoder's buffer at its bit depth after
    /// palette and low-bit expansion, plus the 8-bit RGBA or float copy kept (default 1 GiB).
    pub image_bytes: u64,
    /// Pixels of all the images one layer reads (default 128 Mi).
    pub layer_pixels: u64,
    /// Estimated memory of one layer, [`LAYER_BYTES_PER_PIXEL`] per pixel read (default 3 GiB).
    pub layer_bytes: u64,
    /// Pixels of all the images a scene's layers read together (default 256 Mi).
    pub scene_pixels: u64,
    /// Estimated memory of all the layers of a scene (default 6 GiB).
    pub scene_bytes: u64,
    /// Layers in one scene (default 1024).
    pub scene_layers: u64,
    /// Reference views of one layer, view 1 included (default 64): every pair of them is
    /// compared for coincident cameras, and each is a whole image with its depth.
    pub layer_views: u64,
    /// Pixels of one rendered view (default 7680 x 4320, 8K UHD).
    pub output_pixels: u64,
    /// Frames of a camera path (default 10 million).
    pub path_frames: u64,
    /// Vertices of a glTF model once its meshes are instanced by their nodes (default 16 Mi).
    pub gltf_vertices: u64,
    /// Indices of one glTF primitive (default 64 Mi).
    pub gltf_indices: u64,
    /// Elements of one glTF accessor, sparse ones included (default 64 Mi).
    pub gltf_accessor_elements: u64,
    /// Texels of one model texture (default 16 Mi = 4096 x 4096).
    pub texture_pixels: u64,
    /// Frames of one video clip (default 100 000).
    pub clip_frames: u64,
    /// Where files may be read from.
    pub files: FileAccess,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            file_bytes: 512 << 20,
            image_pixels: 64 << 20,
            image_bytes: 1 << 30,
            layer_pixels: 128 << 20,
            layer_bytes: 3 << 30,
            scene_pixels: 256 << 20,
            scene_bytes: 6 << 30,
            scene_layers: 1024,
            layer_views: 64,
            output_pixels: 7680 * 4320,
            path_frames: 10_000_000,
            gltf_vertices: 16 << 20,
            gltf_indices: 64 << 20,
            gltf_accessor_elements: 64 << 20,
            texture_pixels: 16 << 20,
            clip_frames: 100_000,
            files: FileAccess::default(),
        }
    }
}

impl Limits {
    /// Fails with [`IbrError::Limit`] when `value` is over `limit`.
    pub fn check(
        file: &Path,
        what: impl Into<String>,
        setting: &'static str,
        value: u64,
        limit: u64,
    ) -> Result<()> {
        if value > limit {
            return Err(IbrError::Limit {
                file: file.to_path_buf(),
                what: what.into(),
                setting,
                value,
                limit,
            });
        }
        Ok(())
    }

    /// Checks the size of a rendered view against [`Limits::output_pixels`]; `what` names it.
    pub fn check_output(&self, what: &Path, width: u32, height: u32) -> Result<()> {
        Self::check(
            what,
            format!("the output size {width}x{height}"),
            "output_pixels",
            width as u64 * height as u64,
            self.output_pixels,
        )
    }
}

/// Which folders a scene's or a model's files may come from.
///
/// A relative path resolves against the folder of the file that names it and must stay inside
/// it once `.` and `..` are applied, and again once the file system resolves its symbolic links
/// (both the folder and the file are canonicalized): a link inside the folder that points out of
/// it is refused like a `..` escape. Paths may also point inside one of [`FileAccess::roots`];
/// an absolute path elsewhere, or any path at all, needs [`FileAccess::absolute`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FileAccess {
    /// Extra folders files may be read from (besides the naming file's own folder).
    pub roots: Vec<PathBuf>,
    /// Whether any absolute path is accepted (default no).
    pub absolute: bool,
}

impl FileAccess {
    /// Every file anywhere: absolute paths and `..` escapes allowed.
    pub fn unrestricted() -> Self {
        FileAccess {
            roots: vec![],
            absolute: true,
        }
    }

    /// Where `file`, as written in `naming` (a scene or a model in folder `base`), is, with `.`
    /// and `..` applied ([`normalize`]); fails with [`IbrError::BadFile`] naming `naming` when it
    /// leaves the allowed folders, lexically or through a symbolic link. A file that does not
    /// exist is only checked lexically (its reader then reports it missing, by its path).
    pub fn resolve(&self, naming: &Path, base: &Path, file: &Path) -> Result<PathBuf> {
        let joined = if file.is_absolute() {
            file.to_path_buf()
        } else {
            base.join(file)
        };
        if self.absolute {
            return Ok(joined);
        }
        // Lexically, against absolute forms (no file system access, so a missing file is
        // still reported as missing by the reader, with its path).
        let absolute = |p: &Path| normalize(&std::path::absolute(p).unwrap_or_else(|_| p.into()));
        let target = absolute(&joined);
        let inside_base = !file.is_absolute()
            && !normalize(file)
                .components()
                .any(|c| matches!(c, Component::ParentDir));
        let allowed = inside_base || self.roots.iter().any(|r| target.starts_with(absolute(r)));
        if allowed {
            // The path that was checked is the one opened (`a/..` is not resolved through the
            // file system, where `a` may be a link or missing).
            let checked = normalize(&joined);
            self.check_links(naming, base, file, &checked)?;
            Ok(checked)
        } else {
            let reason = if file.is_absolute() {
                format!(
                    "the absolute path {} is not allowed (add its folder to FileAccess::roots, or set FileAccess::absolute)",
                    file.display()
                )
            } else {
                format!(
                    "the path {} leaves the folder {} (add the folder it points to to FileAccess::roots)",
                    file.display(),
                    if base.as_os_str().is_empty() {
                        Path::new(".").display()
                    } else {
                        base.display()
                    }
                )
            };
            Err(IbrError::bad_file(naming, reason))
        }
    }
}

impl FileAccess {
    /// Fails when `checked` (inside the allowed folders lexically) exists and its canonical
    /// form, every symbolic link resolved, is in none of them: the base folder (for a relative
    /// `file`) or a root, both canonicalized too (a folder reached through a link is compared by
    /// where it really is).
    fn check_links(&self, naming: &Path, base: &Path, file: &Path, checked: &Path) -> Result<()> {
        let Ok(real) = std::fs::canonicalize(checked) else {
            // Missing (or unreadable): nothing is read through it; the reader says why.
            return Ok(());
        };
        self.check_real(naming, base, file, &real)
    }

    /// Fails when `real` (a path with every link resolved) is in none of the allowed folders.
    fn check_real(&self, naming: &Path, base: &Path, file: &Path, real: &Path) -> Result<()> {
        let folder = if base.as_os_str().is_empty() {
            Path::new(".")
        } else {
            base
        };
        let inside = |dir: &Path| std::fs::canonicalize(dir).is_ok_and(|d| real.starts_with(d));
        if (!file.is_absolute() && inside(folder)) || self.roots.iter().any(|r| inside(r)) {
            return Ok(());
        }
        Err(IbrError::bad_file(
            naming,
            format!(
                "the path {} leads through a symbolic link to {}, outside the folder {} (add the \
                 folder it points to to FileAccess::roots, or set FileAccess::absolute)",
                file.display(),
                real.display(),
                folder.display()
            ),
        ))
    }
}

impl FileAccess {
    /// Fails, as [`FileAccess::resolve`] does for a link, when the file `opened` (opened by the
    /// path `resolve` gave for `file`) is not inside the allowed folders: the check of the
    /// path and the open are two steps, and a symbolic link swapped in between would be
    /// followed by the open. On Linux the opened file's own path (`/proc/self/fd`) is checked,
    /// so what is read is what was allowed; on other Unix systems, or where `/proc` cannot be
    /// read, the path is resolved again and must lead inside to the very file that was opened
    /// (same device and inode); elsewhere only the path was checked.
    pub fn confine_opened(
        &self,
        naming: &Path,
        base: &Path,
        file: &Path,
        opened: &std::fs::File,
    ) -> Result<()> {
        if self.absolute {
            return Ok(());
        }
        #[cfg(target_os = "linux")]
        {
            use std::os::fd::AsRawFd;
            let link = PathBuf::from(format!("/proc/self/fd/{}", opened.as_raw_fd()));
            if let Ok(real) = std::fs::read_link(&link) {
                return self.check_real(naming, base, file, &real);
            }
        }
        #[cfg(unix)]
        {
            self.confine_by_inode(naming, base, file, opened)
        }
        #[cfg(not(unix))]
        {
            let _ = (naming, base, file, opened);
            Ok(())
        }
    }

    /// The check of [`FileAccess::confine_opened`] without `/proc`: the path, resolved now,
    /// must be inside the allowed folders and name the file that was opened.
    #[cfg(unix)]
    fn confine_by_inode(
        &self,
        naming: &Path,
        base: &Path,
        file: &Path,
        opened: &std::fs::File,
    ) -> Result<()> {
        use std::os::unix::fs::MetadataExt;
        let path = if file.is_absolute() {
            file.to_path_buf()
        } else {
            base.join(file)
        };
        let changed = || {
            IbrError::bad_file(
                naming,
                format!(
                    "{} changed between its check and its open (a link swapped in?)",
                    file.display()
                ),
            )
        };
        let real = std::fs::canonicalize(&path).map_err(|_| changed())?;
        self.check_real(naming, base, file, &real)?;
        let (now, held) = (
            std::fs::metadata(&real).map_err(|_| changed())?,
            opened.metadata().map_err(|_| changed())?,
        );
        if (now.dev(), now.ino()) != (held.dev(), held.ino()) {
            return Err(changed());
        }
        Ok(())
    }
}

/// The files one file names (a scene's layer files, a clip's frames, a model's buffers and
/// images, photographs and their registration cache), read in the naming file's folder.
///
/// Every such read goes through [`FileScope::open`]: the path is checked first
/// ([`FileAccess::resolve`]: lexically and through symbolic links), the file is opened only
/// when it is a regular file within the byte cap ([`open_regular_file`]: non-blocking, so a
/// FIFO cannot block), and the file that was opened is checked again
/// ([`FileAccess::confine_opened`]), so a symbolic link swapped in between the check and the
/// open is refused instead of read.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FileScope {
    /// The file that names the others (a scene, a clip, a model): errors about where a file
    /// may come from name it.
    pub naming: PathBuf,
    /// The folder relative paths resolve in (the naming file's, as it is on the filesystem).
    pub base: PathBuf,
    /// Where files may come from.
    pub access: FileAccess,
    /// Bytes read from one file ([`Limits::file_bytes`]).
    pub max_bytes: u64,
}

impl FileScope {
    /// The files `naming` names relative to `base`, under `limits`' file access and byte cap.
    pub fn new(naming: impl Into<PathBuf>, base: impl Into<PathBuf>, limits: &Limits) -> Self {
        FileScope {
            naming: naming.into(),
            base: base.into(),
            access: limits.files.clone(),
            max_bytes: limits.file_bytes,
        }
    }

    /// Where `file` (as the naming file writes it) is, refused when it leaves the allowed
    /// folders ([`FileAccess::resolve`]).
    pub fn resolve(&self, file: &Path) -> Result<PathBuf> {
        self.access.resolve(&self.naming, &self.base, file)
    }

    /// Opens `file` (as the naming file writes it) for reading, with the path it was opened by:
    /// checked, opened only as a regular file within the cap, then checked again as opened
    /// (see [`FileScope`]).
    pub fn open(&self, file: &Path) -> Result<(std::fs::File, PathBuf)> {
        let path = self.resolve(file)?;
        let opened = open_regular_file(&path, self.max_bytes)?;
        self.access
            .confine_opened(&self.naming, &self.base, file, &opened)?;
        Ok((opened, path))
    }

    /// The bytes of `file` ([`FileScope::open`], read to at most the cap), with the path it
    /// was read from.
    pub fn read(&self, file: &Path) -> Result<(Vec<u8>, PathBuf)> {
        let (opened, path) = self.open(file)?;
        let bytes = read_opened_file(opened, &path, self.max_bytes)?;
        Ok((bytes, path))
    }

    /// [`FileScope::read`] as UTF-8 text.
    pub fn read_text(&self, file: &Path) -> Result<(String, PathBuf)> {
        let (bytes, path) = self.read(file)?;
        let text = String::from_utf8(bytes)
            .map_err(|e| IbrError::bad_file(&path, format!("not UTF-8 text: {e}")))?;
        Ok((text, path))
    }

    /// [`FileScope::read`] of a path this scope already resolved (`base` joined with the
    /// file): the part under `base` is what is checked, so the file is confined exactly as
    /// when it was named.
    pub fn read_resolved(&self, path: &Path) -> Result<Vec<u8>> {
        Ok(self.read(self.named(path))?.0)
    }

    /// [`FileScope::open`] of a path this scope already resolved (see
    /// [`FileScope::read_resolved`]).
    pub fn open_resolved(&self, path: &Path) -> Result<std::fs::File> {
        Ok(self.open(self.named(path))?.0)
    }

    /// `path` as the naming file would write it: relative to `base` when it is under it.
    fn named<'p>(&self, path: &'p Path) -> &'p Path {
        if self.base.as_os_str().is_empty() {
            return path;
        }
        path.strip_prefix(&self.base)
            .or_else(|_| path.strip_prefix(normalize(&self.base)))
            .unwrap_or(path)
    }
}

/// `path` with `.` removed and each `..` taking away the component before it (lexically: no
/// file system access). A `..` that would go above the start is kept, so the result never
/// appears to be inside a folder it is not in.
pub fn normalize(path: &Path) -> PathBuf {
    let mut out: Vec<Component<'_>> = Vec::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => match out.last() {
                Some(Component::Normal(_)) => {
                    out.pop();
                }
                Some(Component::RootDir | Component::Prefix(_)) => {}
                _ => out.push(c),
            },
            c => out.push(c),
        }
    }
    out.iter().collect()
}

/// Reads a whole file, refusing anything that is not a regular file (a FIFO, a device, a
/// directory, a socket) and any file longer than `max_bytes`.
///
/// The type is checked before the file is opened for reading (a FIFO's `open` would block until
/// a writer appears); the file is then opened non-blocking on Unix and checked again through the
/// open handle, so a FIFO put in its place in between cannot block either. At most
/// `max_bytes + 1` bytes are read, so a file that grows while it is read cannot exhaust memory.
pub fn read_regular_file(path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    read_opened_file(open_regular_file(path, max_bytes)?, path, max_bytes)
}

/// Reads a file [`open_regular_file`] opened from `path`, at most `max_bytes` (see
/// [`read_regular_file`]).
pub fn read_opened_file(file: std::fs::File, path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    let len = file.metadata().map_err(|e| IbrError::io(path, e))?.len();
    let mut bytes = Vec::with_capacity(len.min(max_bytes) as usize);
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| IbrError::io(path, e))?;
    Limits::check(
        path,
        "the file",
        "file_bytes",
        bytes.len() as u64,
        max_bytes,
    )?;
    Ok(bytes)
}

/// Opens a file for reading when it is a regular file of at most `max_bytes` (its length when
/// opened: [`read_regular_file`] also caps what it reads), checked before opening and again
/// through the open handle; on Unix it is opened non-blocking, so nothing put in its place in
/// between can block.
pub fn open_regular_file(path: &Path, max_bytes: u64) -> Result<std::fs::File> {
    check_regular_path(path, max_bytes)?;
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    let file = options.open(path).map_err(|e| IbrError::io(path, e))?;
    let meta = file.metadata().map_err(|e| IbrError::io(path, e))?;
    check_regular(path, &meta)?;
    Limits::check(path, "the file", "file_bytes", meta.len(), max_bytes)?;
    Ok(file)
}

/// Fails unless `path` (symbolic links followed) is a regular file of at most `max_bytes`,
/// without opening it: [`IbrError::Io`] when it cannot be found, [`IbrError::BadFile`] for a
/// FIFO, device, socket or directory, [`IbrError::Limit`] when it is too long. For readers that
/// open files themselves (an asset source).
pub fn check_regular_path(path: &Path, max_bytes: u64) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|e| IbrError::io(path, e))?;
    check_regular(path, &meta)?;
    Limits::check(path, "the file", "file_bytes", meta.len(), max_bytes)
}

/// [`read_regular_file`] as UTF-8 text.
pub fn read_regular_text(path: &Path, max_bytes: u64) -> Result<String> {
    String::from_utf8(read_regular_file(path, max_bytes)?)
        .map_err(|e| IbrError::bad_file(path, format!("not UTF-8 text: {e}")))
}

fn check_regular(path: &Path, meta: &std::fs::Metadata) -> Result<()> {
    let ft = meta.file_type();
    if ft.is_file() {
        return Ok(());
    }
    let kind = if ft.is_dir() {
        "a directory"
    } else {
        special_kind(&ft)
    };
    Err(IbrError::bad_file(
        path,
        format!("{kind}, not a regular file: refused"),
    ))
}

#[cfg(unix)]
fn special_kind(ft: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if ft.is_fifo() {
        "a FIFO (named pipe)"
    } else if ft.is_char_device() {
        "a character device"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "a special file"
    }
}

#[cfg(not(unix))]
fn special_kind(_ft: &std::fs::FileType) -> &'static str {
    "a special file"
}

#[cfg(test)]
mod tests {
    #[cfg(unix)]
    #[test]
    fn without_proc_the_opened_file_must_be_the_one_the_path_names_now() {
        let dir = std::env::temp_dir().join(format!("ibr-limits-inode-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let inside = dir.join("scene");
        std::fs::create_dir_all(&inside).unwrap();
        std::fs::write(inside.join("a.png"), b"inside").unwrap();
        std::fs::write(inside.join("b.png"), b"other").unwrap();
        std::fs::write(dir.join("outside.png"), b"outside").unwrap();
        let access = FileAccess::default();
        let naming = inside.join("s.ron");
        let file = Path::new("a.png");
        let ok = std::fs::File::open(inside.join("a.png")).unwrap();
        assert!(access.confine_by_inode(&naming, &inside, file, &ok).is_ok());
        // A handle to another file (outside, or inside but not the one named) is refused.
        for other in [dir.join("outside.png"), inside.join("b.png")] {
            let swapped = std::fs::File::open(&other).unwrap();
            let e = access
                .confine_by_inode(&naming, &inside, file, &swapped)
                .unwrap_err()
                .to_string();
            assert!(e.contains("changed between its check and its open"), "{e}");
            assert!(e.contains("s.ron"), "{e}");
        }
        // A name that now leads outside through a link is refused by the folder check.
        std::os::unix::fs::symlink(dir.join("outside.png"), inside.join("c.png")).unwrap();
        let through = std::fs::File::open(inside.join("c.png")).unwrap();
        let e = access
            .confine_by_inode(&naming, &inside, Path::new("c.png"), &through)
            .unwrap_err()
            .to_string();
        assert!(e.contains("outside the folder"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    use super::*;

    #[test]
    fn normalize_applies_dots_lexically() {
        assert_eq!(normalize(Path::new("a/./b/../c")), PathBuf::from("a/c"));
        assert_eq!(normalize(Path::new("a/../../x")), PathBuf::from("../x"));
        assert_eq!(normalize(Path::new("/a/../../x")), PathBuf::from("/x"));
    }

    #[test]
    fn resolve_keeps_paths_inside_the_folder() {
        let access = FileAccess::default();
        let scene = Path::new("s/scene.ron");
        let base = Path::new("s");
        assert_eq!(
            access
                .resolve(scene, base, Path::new("a/../b.png"))
                .unwrap(),
            PathBuf::from("s/b.png")
        );
        for bad in ["../b.png", "a/../../b.png", "/etc/passwd"] {
            let e = access.resolve(scene, base, Path::new(bad)).unwrap_err();
            assert!(
                matches!(&e, IbrError::BadFile { path, .. } if path == scene),
                "{bad}: {e}"
            );
        }
        let with_root = FileAccess {
            roots: vec![PathBuf::from("shared")],
            absolute: false,
        };
        assert!(
            with_root
                .resolve(scene, base, Path::new("../shared/x.png"))
                .is_ok()
        );
        assert!(
            with_root
                .resolve(scene, base, Path::new("../other/x.png"))
                .is_err()
        );
        assert!(
            FileAccess::unrestricted()
                .resolve(scene, base, Path::new("/etc/passwd"))
                .is_ok()
        );
    }

    #[test]
    fn reads_are_capped_and_only_regular_files() {
        let dir = std::env::temp_dir().join(format!("ibr-limits-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("ten.bin");
        std::fs::write(&f, [7u8; 10]).unwrap();
        assert_eq!(read_regular_file(&f, 10).unwrap(), vec![7u8; 10]);
        let e = read_regular_file(&f, 9).unwrap_err();
        assert!(
            matches!(
                e,
                IbrError::Limit {
                    value: 10,
                    limit: 9,
                    setting: "file_bytes",
                    ..
                }
            ),
            "{e}"
        );
        let e = read_regular_file(&dir, 100).unwrap_err();
        assert!(e.to_string().contains("a directory"), "{e}");
        #[cfg(unix)]
        {
            let e = read_regular_file(Path::new("/dev/zero"), 100).unwrap_err();
            assert!(e.to_string().contains("character device"), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn limit_errors_name_file_value_and_setting() {
        let e = Limits::default()
            .check_output(Path::new("--size"), 16384, 16384)
            .unwrap_err();
        let text = e.to_string();
        assert!(text.contains("16384x16384"), "{text}");
        assert!(text.contains("output_pixels"), "{text}");
        assert!(
            Limits::default()
                .check_output(Path::new("x"), 1920, 1080)
                .is_ok()
        );
    }
}
