//! The FMUs of armc and how they are built and bundled (`armc bundle`).

use anyhow::{bail, Context as _, Result};
use fmi2_export::bundle::{FmuArchive, Platform};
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

/// The built shared library of a model for the host (`target/release/lib<id>.so`).
pub fn library_path(model_identifier: &str) -> PathBuf {
    target_dir().join("release").join(format!(
        "{}{}{}",
        std::env::consts::DLL_PREFIX,
        model_identifier,
        std::env::consts::DLL_SUFFIX
    ))
}

/// The built shared library of a model for `platform`: the host's in
/// `target/release/`, a cross-built one in `target/<triple>/release/`.
pub fn platform_library_path(model_identifier: &str, platform: Platform) -> PathBuf {
    if Some(platform) == Platform::host() {
        return library_path(model_identifier);
    }
    target_dir()
        .join(platform.rust_target())
        .join("release")
        .join(platform.cargo_library_name(model_identifier))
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

/// Why a cross build for `platform` cannot run here (the linker or the target's
/// standard library missing), after trying to install the standard library with rustup;
/// None if it can.
pub fn cross_toolchain_missing(platform: Platform) -> Option<String> {
    if Some(platform) == Platform::host() {
        return None;
    }
    let triple = platform.rust_target();
    // The linker, as .cargo/config.toml names it (or cargo's environment override).
    let var = format!(
        "CARGO_TARGET_{}_LINKER",
        triple.to_uppercase().replace('-', "_")
    );
    let linker = std::env::var(&var).unwrap_or_else(|_| match platform {
        Platform::Win64 => "x86_64-w64-mingw32-gcc".into(),
        Platform::Linux64 => "cc".into(),
    });
    let runs = |program: &str, args: &[&str]| {
        Command::new(program)
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if !runs(&linker, &["--version"]) {
        return Some(format!(
            "no linker {linker} (Debian: apt-get install gcc-mingw-w64-x86-64)"
        ));
    }
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let std_present = || {
        Command::new(&rustc)
            .args(["--print", "target-libdir", "--target", triple])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .and_then(|o| {
                let dir = PathBuf::from(String::from_utf8_lossy(&o.stdout).trim());
                std::fs::read_dir(dir).ok()
            })
            .is_some_and(|entries| {
                entries.flatten().any(|e| {
                    let n = e.file_name();
                    let n = n.to_string_lossy();
                    n.starts_with("libstd-") && n.ends_with(".rlib")
                })
            })
    };
    if std_present() {
        return None;
    }
    eprintln!("{platform}: installing Rust's standard library for {triple} (rustup target add)");
    if runs("rustup", &["target", "add", triple]) && std_present() {
        return None;
    }
    Some(format!(
        "Rust's standard library for {triple} is not installed and `rustup target add {triple}` did not install it"
    ))
}

/// Which libraries [`build_libraries`] builds: the FMUs' alone, or the proxy's too.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Libraries {
    /// The FMUs' libraries: what `simulate`, `predict` and `run-fmu` load.
    Fmus,
    /// And the bridge's proxy library (Eclipse Zenoh): what `bundle`, `proxy` and
    /// `latency` write into the proxy FMUs.
    WithProxy,
}

/// `--features armc/bridge` when this armc was built with the bridge: a cargo build
/// it starts asks for the feature set it was built with, so nothing shared is built
/// again and its own binary is not replaced by one without the bridge.
fn own_features() -> &'static [&'static str] {
    if cfg!(feature = "bridge") {
        &["--features", "armc/bridge"]
    } else {
        &[]
    }
}

/// `cargo build --release` of the FMU cdylibs (and, with [`Libraries::WithProxy`], the
/// proxy's) for each platform; a platform whose cross toolchain is missing is left
/// out with one line on stderr. Returns the platforms built (the host's always: the
/// bundler reads each FMU's files from the host's library).
pub fn build_libraries(
    targets: &[FmuTarget],
    platforms: &[Platform],
    which: Libraries,
) -> Result<Vec<Platform>> {
    let host = Platform::host()
        .ok_or_else(|| anyhow::anyhow!("armc bundles FMUs on x86_64 Linux or Windows only"))?;
    let mut built = Vec::new();
    let mut wanted: Vec<Platform> = platforms.to_vec();
    if !wanted.contains(&host) {
        wanted.insert(0, host);
    }
    for p in wanted {
        if let Some(why) = cross_toolchain_missing(p) {
            eprintln!("armc bundle: {p} left out: {why}; the FMUs carry the other platforms");
            continue;
        }
        // The FMU libraries with armc itself (on another platform: armc.exe, the master
        // that checks the DLLs under wine, tests/test_win64.py): in one invocation the
        // dependencies they share get armc's feature set, so on the host the build that
        // made armc already made them and nothing is compiled twice.
        let mut packages: Vec<&str> = targets.iter().map(|t| t.package).collect();
        packages.push("armc");
        // The proxy (zenoh) joins that invocation when armc has the bridge (the same
        // feature set); otherwise it builds on its own, so armc's set stays as it is.
        let proxy_alone = which == Libraries::WithProxy && !cfg!(feature = "bridge");
        if which == Libraries::WithProxy && !proxy_alone {
            packages.push("armc-proxy");
        }
        cargo_build(p, host, &packages, own_features())?;
        if proxy_alone {
            cargo_build(p, host, &["armc-proxy"], &[])?;
        }
        built.push(p);
    }
    built.sort();
    Ok(built)
}

