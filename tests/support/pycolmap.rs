//! The Python that runs pycolmap 4.2.1 (PyPI, the bindings of COLMAP 4.x) for the
//! `pycolmap_*` tests: a throwaway virtual environment with `pycolmap==4.2.1`, made
//! once with `/usr/bin/python3 -m venv` (Debian's `python3-venv`, installed by
//! `colmap_scripts/setup.sh`; else the `python3` on PATH) and cached in
//! `$TIEPOINT_CACHE/venv-pycolmap-4.2.1` (default `~/.cache/tiepoint`), the folder
//! `colmap_scripts/pycolmap_venv.sh` (set-up's `--with-pycolmap`, `pipeline.sh`'s
//! pycolmap mappers) makes and uses too. Without Python or PyPI the CI rule applies
//! ([`super::unavailable`]).
use std::path::{Path, PathBuf};
use std::process::Command;

use super::{cache_dir, unavailable};

/// The pycolmap release the tests and scripts use.
pub const PYCOLMAP_VERSION: &str = "4.2.1";

fn skip_or_fail(why: &str) -> Option<PathBuf> {
    unavailable(why);
    None
}

/// The venv's python with pycolmap installed, made on first use; `None` (after the
/// CI rule's notice) when it cannot be made.
pub fn pycolmap_python() -> Option<PathBuf> {
    let cache = cache_dir();
    let venv = cache.join(format!("venv-pycolmap-{PYCOLMAP_VERSION}"));
    let python = venv.join("bin").join("python");
    let works = |py: &Path| {
        Command::new(py)
            .args([
                "-c",
                &format!("import pycolmap; assert pycolmap.__version__ == '{PYCOLMAP_VERSION}'"),
            ])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    };
    if works(&python) {
        return Some(python);
    }
    let base = ["/usr/bin/python3", "python3"].into_iter().find(|py| {
        Command::new(py)
            .args(["-c", "import venv, ensurepip"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    });
    let Some(base) = base else {
        return skip_or_fail("no python3 with venv (apt-get install -y python3-venv)");
    };
    std::fs::create_dir_all(&cache).expect("creating the cache folder");
    // Built beside its final place and renamed, so a broken half venv never stays.
    let tmp = tempfile::Builder::new()
        .prefix(".venv-pycolmap-")
        .tempdir_in(&cache)
        .expect("temp folder in the cache");
    let made = Command::new(base)
        .args(["-m", "venv"])
        .arg(tmp.path())
        .output();
    if !made.map(|o| o.status.success()).unwrap_or(false) {
        return skip_or_fail(&format!("{base} -m venv failed"));
    }
    let pip = Command::new(tmp.path().join("bin").join("pip"))
        .args(["install", "--quiet", "--disable-pip-version-check"])
        .arg(format!("pycolmap=={PYCOLMAP_VERSION}"))
        .output()
        .expect("spawning pip");
    if !pip.status.success() {
        return skip_or_fail(&format!(
            "pip install pycolmap=={PYCOLMAP_VERSION} failed: {}",
            String::from_utf8_lossy(&pip.stderr)
        ));
    }
    let _ = std::fs::remove_dir_all(&venv);
    let kept = tmp.keep();
    std::fs::rename(&kept, &venv).expect("moving the venv into place");
    // Only `bin/python` is used: it finds the venv through `pyvenv.cfg` beside it, so
    // the move does not matter (the scripts' stale shebangs are never run).
    assert!(
        works(&python),
        "pycolmap does not import from {}",
        venv.display()
    );
    Some(python)
}
