//! Writing a scene back: edited layer poses, saved without ever truncating the previous file.

use std::io::Write;
use std::path::Path;

use glam::{DVec3, EulerRot};

use crate::error::{IbrError, Result};
use crate::placement::Placement;

use super::*;

impl LayerDescription {
    /// Sets [`LayerDescription::pose`] so that [`LayerDescription::placement`] is `placement`,
    /// keeping the layer's pivot (the pose's translation absorbs it).
    pub fn set_placement(&mut self, placement: &Placement) -> Result<()> {
        placement.validate()?;
        let mut translation = placement.translation;
        if let Some(pivot) = self.pivot {
            // placement() adds c - s R c to the pose's translation; take it off again.
            let c = DVec3::from_array(pivot);
            translation -= c - placement.scale * (placement.rotation * c);
        }
        // rotation_from_degrees is R = Rz Ry Rx.
        let (z, y, x) = placement.rotation.to_euler(EulerRot::ZYX);
        self.pose = LayerPose {
            translation: translation.to_array(),
            rotation_deg: [x, y, z].map(f64::to_degrees),
            scale: placement.scale,
        };
        Ok(())
    }
}

impl SceneDescription {
    /// Writes the scene as RON to `path` through a temporary file in the same folder, flushed to
    /// disk and renamed over `path`: a crash, a full disk or an error midway leaves the previous
    /// file as it was. Comments and formatting of the previous file are not kept.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let text = self.to_ron()?;
        write_file_atomically(path.as_ref(), |w| w.write_all(text.as_bytes()))
    }
}

/// Writes `path` by calling `write` on a new temporary file beside it, then syncing it and
/// renaming it over `path` (atomic on POSIX file systems); on any error the temporary file is
/// removed and `path` is untouched.
pub fn write_file_atomically(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| IbrError::Invalid(format!("{}: not a file name", path.display())))?;
    // A name of its own per process and call, so that two writers never share one.
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{n}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        write(&mut file)?;
        file.flush()?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)?;
        // The rename itself is durable once the folder is synced (not possible everywhere).
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    result.map_err(|e: std::io::Error| {
        let _ = std::fs::remove_file(&tmp);
        IbrError::io(path, e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    /// A writer that fails after `left` bytes, as a full disk or a killed writer would.
    struct FailAfter<'a> {
        inner: &'a mut dyn Write,
        left: usize,
    }

    impl Write for FailAfter<'_> {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.left == 0 {
                return Err(std::io::Error::other("disk full (simulated)"));
            }
            let n = buf.len().min(self.left);
            self.left -= n;
            self.inner.write(&buf[..n])
        }
        fn flush(&mut self) -> std::io::Result<()> {
            self.inner.flush()
        }
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("ibr-save-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_write_failing_midway_leaves_the_old_file_and_no_temporary() {
        let dir = scratch("fail");
        let path = dir.join("scene.ron");
        std::fs::write(&path, "old contents").unwrap();
        let new = vec![b'x'; 10_000];
        let e = write_file_atomically(&path, |w| {
            FailAfter {
                inner: w,
                left: 4096,
            }
            .write_all(&new)
        })
        .unwrap_err();
        assert!(e.to_string().contains("disk full"), "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old contents");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "only the old file remains");
        // The same call without the failure replaces it whole.
        write_file_atomically(&path, |w| w.write_all(&new)).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), new);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_saved_scene_reads_back_with_the_edited_placements() {
        let dir = scratch("round");
        let text = r#"(
    layers: [
        (name: "bg", source: CutOut((image: "bg.png", depth: 3.0, focal: 20.0))),
        (name: "c", source: CutOut((image: "c.png", depth: 2.0)), pivot: (0.0, 0.0, 2.0),
         pose: (translation: (0.1, 0.0, 0.0))),
    ],
    camera_path: (keyframes: [(position: (0.0, 0.0, 0.0), frames: 3), (position: (0.1, 0.0, 0.0))]),
)"#;
        let mut scene = SceneDescription::parse(text, "s.ron", &dir).unwrap();
        let edited = Placement {
            rotation: DMat3::from_rotation_y(0.4) * DMat3::from_rotation_x(-0.2),
            translation: DVec3::new(0.3, -0.1, 0.5),
            scale: 0.7,
        };
        scene.layers[1].set_placement(&edited).unwrap();
        let got = scene.layers[1].placement().unwrap();
        assert!(got.rotation.abs_diff_eq(edited.rotation, 1e-12));
        assert!(got.translation.abs_diff_eq(edited.translation, 1e-12));
        assert!((got.scale - edited.scale).abs() < 1e-15);
        let path = dir.join("saved.ron");
        scene.save(&path).unwrap();
        let back = SceneDescription::load(&path).unwrap();
        assert_eq!(back.layers, scene.layers);
        assert_eq!(back.camera_path, scene.camera_path);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