/// One `cargo build --release` of `packages` for platform `p`.
fn cargo_build(p: Platform, host: Platform, packages: &[&str], extra: &[&str]) -> Result<()> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace_root())
        .args(["build", "--release"]);
    if p != host {
        cmd.args(["--target", p.rust_target()]);
    }
    for pkg in packages {
        cmd.args(["-p", pkg]);
    }
    cmd.args(extra);
    let status = cmd
        .status()
        .with_context(|| format!("running cargo build for the {p} FMU libraries"))?;
    if !status.success() {
        bail!("cargo build of the {p} FMU libraries failed ({status})");
    }
    Ok(())
}

/// The platforms whose libraries of every target (and the proxy) are built, the host's
/// first: what `--no-build` bundles.
pub fn built_platforms(targets: &[FmuTarget], platforms: &[Platform]) -> Vec<Platform> {
    platforms
        .iter()
        .copied()
        .filter(|&p| {
            targets
                .iter()
                .map(|t| t.model_identifier)
                .chain(["armc_proxy"])
                .all(|id| platform_library_path(id, p).is_file())
        })
        .collect()
}

/// The libraries of `model_identifier` for `platforms`, read.
fn read_binaries(
    model_identifier: &str,
    platforms: &[Platform],
) -> Result<Vec<(Platform, Vec<u8>)>> {
    platforms
        .iter()
        .map(|&p| {
            let lib = platform_library_path(model_identifier, p);
            let bytes = std::fs::read(&lib).with_context(|| {
                format!(
                    "reading {} ({p}; build it with `armc bundle`, not --no-build)",
                    lib.display()
                )
            })?;
            Ok((p, bytes))
        })
        .collect()
}

/// Targets whose proxy `bundle` also writes (`<id>_proxy.fmu`).
pub const PROXIED: &[&str] = &["armc_controller"];

/// Write the proxy FMU of `target` (an .fmu) into `out`, with the proxy library of
/// each of `platforms`.
pub fn bundle_proxy(
    target: &Path,
    out: &Path,
    endpoint: &crate::proxy_fmu::ProxyEndpoint,
    platforms: &[Platform],
) -> Result<(PathBuf, String)> {
    let binaries = read_binaries("armc_proxy", platforms)?;
    let a = crate::proxy_fmu::proxy_archive(target, binaries, endpoint)?;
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
    pub platforms: Vec<Platform>,
}

/// Zip each FMU from its built libraries (one per platform; the host's first, whose
/// files it asks) into `out`.
pub fn bundle(targets: &[FmuTarget], out: &Path, platforms: &[Platform]) -> Result<Vec<Bundled>> {
    let host = Platform::host()
        .ok_or_else(|| anyhow::anyhow!("armc bundles FMUs on x86_64 Linux or Windows only"))?;
    if !platforms.contains(&host) {
        bail!("the platforms must include this host's ({host}): the bundler asks its library for the FMU's files");
    }
    let mut done = Vec::new();
    for t in targets {
        let lib = library_path(t.model_identifier);
        let binaries = read_binaries(t.model_identifier, platforms)?;
        let archive = FmuArchive::from_files(t.model_identifier, model_files(&lib)?, binaries)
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
            platforms: platforms.to_vec(),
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
        // The host's binaries only: what this run needs (`armc bundle` adds win64), and
        // the proxy's library (zenoh, a long first build) only when a proxy is asked for.
        let proxy = !targets()
            .iter()
            .any(|t| t.model_identifier == model_identifier);
        let which = if proxy {
            Libraries::WithProxy
        } else {
            Libraries::Fmus
        };
        let t = targets();
        let host = build_libraries(&t, &[], which)?;
        let out = default_fmu_dir();
        bundle(&t, &out, &host)?;
        if proxy {
            for id in PROXIED {
                bundle_proxy(
                    &out.join(format!("{id}.fmu")),
                    &out,
                    &crate::proxy_fmu::ProxyEndpoint::default(),
                    &host,
                )?;
            }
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
