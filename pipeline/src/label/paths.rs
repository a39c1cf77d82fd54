//! Paths asked for by the labelling page, checked against the labelled folder: a request may
//! name only a file inside the folder, never one through `..`, an absolute path or a symbolic
//! link that leads out of it.

use std::path::{Path, PathBuf};

use thiserror::Error;

/// Why a path asked for (relative to the labelled folder, `/`-separated) is refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PathRefusal {
    /// A `..` component: the path would climb out of the folder.
    #[error("{path:?} leaves the labelled folder (\"..\")")]
    ParentDir {
        /// The path as asked for.
        path: String,
    },
    /// An absolute path, a drive letter or a backslash path (`C:\x`, `\\server`).
    #[error("{path:?} is absolute (paths are relative to the labelled folder)")]
    Absolute {
        /// The path as asked for.
        path: String,
    },
    /// An empty path, or one holding a control character or a backslash.
    #[error("{path:?} is not a file name")]
    Malformed {
        /// The path as asked for.
        path: String,
    },
    /// The path exists but resolves outside the folder (a symbolic link out of it).
    #[error("{path:?} resolves outside the labelled folder (a symbolic link out of it)")]
    Outside {
        /// The path as asked for.
        path: String,
    },
    /// No such file in the folder.
    #[error("{path:?}: no such file in the labelled folder")]
    Missing {
        /// The path as asked for.
        path: String,
    },
    /// A file of the folder that is not one of the frames being labelled (`poses.csv`,
    /// `session.toml`, ...): only frames are served.
    #[error("{path:?} is not a frame being labelled")]
    NotAFrame {
        /// The path as asked for.
        path: String,
    },
}

/// `rel` without empty and `.` components (`./S//a.png` -> `S/a.png`), as frames are named.
pub fn normalise(rel: &str) -> String {
    rel.split('/')
        .filter(|p| !p.is_empty() && *p != ".")
        .collect::<Vec<_>>()
        .join("/")
}

/// The file `rel` (relative to `root`, `/`-separated) names, resolved (symbolic links
/// followed), when it lies inside `root`; `root` must be canonical
/// ([`std::fs::canonicalize`]).
///
/// Refused: `..` anywhere, absolute paths (`/x`, `C:x`, `//x`), backslashes and control
/// characters, missing files, and paths that resolve outside `root`.
pub fn resolve_inside(root: &Path, rel: &str) -> Result<PathBuf, PathRefusal> {
    let path = || rel.to_string();
    if rel.is_empty() || rel.chars().any(|c| c.is_control()) {
        return Err(PathRefusal::Malformed { path: path() });
    }
    if rel.starts_with('/') || rel.contains('\\') {
        return Err(PathRefusal::Absolute { path: path() });
    }
    let mut out = root.to_path_buf();
    for (i, part) in rel.split('/').enumerate() {
        match part {
            "" | "." => {}
            ".." => return Err(PathRefusal::ParentDir { path: path() }),
            p if i == 0 && p.len() == 2 && p.ends_with(':') => {
                return Err(PathRefusal::Absolute { path: path() })
            }
            p => out.push(p),
        }
    }
    let real = std::fs::canonicalize(&out).map_err(|_| PathRefusal::Missing { path: path() })?;
    if !real.starts_with(root) {
        return Err(PathRefusal::Outside { path: path() });
    }
    Ok(real)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_out_of_the_folder_are_refused() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = std::fs::canonicalize(tmp.path()).expect("canonical");
        let inner = root.join("in");
        std::fs::create_dir_all(inner.join("S")).expect("mkdir");
        std::fs::write(inner.join("S/a.png"), b"png").expect("write");
        std::fs::write(root.join("secret.txt"), b"secret").expect("write");
        assert_eq!(resolve_inside(&inner, "S/a.png"), Ok(inner.join("S/a.png")));
        assert_eq!(resolve_inside(&inner, "./S//a.png"), Ok(inner.join("S/a.png")));
        let refused = |rel: &str| resolve_inside(&inner, rel).expect_err(rel);
        assert!(matches!(refused("../secret.txt"), PathRefusal::ParentDir { .. }));
        assert!(matches!(
            refused("S/../../secret.txt"),
            PathRefusal::ParentDir { .. }
        ));
        assert!(matches!(refused("/etc/passwd"), PathRefusal::Absolute { .. }));
        assert!(matches!(refused("C:/x"), PathRefusal::Absolute { .. }));
        assert!(matches!(refused("S\\..\\x"), PathRefusal::Absolute { .. }));
        assert!(matches!(refused(""), PathRefusal::Malformed { .. }));
        assert!(matches!(refused("S/a.png\0"), PathRefusal::Malformed { .. }));
        assert!(matches!(refused("S/b.png"), PathRefusal::Missing { .. }));
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(root.join("secret.txt"), inner.join("S/link.png")).expect("symlink");
            std::os::unix::fs::symlink(&root, inner.join("up")).expect("symlink");
            std::os::unix::fs::symlink(inner.join("S/a.png"), inner.join("S/ok.png")).expect("symlink");
            assert!(matches!(refused("S/link.png"), PathRefusal::Outside { .. }));
            assert!(matches!(refused("up/secret.txt"), PathRefusal::Outside { .. }));
            // a link that stays inside the folder is fine
            assert_eq!(resolve_inside(&inner, "S/ok.png"), Ok(inner.join("S/a.png")));
        }
        assert_eq!(
            refused("../secret.txt").to_string(),
            "\"../secret.txt\" leaves the labelled folder (\"..\")"
        );
    }
}
