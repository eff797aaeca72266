//! Writing a `.fmu`: a zip with modelDescription.xml, one shared library per platform
//! (`binaries/linux64/<modelIdentifier>.so`, `binaries/win64/<modelIdentifier>.dll`),
//! `resources/` and `documentation/index.html`. Entries are sorted and time-stamped
//! 1980-01-01 so the same inputs give the same bytes.

use crate::model::Model;
use std::io::{self, Cursor, Write};
use std::path::Path;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipWriter};

/// A platform an FMU carries a binary for: its FMI 2.0 folder under `binaries/`, the
/// library's file name there and the Rust target that builds it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Platform {
    /// x86_64 Linux (`binaries/linux64/<id>.so`).
    Linux64,
    /// x86_64 Windows (`binaries/win64/<id>.dll`), built with the GNU toolchain.
    Win64,
}

impl Platform {
    /// Every platform the bundler knows, in the order `binaries/` lists them.
    pub const ALL: [Platform; 2] = [Platform::Linux64, Platform::Win64];

    /// The FMI 2.0 platform folder name (FMI 2.0.4 section 2.3).
    pub fn folder(self) -> &'static str {
        match self {
            Platform::Linux64 => "linux64",
            Platform::Win64 => "win64",
        }
    }

    /// The Rust target triple that builds this platform's library.
    pub fn rust_target(self) -> &'static str {
        match self {
            Platform::Linux64 => "x86_64-unknown-linux-gnu",
            Platform::Win64 => "x86_64-pc-windows-gnu",
        }
    }

    /// The library's file name in `binaries/<folder>/` (FMI: no `lib` prefix).
    pub fn library_name(self, model_identifier: &str) -> String {
        match self {
            Platform::Linux64 => format!("{model_identifier}.so"),
            Platform::Win64 => format!("{model_identifier}.dll"),
        }
    }

    /// The file name cargo gives a cdylib of crate name `name` for this platform.
    pub fn cargo_library_name(self, name: &str) -> String {
        match self {
            Platform::Linux64 => format!("lib{name}.so"),
            Platform::Win64 => format!("{name}.dll"),
        }
    }

    /// The platform this program runs on, if the bundler knows it.
    pub fn host() -> Option<Platform> {
        match (std::env::consts::OS, std::env::consts::ARCH) {
            ("linux", "x86_64") => Some(Platform::Linux64),
            ("windows", "x86_64") => Some(Platform::Win64),
            _ => None,
        }
    }

    /// `linux64`, `win64` (the folder names) to platforms, duplicates removed, sorted.
    pub fn parse_list(list: &str) -> Result<Vec<Platform>, String> {
        let mut out = Vec::new();
        for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let p = Platform::ALL
                .into_iter()
                .find(|p| p.folder() == name)
                .ok_or_else(|| {
                    format!(
                        "platform {name:?}: not one of {}",
                        Platform::ALL.map(Platform::folder).join(", ")
                    )
                })?;
            if !out.contains(&p) {
                out.push(p);
            }
        }
        if out.is_empty() {
            return Err("no platform given".into());
        }
        out.sort();
        Ok(out)
    }
}

impl std::fmt::Display for Platform {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.folder())
    }
}

/// The contents of one FMU archive.
#[derive(Debug, Clone)]
pub struct FmuArchive {
    pub model_identifier: String,
    pub model_description: String,
    /// The shared library's bytes per platform (the model's release cdylib, built for
    /// each target), at least one.
    pub binaries: Vec<(Platform, Vec<u8>)>,
    /// `resources/<name>` files.
    pub resources: Vec<(String, Vec<u8>)>,
    pub documentation: String,
}

