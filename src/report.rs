//! Tables (terminal, CSV, JSON) for the evaluation commands, and files written whole.

use anyhow::{Context as _, Result};
use std::io::Write;
use std::path::Path;

/// A table of numbers with named columns.
#[derive(Debug, Clone)]
pub struct Table {
    pub title: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    pub fn new(title: &str, columns: &[&str]) -> Self {
        Table {
            title: title.into(),
            columns: columns.iter().map(|c| c.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    pub fn column(&self, name: &str) -> Vec<f64> {
        let i = self
            .columns
            .iter()
            .position(|c| c == name)
            .expect("known column");
        self.rows.iter().map(|r| r[i]).collect()
    }

    /// Aligned text for the terminal (and the README).
    pub fn to_text(&self) -> String {
        let w: Vec<usize> = self.columns.iter().map(|c| c.len().max(9)).collect();
        let mut s = format!("{}\n", self.title);
        for (c, w) in self.columns.iter().zip(&w) {
            s.push_str(&format!("{c:>w$} ", w = w));
        }
        s.push('\n');
        for r in &self.rows {
            for (v, w) in r.iter().zip(&w) {
                let t = if v.fract() == 0.0 && v.abs() < 1e6 {
                    format!("{v}")
                } else if *v != 0.0 && v.abs() < 1e-3 {
                    format!("{v:.2e}")
                } else {
                    format!("{v:.4}")
                };
                s.push_str(&format!("{t:>w$} ", w = w));
            }
            s.push('\n');
        }
        s
    }

    pub fn write_csv(&self, path: &Path) -> Result<()> {
        replace_file(path, |tmp| {
            let mut f = std::io::BufWriter::new(std::fs::File::create(tmp)?);
            writeln!(f, "{}", self.columns.join(","))?;
            for r in &self.rows {
                let v: Vec<String> = r.iter().map(|x| format!("{x}")).collect();
                writeln!(f, "{}", v.join(","))?;
            }
            f.flush()?;
            Ok(())
        })
    }

    pub fn to_json(&self) -> serde_json::Value {
        let rows: Vec<serde_json::Value> = self
            .rows
            .iter()
            .map(|r| {
                let m: serde_json::Map<String, serde_json::Value> = self
                    .columns
                    .iter()
                    .cloned()
                    .zip(r.iter().map(|&v| serde_json::json!(v)))
                    .collect();
                serde_json::Value::Object(m)
            })
            .collect();
        serde_json::json!({ "title": self.title, "columns": self.columns, "rows": rows })
    }

    pub fn write_json(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(&self.to_json())? + "\n";
        replace_file(path, |tmp| Ok(std::fs::write(tmp, &text)?))
    }
}

/// Write `dest` whole or not at all: `write` makes a scratch file beside it, which
/// then replaces it (an interrupted or failed run left a figure's CSV cut to its
/// header). The result gets the permissions of the file it replaces, or 0644.
pub fn replace_file(dest: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    // A link is followed (its target is what gets replaced); a device or FIFO is never
    // replaced by a file.
    let resolved;
    let dest = match std::fs::symlink_metadata(dest) {
        Ok(m) if m.file_type().is_symlink() => {
            resolved = std::fs::canonicalize(dest)
                .with_context(|| format!("{}: a link to nothing", dest.display()))?;
            resolved.as_path()
        }
        _ => dest,
    };
    if let Ok(m) = std::fs::metadata(dest) {
        if !m.is_file() {
            anyhow::bail!(
                "{}: not a regular file (a folder, device or FIFO is not replaced)",
                dest.display()
            );
        }
    }
    let dir = match dest.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".armc-")
        .tempfile_in(&dir)
        .with_context(|| format!("a scratch file in {} for {}", dir.display(), dest.display()))?;
    write(tmp.path()).with_context(|| format!("writing {}", dest.display()))?;
    let perms = std::fs::metadata(dest).ok().map(|m| m.permissions());
    tmp.persist(dest)
        .map_err(|e| anyhow::anyhow!("writing {}: {}", dest.display(), e.error))?;
    if let Some(p) = perms.or_else(new_file_permissions) {
        std::fs::set_permissions(dest, p).with_context(|| format!("writing {}", dest.display()))?;
    }
    Ok(())
}

/// A new output file's permissions: rw-r--r-- on Unix (elsewhere a scratch file's are
/// a plain file's already).
pub fn new_file_permissions() -> Option<std::fs::Permissions> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        Some(std::fs::Permissions::from_mode(0o644))
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// Two-sided 95% quantile of Student's t with `df` degrees of freedom (for the
/// confidence interval of a mean over a few seeds, as the paper's Table I gives).
pub fn t95(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => T[df - 1],
        _ => 1.96,
    }
}

/// Mean and 95% confidence half-width of a sample.
pub fn mean_ci(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    if x.len() < 2 {
        return (m, f64::NAN);
    }
    let var = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, t95(x.len() - 1) * (var / n).sqrt())
}

#[cfg(test)]
mod replace_tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_whole() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("fig.csv");
        std::fs::write(&dest, "KEEP\n").unwrap();
        let r = replace_file(&dest, |tmp| {
            std::fs::write(tmp, "t,y\n")?;
            anyhow::bail!("interrupted")
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "KEEP\n");
        replace_file(&dest, |tmp| Ok(std::fs::write(tmp, "t,y\n1,2\n")?)).unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "t,y\n1,2\n");
        // No scratch file is left beside it.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
