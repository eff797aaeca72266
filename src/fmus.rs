//! The FMUs of armc and how they are built and bundled (`armc bundle`).

use anyhow::{bail, Context as _, Result};
use fmi2_export::bundle::FmuArchive;
use fmi2_export::Model;
use std::path::{Path, PathBuf};
use std::process::Command;

/// One FMU: the cargo package of its cdylib and how to describe it.
pub struct FmuTarget {
    /// The cargo package whose cdylib is the FMU's binary.
    pub package: &'static str,
    pub model_identifier: &'static str,
    /// The archive for the compiled library.
    pub archive: fn(Vec<u8>) -> FmuArchive,
    /// Problems of the variable table against the FMI 2.0 rules.
    pub check: fn() -> Result<(), Vec<String>>,
}

fn target<M: Model>(package: &'static str) -> FmuTarget {
    FmuTarget {
        package,
        model_identifier: M::MODEL_IDENTIFIER,
        archive: FmuArchive::of::<M>,
        check: fmi2_export::description::check::<M>,
    }
}

/// Every FMU of the project.
pub fn targets() -> Vec<FmuTarget> {
    vec![
        target::<plant::fmu::PhantomFmu>("phantom-plant-fmu"),
        target::<predictor::fmu::ControllerFmu>("armc-controller-fmu"),
        target::<predictor::source_fmu::HeartSourceFmu>("armc-heart-fmu"),
    ]
}

/// The workspace root (where this binary's sources are).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Cargo's target directory.
pub fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("target"))
}

/// Where `armc bundle` writes the FMUs by default.
pub fn default_fmu_dir() -> PathBuf {
    target_dir().join("fmu")
}

/// Path of a bundled FMU in the default folder.
pub fn fmu_path(model_identifier: &str) -> PathBuf {
    default_fmu_dir().join(format!("{model_identifier}.fmu"))
}

/// `cargo build --release` of the FMU cdylibs.
pub fn build_libraries(targets: &[FmuTarget]) -> Result<()> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace_root())
        .args(["build", "--release"]);
    for t in targets {
        cmd.args(["-p", t.package]);
    }
    // The bridge's proxy library, from which `bundle` makes the proxy FMUs.
    cmd.args(["-p", "armc-proxy"]);
    let status = cmd
        .status()
        .context("running cargo build for the FMU libraries")?;
    if !status.success() {
        bail!("cargo build of the FMU libraries failed ({status})");
    }
    Ok(())
}

/// The generic proxy library (see `proxy_fmu`).
pub fn proxy_library() -> PathBuf {
    target_dir().join("release").join(format!(
        "{}armc_proxy{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ))
}

/// Targets whose proxy `bundle` also writes (`<id>_proxy.fmu`).
pub const PROXIED: &[&str] = &["armc_controller"];

/// Write the proxy FMU of `target` (an .fmu) into `out`.
pub fn bundle_proxy(
    target: &Path,
    out: &Path,
    endpoint: &crate::proxy_fmu::ProxyEndpoint,
) -> Result<(PathBuf, String)> {
    let lib = proxy_library();
    let bytes = std::fs::read(&lib)
        .with_context(|| format!("reading {} (built by `armc bundle`)", lib.display()))?;
    let a = crate::proxy_fmu::proxy_archive(target, bytes, endpoint)?;
    let path = out.join(format!("{}.fmu", a.model_identifier));
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(&path, a.to_bytes()?).with_context(|| format!("writing {}", path.display()))?;
    Ok((path, a.model_identifier))
}

/// What `bundle` wrote.
pub struct Bundled {
    pub model_identifier: &'static str,
    pub path: PathBuf,
    pub bytes: usize,
    pub guid: String,
}

/// Zip each FMU from its built library into `out`.
pub fn bundle(targets: &[FmuTarget], out: &Path) -> Result<Vec<Bundled>> {
    let mut done = Vec::new();
    for t in targets {
        if let Err(problems) = (t.check)() {
            bail!(
                "{}: the variable table breaks FMI 2.0 rules:\n  {}",
                t.model_identifier,
                problems.join("\n  ")
            );
        }
        let lib = target_dir().join("release").join(format!(
            "{}{}{}",
            std::env::consts::DLL_PREFIX,
            t.model_identifier,
            std::env::consts::DLL_SUFFIX
        ));
        let bytes = std::fs::read(&lib).with_context(|| {
            format!(
                "reading {} (build it with `armc bundle`, not --no-build)",
                lib.display()
            )
        })?;
        let archive = (t.archive)(bytes);
        let guid = archive
            .model_description
            .split("guid=\"")
            .nth(1)
            .and_then(|s| s.split('"').next())
            .unwrap_or_default()
            .to_string();
        let path = out.join(format!("{}.fmu", t.model_identifier));
        let zip = archive.to_bytes()?;
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        std::fs::write(&path, &zip).with_context(|| format!("writing {}", path.display()))?;
        done.push(Bundled {
            model_identifier: t.model_identifier,
            path,
            bytes: zip.len(),
            guid,
        });
    }
    Ok(done)
}
