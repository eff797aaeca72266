//! `simulate --trajectory F`: every step of a run as CSV, for plotting the run itself.

use super::TraceRow;
use anyhow::{bail, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The CSV's header: the data frame in mm, torques in N.m; `scored` is 1 for the
/// steps the RMS counts (after the warm-up, outside dropouts).
pub const HEADER: &str = "t_s,poi_x_mm,poi_y_mm,poi_z_mm,tip_x_mm,tip_y_mm,tip_z_mm,\
pred_x_mm,pred_y_mm,pred_z_mm,tau_1_Nm,tau_2_Nm,tau_3_Nm,error_mm,scored";

/// Refuse a trajectory file that cannot be written before any run starts.
pub fn check_path(f: &Path) -> Result<()> {
    if f.is_dir() {
        bail!("--trajectory {}: a folder, not a file", f.display());
    }
    match f.parent() {
        Some(d) if !d.as_os_str().is_empty() && !d.is_dir() => bail!(
            "--trajectory {}: no folder {} to write it in",
            f.display(),
            d.display()
        ),
        _ => Ok(()),
    }
}

/// F itself for one reference; with several, F's stem with `_REFERENCE` appended.
pub fn path_for(f: &Path, reference: &str, references: usize) -> PathBuf {
    if references == 1 {
        return f.to_path_buf();
    }
    let stem = f.file_stem().map_or_else(
        || "trajectory".to_string(),
        |s| s.to_string_lossy().into_owned(),
    );
    let name = match f.extension() {
        Some(e) => format!("{stem}_{reference}.{}", e.to_string_lossy()),
        None => format!("{stem}_{reference}"),
    };
    f.with_file_name(name)
}

/// Write the rows whole (or leave the old file as it was).
pub fn write(path: &Path, rows: &[TraceRow]) -> Result<()> {
    let mut s = String::with_capacity(160 * (rows.len() + 1));
    s.push_str(HEADER);
    s.push('\n');
    for r in rows {
        let _ = write!(s, "{}", r.t);
        for v in r
            .target
            .iter()
            .chain(&r.tip)
            .chain(&r.predicted)
            .chain(&r.tau)
        {
            let _ = write!(s, ",{v}");
        }
        let _ = writeln!(s, ",{},{}", r.error, r.scored as u8);
    }
    crate::report::replace_file(path, |tmp| Ok(std::fs::write(tmp, &s)?))
}