/// Every file of model `M`'s FMU but its binaries, as (path in the archive, bytes):
/// `modelDescription.xml`, `documentation/index.html` and `resources/*`, generated from
/// the variable table after checking it against the FMI 2.0 rules (the problems if not).
pub fn model_files<M: Model>() -> Result<Vec<(String, Vec<u8>)>, Vec<String>> {
    crate::description::check::<M>()?;
    let mut files = vec![
        (
            "modelDescription.xml".to_string(),
            crate::description::model_description::<M>().into_bytes(),
        ),
        (
            "documentation/index.html".to_string(),
            crate::docs::index_html::<M>().into_bytes(),
        ),
    ];
    for (name, bytes) in M::resources() {
        files.push((format!("resources/{name}"), bytes));
    }
    Ok(files)
}

/// The C symbol through which a built FMU library hands its [`model_files`] to the
/// bundler (so the bundler links no model: it asks the very binary it ships).
pub const MODEL_FILES_SYMBOL: &[u8] = b"fmi2_export_model_files\0";

/// The C signature behind [`MODEL_FILES_SYMBOL`]: writes the length and returns a
/// pointer to bytes valid while the library is loaded ([`encode_model_files`]).
pub type ModelFilesFn = unsafe extern "C" fn(len: *mut usize) -> *const u8;

/// [`model_files`] as bytes (postcard), what [`MODEL_FILES_SYMBOL`] returns.
pub fn encode_model_files<M: Model>() -> Vec<u8> {
    postcard::to_stdvec(&model_files::<M>()).expect("encoding to memory cannot fail")
}

/// The inverse of [`encode_model_files`]: the files, or the table's problems.
pub fn decode_model_files(bytes: &[u8]) -> Result<Vec<(String, Vec<u8>)>, String> {
    let r: Result<Vec<(String, Vec<u8>)>, Vec<String>> = postcard::from_bytes(bytes)
        .map_err(|e| format!("the library's model files do not decode: {e}"))?;
    r.map_err(|p| {
        format!(
            "the variable table breaks FMI 2.0 rules:\n  {}",
            p.join("\n  ")
        )
    })
}

impl FmuArchive {
    /// Everything an FMU of model `M` holds, given its compiled libraries.
    pub fn of<M: Model>(binaries: Vec<(Platform, Vec<u8>)>) -> Self {
        let files = model_files::<M>().unwrap_or_else(|p| panic!("{p:?}"));
        Self::from_files(M::MODEL_IDENTIFIER, files, binaries).expect("files of model_files")
    }

    /// An archive from the files [`model_files`] lists and the compiled libraries.
    pub fn from_files(
        model_identifier: &str,
        files: Vec<(String, Vec<u8>)>,
        binaries: Vec<(Platform, Vec<u8>)>,
    ) -> Result<Self, String> {
        let mut a = FmuArchive {
            model_identifier: model_identifier.to_string(),
            model_description: String::new(),
            binaries,
            resources: Vec::new(),
            documentation: String::new(),
        };
        for (name, bytes) in files {
            let text = || String::from_utf8(bytes.clone()).map_err(|e| format!("{name}: {e}"));
            match name.as_str() {
                "modelDescription.xml" => a.model_description = text()?,
                "documentation/index.html" => a.documentation = text()?,
                _ => match name.strip_prefix("resources/") {
                    Some(r) => a.resources.push((r.to_string(), bytes)),
                    None => return Err(format!("unexpected file {name:?} for an FMU")),
                },
            }
        }
        if a.model_description.is_empty() {
            return Err("no modelDescription.xml".into());
        }
        Ok(a)
    }

    /// The GUID written in the model description.
    pub fn guid(&self) -> &str {
        self.model_description
            .split("guid=\"")
            .nth(1)
            .and_then(|s| s.split('"').next())
            .unwrap_or_default()
    }

    /// The platforms this archive carries a binary for.
    pub fn platforms(&self) -> Vec<Platform> {
        self.binaries.iter().map(|(p, _)| *p).collect()
    }

