//! Atomic writes of folders and files: the output is assembled in a temporary
//! sibling (same parent, so the final rename stays on one file system) and renamed
//! into place, so a reader never sees a half-written result and a failure leaves
//! nothing behind.
//!
//! Decisions:
//! - An existing destination folder that is empty is replaced silently; a non-empty
//!   one only with `overwrite`, and then only when every entry in it is one the caller
//!   lists as replaceable (a user's other files are never deleted).
//! - Missing parent folders are created, and removed again when the write fails.
//! - Replacing an existing folder takes two renames (old out of the way, new in); a
//!   crash between them leaves the old content in a hidden `.NAME.old-*` sibling.
use std::path::{Path, PathBuf};

/// What can go wrong; every variant names the path.
#[derive(Debug, thiserror::Error)]
pub enum FsError {
    #[error(
        "{}: exists and is not empty; pass --overwrite to replace it",
        path.display()
    )]
    DestinationNotEmpty { path: PathBuf },
    #[error(
        "{}: refusing to overwrite: it holds {entry:?}, which is not an output file",
        path.display()
    )]
    ForeignEntry { path: PathBuf, entry: String },
    #[error("{}: exists and is not a folder", path.display())]
    NotAFolder { path: PathBuf },
    #[error("{}: is a folder, a file was expected", path.display())]
    IsAFolder { path: PathBuf },
    #[error("{}: exists; pass --overwrite to replace it", path.display())]
    FileExists { path: PathBuf },
    #[error("{}: {action}: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        source: std::io::Error,
    },
}

fn io<'a>(path: &'a Path, action: &'static str) -> impl FnOnce(std::io::Error) -> FsError + 'a {
    move |source| FsError::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

/// Parent folder of `path` (the current folder for a bare name).
fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

fn file_name_of(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".to_string())
}

/// Creates the missing ancestors of `dir`, returning those created (deepest last).
fn create_parents(dir: &Path) -> Result<Vec<PathBuf>, FsError> {
    let mut missing = Vec::new();
    let mut cur = Some(dir);
    while let Some(p) = cur {
        if p.as_os_str().is_empty() || p.exists() {
            break;
        }
        missing.push(p.to_path_buf());
        cur = p.parent();
    }
    missing.reverse();
    for p in &missing {
        std::fs::create_dir(p).map_err(io(p, "cannot create folder"))?;
    }
    Ok(missing)
}

fn remove_created(created: &[PathBuf]) {
    for p in created.iter().rev() {
        // Only empty folders we made ourselves; failure to clean up is not an error.
        let _ = std::fs::remove_dir(p);
    }
}

/// Writes a folder atomically: `fill` populates a temporary folder beside `dest`,
/// which is then renamed to `dest`. On any error nothing is left behind and an
/// existing `dest` is untouched.
///
/// `dest` may be missing or an empty folder; a non-empty folder needs `overwrite`,
/// and then may hold only entries named in `replaceable`.
pub fn write_dir_atomically<E, F>(
    dest: &Path,
    overwrite: bool,
    replaceable: &[&str],
    fill: F,
) -> Result<(), E>
where
    E: From<FsError>,
    F: FnOnce(&Path) -> Result<(), E>,
{
    let existing = check_destination(dest, overwrite, replaceable)?;
    let parent = parent_of(dest);
    let created = create_parents(&parent)?;
    let result = (|| {
        let name = file_name_of(dest);
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}.tmp-"))
            .tempdir_in(&parent)
            .map_err(io(&parent, "cannot create a temporary folder"))?;
        fill(tmp.path())?;
        match existing {
            Existing::None => {
                std::fs::rename(tmp.path(), dest)
                    .map_err(io(dest, "cannot move output into place"))?;
            }
            Existing::EmptyDir | Existing::ReplaceableDir => {
                // Move the old folder aside (keeps it intact if the second rename fails).
                let old = tempfile::Builder::new()
                    .prefix(&format!(".{name}.old-"))
                    .tempdir_in(&parent)
                    .map_err(io(&parent, "cannot create a temporary folder"))?;
                let old_path = old.path().join("previous");
                std::fs::rename(dest, &old_path)
                    .map_err(io(dest, "cannot move the old folder aside"))?;
                if let Err(source) = std::fs::rename(tmp.path(), dest) {
                    let _ = std::fs::rename(&old_path, dest);
                    return Err(FsError::Io {
                        path: dest.to_path_buf(),
                        action: "cannot move output into place",
                        source,
                    }
                    .into());
                }
                // `old` (with the previous content) is removed on drop.
                drop(old);
            }
        }
        // The folder was renamed away: keep the guard from deleting the result.
        let _ = tmp.keep();
        Ok(())
    })();
    if result.is_err() {
        remove_created(&created);
    }
    result
}

enum Existing {
    None,
    EmptyDir,
    ReplaceableDir,
}

