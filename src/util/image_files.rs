//! The image files of a folder tree, walked with `walkdir`.
//!
//! Decided: symlinked folders are followed (a scene folder may link its images in from
//! elsewhere), and a symlink that leads back to one of its own ancestors is an error
//! naming the folder, not an endless walk. Names are relative to the root, joined with
//! `/`, and sorted, so the image ids a database gets do not depend on the order the file
//! system lists entries in. A file is an image by its extension, case-insensitively
//! ([`IMAGE_EXTENSIONS`]); a dangling symlink with an image extension is listed too (the
//! decoder reports it), as any other entry that is not a folder.
use std::path::{Path, PathBuf};

/// File extensions read as images (lower case).
pub const IMAGE_EXTENSIONS: &[&str] = &[
    "jpg", "jpeg", "png", "tif", "tiff", "bmp", "webp", "pgm", "ppm", "pnm", "tga",
];

/// Why a folder tree could not be listed.
#[derive(Debug, thiserror::Error)]
pub enum ImageFilesError {
    #[error("reading folder {}", path.display())]
    ReadFolder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "folder {} is a symlink loop: it leads back to {}",
        folder.display(),
        ancestor.display()
    )]
    SymlinkLoop { folder: PathBuf, ancestor: PathBuf },
}

/// Whether `path` names an image file by its extension.
fn is_image_file(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
        .unwrap_or(false)
}

/// Image files under `root`, relative names with `/`, sorted.
pub fn find_images(root: &Path) -> Result<Vec<String>, ImageFilesError> {
    if !root.is_dir() {
        // The error the caller sees: missing, not a folder, or not readable.
        std::fs::read_dir(root).map_err(|source| ImageFilesError::ReadFolder {
            path: root.to_path_buf(),
            source,
        })?;
    }
    let mut out = Vec::new();
    for entry in walkdir::WalkDir::new(root).follow_links(true).min_depth(1) {
        let path = match entry {
            Ok(entry) if entry.file_type().is_dir() => continue,
            Ok(entry) => entry.into_path(),
            Err(err) => match dangling_link(&err) {
                Some(path) => path,
                None => return Err(walk_error(root, err)),
            },
        };
        if !is_image_file(&path) {
            continue;
        }
        if let Ok(rel) = path.strip_prefix(root) {
            let name: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            out.push(name.join("/"));
        }
    }
    out.sort();
    Ok(out)
}

/// The path of a symlink whose target does not exist (walkdir reports it as an error
/// when following links; it is an entry that is not a folder).
fn dangling_link(err: &walkdir::Error) -> Option<PathBuf> {
    err.io_error()?;
    let path = err.path()?;
    let is_link = path
        .symlink_metadata()
        .map(|m| m.file_type().is_symlink())
        .unwrap_or(false);
    (is_link && path.metadata().is_err()).then(|| path.to_path_buf())
}

fn walk_error(root: &Path, err: walkdir::Error) -> ImageFilesError {
    if let Some(ancestor) = err.loop_ancestor() {
        return ImageFilesError::SymlinkLoop {
            folder: err.path().unwrap_or(root).to_path_buf(),
            ancestor: ancestor.to_path_buf(),
        };
    }
    let path = err.path().unwrap_or(root).to_path_buf();
    let source = err
        .into_io_error()
        .unwrap_or_else(|| std::io::Error::other("walking the folder tree failed"));
    ImageFilesError::ReadFolder { path, source }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(path: &Path) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, b"x").unwrap();
    }

    #[test]
    fn nested_folders_are_listed_sorted_with_slashes() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        touch(&root.join("b.png"));
        touch(&root.join("A.JPG"));
        touch(&root.join("notes.txt"));
        touch(&root.join("sub/deeper/c.TiF"));
        touch(&root.join("sub/d.jpeg"));
        touch(&root.join("sub/no_extension"));
        std::fs::create_dir_all(root.join("empty")).unwrap();
        assert_eq!(
            find_images(root).unwrap(),
            ["A.JPG", "b.png", "sub/d.jpeg", "sub/deeper/c.TiF"]
        );
    }

    #[cfg(unix)]
    #[test]
    fn symlinked_folders_are_followed_and_dangling_images_listed() {
        let dir = tempfile::tempdir().unwrap();
        let elsewhere = tempfile::tempdir().unwrap();
        touch(&elsewhere.path().join("x.jpg"));
        let root = dir.path();
        touch(&root.join("a.png"));
        std::os::unix::fs::symlink(elsewhere.path(), root.join("linked")).unwrap();
        std::os::unix::fs::symlink(root.join("absent.jpg"), root.join("gone.jpg")).unwrap();
        std::os::unix::fs::symlink(root.join("absent.txt"), root.join("gone.txt")).unwrap();
        assert_eq!(
            find_images(root).unwrap(),
            ["a.png", "gone.jpg", "linked/x.jpg"]
        );
    }

    #[cfg(unix)]
    #[test]
    fn a_symlink_loop_is_an_error_naming_the_folder() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        touch(&root.join("sub/a.jpg"));
        std::os::unix::fs::symlink(root, root.join("sub/back")).unwrap();
        let err = find_images(root).unwrap_err();
        match &err {
            ImageFilesError::SymlinkLoop { folder, ancestor } => {
                assert_eq!(folder, &root.join("sub/back"));
                assert_eq!(ancestor, root);
            }
            other => panic!("expected a symlink loop, got {other:?}"),
        }
        assert!(err.to_string().contains("sub/back"), "{err}");
    }

    #[test]
    fn a_missing_root_or_a_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing");
        let err = find_images(&missing).unwrap_err();
        assert!(
            matches!(&err, ImageFilesError::ReadFolder { path, .. } if path == &missing),
            "{err:?}"
        );
        let file = dir.path().join("f.jpg");
        touch(&file);
        assert!(matches!(
            find_images(&file).unwrap_err(),
            ImageFilesError::ReadFolder { .. }
        ));
    }
}