    /// The zip bytes, deterministic for the same contents.
    pub fn to_bytes(&self) -> io::Result<Vec<u8>> {
        let invalid = |m: String| io::Error::new(io::ErrorKind::InvalidInput, m);
        if self.binaries.is_empty() {
            return Err(invalid(format!(
                "{}: an FMU needs a binary for at least one platform",
                self.model_identifier
            )));
        }
        let mut files: Vec<(String, &[u8], u32)> = vec![
            (
                "modelDescription.xml".into(),
                self.model_description.as_bytes(),
                0o644,
            ),
            (
                "documentation/index.html".into(),
                self.documentation.as_bytes(),
                0o644,
            ),
        ];
        for (platform, bytes) in &self.binaries {
            let name = format!(
                "binaries/{}/{}",
                platform.folder(),
                platform.library_name(&self.model_identifier)
            );
            if files.iter().any(|f| f.0 == name) {
                return Err(invalid(format!("two binaries for {platform}")));
            }
            files.push((name, bytes, 0o755));
        }
        for (name, bytes) in &self.resources {
            if name.contains("..") || name.starts_with('/') {
                return Err(invalid(format!(
                    "resource name {name:?} must be a relative path inside resources/"
                )));
            }
            files.push((format!("resources/{name}"), bytes, 0o644));
        }
        files.sort_by(|a, b| a.0.cmp(&b.0));
        let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
        let base = SimpleFileOptions::default()
            .compression_method(CompressionMethod::Deflated)
            .last_modified_time(DateTime::default());
        for (name, bytes, mode) in files {
            zip.start_file(name, base.unix_permissions(mode))
                .map_err(io::Error::other)?;
            zip.write_all(bytes)?;
        }
        Ok(zip.finish().map_err(io::Error::other)?.into_inner())
    }

    /// Write the archive to `path` (parent folders are created).
    pub fn write(&self, path: &Path) -> io::Result<()> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(path, self.to_bytes()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> FmuArchive {
        FmuArchive {
            model_identifier: "m".into(),
            model_description: "<fmiModelDescription/>".into(),
            binaries: vec![
                (Platform::Win64, b"MZ".to_vec()),
                (Platform::Linux64, vec![1, 2, 3, 4]),
            ],
            resources: vec![
                ("b.csv".into(), b"t,x\n".to_vec()),
                ("a.txt".into(), b"a".to_vec()),
            ],
            documentation: "<html/>".into(),
        }
    }

    #[test]
    fn same_contents_same_bytes() {
        assert_eq!(sample().to_bytes().unwrap(), sample().to_bytes().unwrap());
    }

    #[test]
    fn layout_and_order() {
        let bytes = sample().to_bytes().unwrap();
        let mut z = zip::ZipArchive::new(Cursor::new(bytes)).unwrap();
        let names: Vec<String> = (0..z.len())
            .map(|i| z.by_index(i).unwrap().name().to_string())
            .collect();
        let mut sorted = names.clone();
        sorted.sort();
        assert_eq!(names, sorted);
        assert!(names.contains(&"modelDescription.xml".to_string()));
        assert!(names.contains(&"resources/a.txt".to_string()));
        assert!(names.contains(&"binaries/linux64/m.so".to_string()));
        assert!(names.contains(&"binaries/win64/m.dll".to_string()));
    }

    #[test]
    fn needs_one_binary_and_one_per_platform() {
        let mut a = sample();
        a.binaries.push((Platform::Win64, vec![]));
        assert!(a.to_bytes().is_err());
        a.binaries.clear();
        assert!(a.to_bytes().is_err());
    }

    #[test]
    fn platform_lists() {
        assert_eq!(
            Platform::parse_list("win64, linux64,win64").unwrap(),
            vec![Platform::Linux64, Platform::Win64]
        );
        assert!(Platform::parse_list("darwin64").is_err());
        assert!(Platform::parse_list(" , ").is_err());
        assert_eq!(Platform::Win64.library_name("m"), "m.dll");
        assert_eq!(Platform::Linux64.cargo_library_name("m"), "libm.so");
    }

    #[test]
    fn refuses_escaping_resource_names() {
        let mut a = sample();
        a.resources.push(("../evil".into(), vec![]));
        assert!(a.to_bytes().is_err());
    }
}
