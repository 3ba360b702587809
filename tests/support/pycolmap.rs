//! The Python that runs pycolmap 4.2.1 (PyPI, the bindings of COLMAP 4.x) for the
//! `pycolmap_*` tests: the cached virtual environment
//! `$TIEPOINT_CACHE/venv-pycolmap-4.2.1` that `colmap_scripts/pycolmap_venv.sh` makes
//! once (set-up's `--with-pycolmap` and `pipeline.sh`'s pycolmap mappers use the same
//! script). Without Python or PyPI the CI rule applies ([`super::unavailable`]).
use std::path::PathBuf;
use std::process::Command;

use super::{cache_dir, unavailable};

/// The pycolmap release the tests and scripts use.
pub const PYCOLMAP_VERSION: &str = "4.2.1";

/// The venv's python with pycolmap installed, made on first use; `None` (after the
/// CI rule's notice) when it cannot be made.
pub fn pycolmap_python() -> Option<PathBuf> {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/colmap_scripts/pycolmap_venv.sh"
    );
    let out = Command::new("bash")
        .arg(script)
        .env("TIEPOINT_CACHE", cache_dir())
        .output()
        .expect("spawning bash");
    if !out.status.success() {
        unavailable(&format!(
            "{script} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
        return None;
    }
    let python = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    assert!(
        python.ends_with(format!("venv-pycolmap-{PYCOLMAP_VERSION}/bin/python")),
        "{script} printed {}",
        python.display()
    );
    Some(python)
}
