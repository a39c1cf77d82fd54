//! Atomic output: every file is written to a temporary file in its destination
//! folder, flushed to disk and renamed over the destination, so a reader (or a run
//! that stops half-way) sees either the previous file or the complete new one,
//! never a half-written `calibration.json`.

use std::fs;
use std::io::Write;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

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

/// Removes the temporary files of [`write_atomic`] left directly in `dir` by writers that
/// were killed before they could rename them; files of running processes are kept.
pub fn remove_stale_temps(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let stale = name.to_str().and_then(temp_owner).is_some_and(process_ended);
        if stale && entry.file_type().is_ok_and(|t| t.is_file()) {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// `path` made absolute and free of `.` and `..` as far as it exists (symbolic links
/// resolved), with its missing tail appended as written.
fn resolve(path: &Path) -> PathBuf {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().map_or_else(|_| path.to_path_buf(), |d| d.join(path))
    };
    let mut tail = Vec::new();
    let mut head = abs.as_path();
    loop {
        if let Ok(c) = fs::canonicalize(head) {
            let mut out = c;
            for part in tail.iter().rev() {
                match part {
                    Component::ParentDir => {
                        out.pop();
                    }
                    Component::Normal(s) => out.push(s),
                    _ => {}
                }
            }
            return out;
        }
        match (head.parent(), head.components().next_back()) {
            (Some(p), Some(last)) => {
                tail.push(last);
                head = p;
            }
            _ => return abs,
        }
    }
}

/// Refuses an output folder `out` that is, lies inside or holds one of the `inputs` (each a
/// word for what it is, e.g. `"session"`, and its path): its outputs would be written into the
/// input, read back as part of it, or replaced with `--force`.
pub fn check_outside_inputs(out: &Path, inputs: &[(&str, &Path)]) -> Result<(), PipelineError> {
    let o = resolve(out);
    for (what, input) in inputs {
        let i = resolve(input);
        let message = if o == i {
            format!("the output folder is the input {what} itself: choose a folder outside it")
        } else if o.starts_with(&i) {
            format!(
                "the output folder is inside the input {what} {}: choose a folder outside it",
                input.display()
            )
        } else if i.starts_with(&o) {
            format!(
                "the output folder holds the input {what} {}: choose another folder",
                input.display()
            )
        } else {
            continue;
        };
        return Err(PipelineError::Output {
            path: out.to_path_buf(),
            message,
        });
    }
    Ok(())
}

/// An output folder whose files are all written atomically.
///
/// With `force`, a folder holding an earlier run's files is replaced as a whole: the new files
/// are written over the old ones (each atomically, so an interrupted run leaves complete
/// files) and [`OutputDir::finish`] then removes whatever this run did not write. Folders the
/// run created are removed again when it ends (the value is dropped) with them still empty, so
/// a run that fails leaves no empty output folder.
#[derive(Debug)]
pub struct OutputDir {
    dir: PathBuf,
    /// The folders `prepare` created, outermost first.
    created: Vec<PathBuf>,
    /// The folder held entries before this run (`force`): replaced by [`OutputDir::finish`].
    replace: bool,
    /// Every file this run wrote or claimed.
    written: Mutex<Vec<PathBuf>>,
}

impl OutputDir {
    /// Prepares `dir` for output, creating it (and its parents) when missing.
    ///
    /// An existing folder that is not empty is refused unless `force`; with `force` it is
    /// replaced as a whole (see [`OutputDir::finish`]), except a folder that holds a
    /// `session.toml` (a session, not an output) or the current folder, which are refused.
    /// Temporary files left by an earlier writer that was killed (its process has ended) are
    /// removed first, so they neither linger nor make the folder count as non-empty.
    pub fn prepare(dir: &Path, force: bool) -> Result<Self, PipelineError> {
        Self::prepare_with(dir, force, false)
    }

    /// [`OutputDir::prepare`] for an import's session folder: with `force`, a session that an
    /// earlier import wrote (it holds `import.json`) is replaced too; any other session is
    /// still refused.
    pub fn prepare_import(dir: &Path, force: bool) -> Result<Self, PipelineError> {
        Self::prepare_with(dir, force, true)
    }

    fn prepare_with(dir: &Path, force: bool, imported_session: bool) -> Result<Self, PipelineError> {
        let refuse = |message: &str| PipelineError::Output {
            path: dir.to_path_buf(),
            message: message.into(),
        };
        let mut created = Vec::new();
        let mut replace = false;
        match fs::metadata(dir) {
            Ok(m) if !m.is_dir() => return Err(refuse("exists and is not a folder")),
            Ok(_) => {
                remove_stale_temps(dir);
                let mut entries = fs::read_dir(dir).map_err(|e| PipelineError::io(dir, "list", e))?;
                if entries.next().is_some() {
                    if !force {
                        return Err(refuse(
                            "output folder exists and is not empty (--force replaces it)",
                        ));
                    }
                    let earlier_import = imported_session && dir.join("import.json").is_file();
                    if dir.join("session.toml").exists() && !earlier_import {
                        return Err(refuse(
                            "holds a session.toml: a session, not an output folder (--force would replace it)",
                        ));
                    }
                    let cwd = std::env::current_dir().map(|c| resolve(&c));
                    if cwd.is_ok_and(|c| c.starts_with(resolve(dir))) {
                        return Err(refuse(
                            "holds the current folder (--force would replace it): choose another folder",
                        ));
                    }
                    replace = true;
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let mut missing = Vec::new();
                let mut p = Some(dir);
                while let Some(d) = p.filter(|d| !d.as_os_str().is_empty() && !d.exists()) {
                    missing.push(d.to_path_buf());
                    p = d.parent();
                }
                fs::create_dir_all(dir).map_err(|e| PipelineError::io(dir, "create folder", e))?;
                missing.reverse();
                created = missing;
            }
            Err(e) => return Err(PipelineError::io(dir, "inspect", e)),
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            created,
            replace,
            written: Mutex::new(Vec::new()),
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

    /// The path of output file `name` for a writer of its own (e.g. an image encoder), its
    /// folder created; the file counts as written by this run (see [`OutputDir::finish`]).
    pub fn claim(&self, name: &str) -> Result<PathBuf, PipelineError> {
        let path = self.path(name)?;
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).map_err(|e| PipelineError::io(parent, "create folder", e))?;
        }
        self.written
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(path.clone());
        Ok(path)
    }

    /// Writes output file `name` atomically (creating its sub-folders) and returns its path.
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<PathBuf, PipelineError> {
        let path = self.claim(name)?;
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

    /// Completes the output: a folder prepared with `force` over an earlier run's files loses
    /// every entry this run did not write (files, and folders without a file of this run;
    /// temporary files of writers still running are kept). Returns the entries removed.
    pub fn finish(&self) -> Result<Vec<PathBuf>, PipelineError> {
        if !self.replace {
            return Ok(Vec::new());
        }
        let written = self.written.lock().unwrap_or_else(|e| e.into_inner()).clone();
        let mut removed = Vec::new();
        prune(&self.dir, &written, &mut removed)?;
        Ok(removed)
    }
}

/// Removes the entries of `dir` that are not in `keep` and hold nothing of it (see
/// [`OutputDir::finish`]).
fn prune(dir: &Path, keep: &[PathBuf], removed: &mut Vec<PathBuf>) -> Result<(), PipelineError> {
    let entries = fs::read_dir(dir).map_err(|e| PipelineError::io(dir, "list", e))?;
    for entry in entries.flatten() {
        let path = entry.path();
        let live_temp = entry
            .file_name()
            .to_str()
            .and_then(temp_owner)
            .is_some_and(|pid| !process_ended(pid) && pid != std::process::id());
        if live_temp || keep.contains(&path) {
            continue;
        }
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        if is_dir && keep.iter().any(|k| k.starts_with(&path)) {
            prune(&path, keep, removed)?;
            continue;
        }
        let gone = if is_dir {
            fs::remove_dir_all(&path)
        } else {
            fs::remove_file(&path)
        };
        gone.map_err(|e| PipelineError::io(&path, "remove", e))?;
        removed.push(path);
    }
    Ok(())
}

impl Drop for OutputDir {
    /// Removes the folders `prepare` created that are still empty (a run that failed).
    fn drop(&mut self) {
        for d in self.created.iter().rev() {
            if fs::remove_dir(d).is_err() {
                break;
            }
        }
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

    /// With `force`, a folder of an earlier run is replaced as a whole: the files this run
    /// writes replace theirs, `finish` removes the rest (a folder too); without writes of its
    /// own a sub-folder goes whole, one holding a file of this run keeps only that file.
    #[test]
    fn forced_output_replaces_the_whole_folder() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let out = tmp.path().join("out");
        fs::create_dir_all(out.join("overlays/a")).expect("mkdir");
        for f in [
            "frames.csv",
            "worst_S_00_old.png",
            "overlays/a/1.png",
            "overlays/b.png",
        ] {
            fs::write(out.join(f), b"old").expect("write");
        }
        let o = OutputDir::prepare(&out, true).expect("forced");
        o.write("frames.csv", b"new").expect("write");
        o.write("overlays/c.png", b"new").expect("write");
        let mut removed = o.finish().expect("finish");
        removed.sort();
        assert_eq!(
            removed,
            [
                out.join("overlays/a"),
                out.join("overlays/b.png"),
                out.join("worst_S_00_old.png")
            ]
        );
        assert_eq!(names(&out), ["frames.csv", "overlays"]);
        assert_eq!(names(&out.join("overlays")), ["c.png"]);
        assert_eq!(fs::read(out.join("frames.csv")).expect("read"), b"new");
        // a new or empty folder has nothing to replace
        let fresh = OutputDir::prepare(&tmp.path().join("fresh"), true).expect("new");
        assert!(fresh.finish().expect("finish").is_empty());
    }

    /// A session is never replaced, nor written into without `force`.
    #[test]
    fn a_session_is_not_an_output_folder() {
        let tmp = tempfile::tempdir().expect("tempdir");
        fs::write(tmp.path().join("session.toml"), b"format = \"session/1\"\n").expect("write");
        let err = OutputDir::prepare(tmp.path(), true).expect_err("a session");
        // nor by an import, unless an import wrote it
        let again = OutputDir::prepare_import(tmp.path(), true).expect_err("a session");
        assert_eq!(again.to_string(), err.to_string());
        assert_eq!(
            err.to_string(),
            format!(
                "{}: holds a session.toml: a session, not an output folder (--force would replace it)",
                tmp.path().display()
            )
        );
        fs::write(tmp.path().join("import.json"), b"{}").expect("write");
        assert!(OutputDir::prepare(tmp.path(), true).is_err());
        OutputDir::prepare_import(tmp.path(), true).expect("an earlier import's output");
    }

    /// Folders a run created are removed again when they stay empty (a failed run); a folder
    /// that holds an output, or that existed before, stays.
    #[test]
    fn a_failed_run_leaves_no_empty_folder() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let deep = tmp.path().join("a/b/out");
        drop(OutputDir::prepare(&deep, false).expect("new"));
        assert!(!tmp.path().join("a").exists(), "created folders left behind");
        let o = OutputDir::prepare(&deep, false).expect("new");
        o.write("report.html", b"<html>").expect("write");
        drop(o);
        assert!(deep.join("report.html").is_file());
        fs::create_dir_all(tmp.path().join("kept")).expect("mkdir");
        drop(OutputDir::prepare(&tmp.path().join("kept"), false).expect("empty"));
        assert!(tmp.path().join("kept").is_dir(), "a folder of the user's removed");
    }

    /// An output folder that is, lies in or holds an input is refused, by each relation's
    /// message; paths are compared resolved (`.`/`..`, relative or absolute).
    #[test]
    fn output_inside_or_around_an_input_is_refused() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let s = tmp.path().join("s1");
        fs::create_dir_all(&s).expect("mkdir");
        let check = |out: &Path| check_outside_inputs(out, &[("session", &s)]).map_err(|e| e.to_string());
        assert_eq!(
            check(&tmp.path().join("s1/../s1")),
            Err(format!(
                "{}: the output folder is the input session itself: choose a folder outside it",
                tmp.path().join("s1/../s1").display()
            ))
        );
        let inner = s.join("out/new");
        assert_eq!(
            check(&inner),
            Err(format!(
                "{}: the output folder is inside the input session {}: choose a folder outside it",
                inner.display(),
                s.display()
            ))
        );
        assert_eq!(
            check(tmp.path()),
            Err(format!(
                "{}: the output folder holds the input session {}: choose another folder",
                tmp.path().display(),
                s.display()
            ))
        );
        assert_eq!(check(&tmp.path().join("s1-out")), Ok(()));
    }
}
