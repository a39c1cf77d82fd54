//! Atomic output: every file is written to a temporary file in its destination
//! folder, flushed to disk and renamed over the destination, so a reader (or a run
//! that stops half-way) sees either the previous file or the complete new one,
//! never a half-written `calibration.json`.

use std::fs;
use std::io::Write;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

use crate::error::PipelineError;

/// Distinguishes temporary files of concurrent writers within one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to `path` atomically: a temporary file beside it, `fsync`, rename.
///
/// The destination's folder must exist. On failure the temporary file is removed and an
/// existing file at `path` is left unchanged.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), PipelineError> {
    let name = path.file_name().ok_or_else(|| PipelineError::Output {
        path: path.to_path_buf(),
        message: "not a file name".into(),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let (tmp, mut file) = create_temp(&dir, &name.to_string_lossy())?;
    let written = file
        .write_all(bytes)
        .and_then(|()| file.sync_all())
        .map_err(|e| PipelineError::io(&tmp, "write", e));
    drop(file);
    let renamed =
        written.and_then(|()| fs::rename(&tmp, path).map_err(|e| PipelineError::io(path, "replace", e)));
    if let Err(e) = renamed {
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    // Make the rename itself durable; not every file system supports syncing a folder.
    #[cfg(unix)]
    if let Ok(d) = fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Creates a new, uniquely named temporary file in `dir`.
fn create_temp(dir: &Path, name: &str) -> Result<(PathBuf, fs::File), PipelineError> {
    let pid = std::process::id();
    let mut last_err = None;
    for _ in 0..64 {
        let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{name}.{pid}.{n}.tmp"));
        match fs::OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last_err = Some(e),
            Err(e) => return Err(PipelineError::io(&tmp, "create", e)),
        }
    }
    let e = last_err.unwrap_or_else(|| std::io::Error::other("no free temporary name"));
    Err(PipelineError::io(dir, "create a temporary file in", e))
}

/// The writer's process id in a temporary file name made by [`create_temp`]
/// (`.<name>.<pid>.<n>.tmp`), or `None` for any other name.
fn temp_owner(file_name: &str) -> Option<u32> {
    let rest = file_name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let mut parts = rest.rsplitn(3, '.');
    let n = parts.next()?;
    let pid = parts.next()?;
    let name = parts.next()?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if name.is_empty() || !digits(n) || !digits(pid) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` is known to have ended (Linux: no `/proc/<pid>`); elsewhere never
/// known, so temporary files are then kept.
fn process_ended(pid: u32) -> bool {
    if pid == std::process::id() {
        return false;
    }
    cfg!(target_os = "linux")
        && Path::new("/proc/self").exists()
        && !Path::new(&format!("/proc/{pid}")).exists()
}

/// Removes the temporary files (see [`create_temp`]) left directly in `dir` by writers that
/// were killed before they could rename them; files of running processes are kept.
fn remove_stale_temps(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let stale = name.to_str().and_then(temp_owner).is_some_and(process_ended);
        if stale && entry.file_type().is_ok_and(|t| t.is_file()) {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// An output folder whose files are all written atomically.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputDir {
    dir: PathBuf,
}

impl OutputDir {
    /// Prepares `dir` for output, creating it (and its parents) when missing.
    ///
    /// An existing folder that is not empty is refused unless `force`; with `force` its
    /// files are kept and overwritten one by one as they are written (see
    /// [`OutputDir::remove_stale`] to drop results of an earlier run first). Temporary files
    /// left by an earlier writer that was killed (its process has ended) are removed first,
    /// so they neither linger nor make the folder count as non-empty.
    pub fn prepare(dir: &Path, force: bool) -> Result<Self, PipelineError> {
        match fs::metadata(dir) {
            Ok(m) if !m.is_dir() => {
                return Err(PipelineError::Output {
                    path: dir.to_path_buf(),
                    message: "exists and is not a folder".into(),
                })
            }
            Ok(_) => {
                remove_stale_temps(dir);
                let mut entries = fs::read_dir(dir).map_err(|e| PipelineError::io(dir, "list", e))?;
                if !force && entries.next().is_some() {
                    return Err(PipelineError::Output {
                        path: dir.to_path_buf(),
                        message: "output folder exists and is not empty (force to write into it)".into(),
                    });
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                fs::create_dir_all(dir).map_err(|e| PipelineError::io(dir, "create folder", e))?;
            }
            Err(e) => return Err(PipelineError::io(dir, "inspect", e)),
        }
        Ok(Self {
            dir: dir.to_path_buf(),
        })
    }

    /// The output folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The path of output file `name` (relative, may contain sub-folders, no `..`).
    pub fn path(&self, name: &str) -> Result<PathBuf, PipelineError> {
        let rel = Path::new(name);
        let ok = !name.is_empty() && rel.components().all(|c| matches!(c, Component::Normal(_)));
        if ok {
            Ok(self.dir.join(rel))
        } else {
            Err(PipelineError::Output {
                path: self.dir.join(rel),
                message: format!("output name {name:?} must be a relative path without \"..\""),
            })
        }
    }

    /// Writes output file `name` atomically (creating its sub-folders) and returns its path.
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<PathBuf, PipelineError> {
        let path = self.path(name)?;
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).map_err(|e| PipelineError::io(parent, "create folder", e))?;
        }
        write_atomic(&path, bytes)?;
        Ok(path)
    }

    /// Writes `value` as pretty-printed JSON (with a final newline) to output file `name`, atomically.
    pub fn write_json<T: Serialize>(&self, name: &str, value: &T) -> Result<PathBuf, PipelineError> {
        let path = self.path(name)?;
        let mut text = serde_json::to_string_pretty(value).map_err(|e| PipelineError::Output {
            path: path.clone(),
            message: format!("cannot serialise: {e}"),
        })?;
        text.push('\n');
        self.write(name, text.as_bytes())
    }

    /// Removes output files of an earlier run (missing ones are fine), e.g. `calibration.json`
    /// before a forced re-run, so a run that fails cannot leave an old result looking current.
    pub fn remove_stale(&self, names: &[&str]) -> Result<(), PipelineError> {
        for name in names {
            let path = self.path(name)?;
            match fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(PipelineError::io(&path, "remove", e)),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn write_atomic_replaces_whole_file_and_leaves_no_temp() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let p = tmp.path().join("calibration.json");
        write_atomic(&p, b"a much longer first version of the file").expect("write 1");
        write_atomic(&p, b"short").expect("write 2");
        assert_eq!(fs::read(&p).expect("read"), b"short");
        assert_eq!(names(tmp.path()), vec!["calibration.json".to_string()]);
    }

    #[test]
    fn failed_write_keeps_destination_and_removes_temp() {
        let tmp = tempfile::tempdir().expect("tempdir");
        // The destination is a non-empty folder: the rename must fail.
        let p = tmp.path().join("calibration.json");
        fs::create_dir(&p).expect("mkdir");
        fs::write(p.join("keep"), b"x").expect("write");
        let err = write_atomic(&p, b"{}").expect_err("cannot replace a folder");
        assert!(err.to_string().contains("calibration.json"), "{err}");
        assert_eq!(names(tmp.path()), vec!["calibration.json".to_string()]);
        assert!(p.join("keep").exists());
        // A missing destination folder is an error naming the temp file's folder.
        let err = write_atomic(&tmp.path().join("nope/x.json"), b"{}").expect_err("no folder");
        assert!(err.to_string().contains("nope"), "{err}");
    }

    #[test]
    fn stale_temp_files_of_ended_writers_are_removed() {
        assert_eq!(temp_owner(".calibration.json.123.4.tmp"), Some(123));
        assert_eq!(temp_owner(".a.b.csv.9.0.tmp"), Some(9));
        for other in [
            "calibration.json",
            ".x.tmp",
            ".calibration.json.12.tmp",
            "..1.2.tmp",
            ".a.b1.2.tmp",
        ] {
            assert_eq!(temp_owner(other), None, "{other}");
        }
        let tmp = tempfile::tempdir().expect("tempdir");
        let out = tmp.path().join("out");
        fs::create_dir(&out).expect("mkdir");
        // u32::MAX is above any Linux pid_max: that writer has ended.
        let dead = format!(".calibration.json.{}.0.tmp", u32::MAX);
        let alive = format!(".calibration.json.{}.0.tmp", std::process::id());
        fs::write(out.join(&dead), b"{\"form").expect("write");
        fs::write(out.join(&alive), b"{").expect("write");
        let err = OutputDir::prepare(&out, false).expect_err("a live writer's file counts");
        assert!(err.to_string().contains("not empty"), "{err}");
        if cfg!(target_os = "linux") {
            assert_eq!(names(&out), vec![alive.clone()]);
            fs::remove_file(out.join(&alive)).expect("rm");
            OutputDir::prepare(&out, false).expect("only a dead writer's temp file: empty");
        }
    }

    #[test]
    fn output_dir_refuses_non_empty_unless_forced() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let out = tmp.path().join("out");
        let o = OutputDir::prepare(&out, false).expect("new folder");
        let p = o
            .write_json(
                "calibration.json",
                &serde_json::json!({"format": "calibration/1"}),
            )
            .expect("json");
        let back: serde_json::Value = serde_json::from_slice(&fs::read(&p).expect("read")).expect("parse");
        assert_eq!(back["format"], "calibration/1");
        o.write("plots/a.svg", b"<svg/>").expect("sub-folder");
        assert!(out.join("plots/a.svg").exists());
        assert!(o.write("../escape", b"x").is_err());
        assert!(o.write("/abs", b"x").is_err());

        let err = OutputDir::prepare(&out, false).expect_err("non-empty");
        assert!(err.to_string().contains("not empty"), "{err}");
        let o = OutputDir::prepare(&out, true).expect("forced");
        o.remove_stale(&["calibration.json", "never-written.txt"])
            .expect("stale");
        assert!(!out.join("calibration.json").exists());

        let file = tmp.path().join("file");
        fs::write(&file, b"x").expect("write");
        assert!(OutputDir::prepare(&file, true).is_err());
    }
}
