//! Figures of a run (to be written).

use std::path::{Path, PathBuf};

/// Draws every figure of the run in `dir`; returns the files written.
///
/// # Errors
/// File, CSV and drawing errors.
pub fn plot_run(_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    Ok(Vec::new())
}
