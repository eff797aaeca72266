//! One private scratch directory per armc process: every FMU the `fmi` crate loads is
//! unpacked into the temp directory, so armc points the temp directory (TMPDIR) at a
//! directory of its own and removes it when it ends, on success, on error and on
//! Ctrl-C, SIGTERM or SIGHUP. Nothing is left in the system's temp directory but what
//! a SIGKILL leaves (one `armc-*` directory).

use anyhow::{Context as _, Result};
use std::path::PathBuf;

/// The scratch directory; removed when dropped.
pub struct Scratch {
    dir: Option<tempfile::TempDir>,
}

impl Scratch {
    /// Where the process's temporary files go.
    pub fn path(&self) -> Option<PathBuf> {
        self.dir.as_ref().map(|d| d.path().to_path_buf())
    }
}

/// Make the scratch directory and point TMPDIR (TEMP, TMP) at it. Call first in
/// `main`, before any thread is started.
pub fn install() -> Result<Scratch> {
    let dir = tempfile::Builder::new()
        .prefix("armc-")
        .tempdir()
        .context("making armc's scratch directory in the temp directory")?;
    let path = dir.path().to_path_buf();
    for k in ["TMPDIR", "TEMP", "TMP"] {
        std::env::set_var(k, &path);
    }
    let on_signal = path.clone();
    ctrlc::set_handler(move || {
        let _ = std::fs::remove_dir_all(&on_signal);
        eprintln!("armc: interrupted");
        std::process::exit(130);
    })
    .context("installing the Ctrl-C / SIGTERM handler")?;
    Ok(Scratch { dir: Some(dir) })
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if let Some(d) = self.dir.take() {
            let _ = d.close();
        }
    }
}
