//! The FMUs of armc and how they are built and bundled (`armc bundle`).

use anyhow::{bail, Context as _, Result};
use fmi2_export::bundle::FmuArchive;
use std::path::{Path, PathBuf};
use std::process::Command;

/// One FMU: the cargo package of its cdylib and its model identifier. Nothing of the
/// model is linked here: the bundler asks the built library for its files.
pub struct FmuTarget {
    /// The cargo package whose cdylib is the FMU's binary.
    pub package: &'static str,
    pub model_identifier: &'static str,
}

/// Every FMU of the project.
pub fn targets() -> Vec<FmuTarget> {
    [
        ("phantom-plant-fmu", "phantom_plant"),
        ("armc-controller-fmu", "armc_controller"),
        ("armc-heart-fmu", "armc_heart"),
    ]
    .into_iter()
    .map(|(package, model_identifier)| FmuTarget {
        package,
        model_identifier,
    })
    .collect()
}

/// The built shared library of a model (`target/release/<id>.so`).
pub fn library_path(model_identifier: &str) -> PathBuf {
    target_dir().join("release").join(format!(
        "{}{}{}",
        std::env::consts::DLL_PREFIX,
        model_identifier,
        std::env::consts::DLL_SUFFIX
    ))
}

/// The files (modelDescription.xml, documentation, resources) a built FMU library makes
/// from its own variable table, through `fmi2_export_model_files`.
pub fn model_files(lib: &Path) -> Result<Vec<(String, Vec<u8>)>> {
    // SAFETY: the library is one of this workspace's FMU cdylibs; loading it runs no
    // initialisers beyond Rust's, and the symbol has the signature ModelFilesFn.
    let bytes = unsafe {
        let l =
            libloading::Library::new(lib).with_context(|| format!("loading {}", lib.display()))?;
        let f: libloading::Symbol<fmi2_export::bundle::ModelFilesFn> = l
            .get(fmi2_export::bundle::MODEL_FILES_SYMBOL)
            .with_context(|| format!("{}: not an fmi2-export FMU library", lib.display()))?;
        let mut n = 0usize;
        let p = f(&mut n);
        if p.is_null() {
            bail!(
                "{}: the library could not make its model files",
                lib.display()
            );
        }
        std::slice::from_raw_parts(p, n).to_vec()
    };
    fmi2_export::bundle::decode_model_files(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: {e}", lib.display()))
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
    library_path("armc_proxy")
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
        let lib = library_path(t.model_identifier);
        let bytes = std::fs::read(&lib).with_context(|| {
            format!(
                "reading {} (build it with `armc bundle`, not --no-build)",
                lib.display()
            )
        })?;
        let archive = FmuArchive::from_files(t.model_identifier, model_files(&lib)?, bytes)
            .map_err(|e| anyhow::anyhow!("{}: {e}", t.model_identifier))?;
        let guid = archive.guid().to_string();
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

/// The bundled FMU of the project called `model_identifier` (`target/fmu/<id>.fmu`),
/// built and bundled first if it is not there.
pub fn project_fmu(model_identifier: &str) -> Result<PathBuf> {
    let known: Vec<String> = targets()
        .iter()
        .map(|t| t.model_identifier.to_string())
        .chain(PROXIED.iter().map(|id| format!("{id}_proxy")))
        .collect();
    if !known.iter().any(|k| k == model_identifier) {
        bail!(
            "no FMU called {model_identifier:?} in this project (known: {}); give a path to an .fmu for any other",
            known.join(", ")
        );
    }
    let p = fmu_path(model_identifier);
    if !p.exists() {
        let t = targets();
        build_libraries(&t)?;
        let out = default_fmu_dir();
        bundle(&t, &out)?;
        for id in PROXIED {
            bundle_proxy(
                &out.join(format!("{id}.fmu")),
                &out,
                &crate::proxy_fmu::ProxyEndpoint::default(),
            )?;
        }
    }
    Ok(p)
}

/// `armc describe`: the model description of a project FMU or any `.fmu` (as XML, or
/// its variables as Markdown); without a model, one line per project FMU.
pub fn describe(model: Option<&str>, markdown: bool) -> Result<()> {
    let Some(model) = model else {
        println!(
            "{:<24} {:>9} {:>7} {:>7} {:>10}  GUID",
            "FMU", "variables", "inputs", "outputs", "parameters"
        );
        let ids: Vec<String> = targets()
            .iter()
            .map(|t| t.model_identifier.to_string())
            .chain(PROXIED.iter().map(|id| format!("{id}_proxy")))
            .collect();
        for id in ids {
            let xml = crate::proxy_fmu::read_description(&project_fmu(&id)?)?;
            let vars = fmi2_export::docs::declared_variables(&xml).map_err(anyhow::Error::msg)?;
            let count = |c: &str| vars.iter().filter(|v| v.causality == c).count();
            let guid = xml
                .split("guid=\"")
                .nth(1)
                .and_then(|s| s.split('"').next())
                .unwrap_or("");
            println!(
                "{:<24} {:>9} {:>7} {:>7} {:>10}  {guid}",
                id,
                vars.len(),
                count("input"),
                count("output"),
                count("parameter")
            );
        }
        return Ok(());
    };
    let path = if model.ends_with(".fmu") || Path::new(model).is_file() {
        PathBuf::from(model)
    } else {
        project_fmu(model)?
    };
    let xml = crate::proxy_fmu::read_description(&path)?;
    if markdown {
        let table = fmi2_export::docs::markdown_table(&xml)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        print!("{table}");
    } else {
        print!("{xml}");
    }
    Ok(())
}