fn check_destination(
    dest: &Path,
    overwrite: bool,
    replaceable: &[&str],
) -> Result<Existing, FsError> {
    let meta = match std::fs::symlink_metadata(dest) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Existing::None),
        Err(source) => {
            return Err(FsError::Io {
                path: dest.to_path_buf(),
                action: "cannot inspect",
                source,
            })
        }
    };
    if !meta.is_dir() {
        return Err(FsError::NotAFolder {
            path: dest.to_path_buf(),
        });
    }
    let mut entries = Vec::new();
    for entry in std::fs::read_dir(dest).map_err(io(dest, "cannot list"))? {
        let entry = entry.map_err(io(dest, "cannot list"))?;
        entries.push(entry.file_name().to_string_lossy().into_owned());
    }
    if entries.is_empty() {
        return Ok(Existing::EmptyDir);
    }
    if !overwrite {
        return Err(FsError::DestinationNotEmpty {
            path: dest.to_path_buf(),
        });
    }
    entries.sort();
    if let Some(foreign) = entries.iter().find(|e| !replaceable.contains(&e.as_str())) {
        return Err(FsError::ForeignEntry {
            path: dest.to_path_buf(),
            entry: foreign.clone(),
        });
    }
    Ok(Existing::ReplaceableDir)
}

/// Writes a file atomically: `fill` writes into a temporary file beside `dest`, which
/// is then renamed to `dest`. An existing `dest` is refused unless `overwrite`.
pub fn write_file_atomically<E, F>(dest: &Path, overwrite: bool, fill: F) -> Result<(), E>
where
    E: From<FsError>,
    F: FnOnce(&mut std::io::BufWriter<std::fs::File>) -> Result<(), E>,
{
    if let Ok(meta) = std::fs::symlink_metadata(dest) {
        if meta.is_dir() {
            return Err(FsError::IsAFolder {
                path: dest.to_path_buf(),
            }
            .into());
        }
        if !overwrite {
            return Err(FsError::FileExists {
                path: dest.to_path_buf(),
            }
            .into());
        }
    }
    let parent = parent_of(dest);
    let created = create_parents(&parent)?;
    let result = (|| {
        let name = file_name_of(dest);
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}.tmp-"))
            .tempfile_in(&parent)
            .map_err(io(&parent, "cannot create a temporary file"))?;
        let (file, tmp_path) = tmp.into_parts();
        let mut writer = std::io::BufWriter::new(file);
        fill(&mut writer)?;
        let file = writer.into_inner().map_err(|e| FsError::Io {
            path: dest.to_path_buf(),
            action: "cannot write",
            source: e.into_error(),
        })?;
        file.sync_all().map_err(io(dest, "cannot write"))?;
        tmp_path.persist(dest).map_err(|e| FsError::Io {
            path: dest.to_path_buf(),
            action: "cannot move output into place",
            source: e.error,
        })?;
        Ok(())
    })();
    if result.is_err() {
        remove_created(&created);
    }
    result
}

/// Writes `bytes` to `dest` atomically ([`write_file_atomically`]), replacing an
/// existing file.
pub fn write_bytes_atomically(dest: &Path, bytes: &[u8]) -> Result<(), FsError> {
    use std::io::Write;
    write_file_atomically(dest, true, |w: &mut std::io::BufWriter<std::fs::File>| {
        w.write_all(bytes).map_err(io(dest, "cannot write"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_one(dir: &Path) -> Result<(), FsError> {
        std::fs::write(dir.join("a.txt"), b"new").map_err(io(dir, "write"))
    }

    #[test]
    fn writes_new_folder_and_refuses_non_empty_without_overwrite() {
        let root = tempfile::tempdir().unwrap();
        let dest = root.path().join("x/y");
        write_dir_atomically(&dest, false, &[], write_one).unwrap();
        assert_eq!(std::fs::read(dest.join("a.txt")).unwrap(), b"new");
        let err = write_dir_atomically(&dest, false, &["a.txt"], write_one).unwrap_err();
        assert!(matches!(err, FsError::DestinationNotEmpty { .. }));
        write_dir_atomically(&dest, true, &["a.txt"], write_one).unwrap();
        std::fs::write(dest.join("mine"), b"user").unwrap();
        let err = write_dir_atomically(&dest, true, &["a.txt"], write_one).unwrap_err();
        assert!(matches!(err, FsError::ForeignEntry { ref entry, .. } if entry == "mine"));
        assert_eq!(std::fs::read(dest.join("mine")).unwrap(), b"user");
        // Only the destination is left in the parent: no temporary siblings.
        let names: Vec<_> = std::fs::read_dir(root.path().join("x")).unwrap().collect();
        assert_eq!(names.len(), 1);
    }

    #[test]
    fn failure_leaves_nothing_behind() {
        let root = tempfile::tempdir().unwrap();
        let dest = root.path().join("new_parent/out");
        let err = write_dir_atomically(&dest, false, &[], |dir: &Path| {
            write_one(dir)?;
            Err(FsError::NotAFolder {
                path: dir.to_path_buf(),
            })
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read_dir(root.path()).unwrap().count(), 0);
    }
}
