//! Writing a `.fmu`: a zip with modelDescription.xml, the shared library under
//! `binaries/linux64/<modelIdentifier>.so`, `resources/` and `documentation/index.html`.
//! Entries are sorted and time-stamped 1980-01-01 so the same inputs give the same bytes.

use crate::model::Model;
use std::io::{self, Cursor, Write};
use std::path::Path;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipWriter};

/// The contents of one FMU archive.
#[derive(Debug, Clone)]
pub struct FmuArchive {
    pub model_identifier: String,
    pub model_description: String,
    /// The shared library's bytes (the model's release cdylib).
    pub library: Vec<u8>,
    /// `resources/<name>` files.
    pub resources: Vec<(String, Vec<u8>)>,
    pub documentation: String,
}

impl FmuArchive {
    /// Everything an FMU of model `M` holds, given its compiled library.
    pub fn of<M: Model>(library: Vec<u8>) -> Self {
        FmuArchive {
            model_identifier: M::MODEL_IDENTIFIER.to_string(),
            model_description: crate::description::model_description::<M>(),
            library,
            resources: M::resources(),
            documentation: crate::docs::index_html::<M>(),
        }
    }

    /// The platform folder of the library: this exporter builds for the host.
    pub fn platform() -> &'static str {
        match (std::env::consts::OS, std::env::consts::ARCH) {
            ("linux", "x86") => "linux32",
            ("windows", "x86_64") => "win64",
            ("macos", _) => "darwin64",
            _ => "linux64",
        }
    }

    /// The zip bytes, deterministic for the same contents.
    pub fn to_bytes(&self) -> io::Result<Vec<u8>> {
        let mut files: Vec<(String, &[u8], u32)> = vec![
            (
                "modelDescription.xml".into(),
                self.model_description.as_bytes(),
                0o644,
            ),
            (
                format!(
                    "binaries/{}/{}{}",
                    Self::platform(),
                    self.model_identifier,
                    std::env::consts::DLL_SUFFIX
                ),
                &self.library,
                0o755,
            ),
            (
                "documentation/index.html".into(),
                self.documentation.as_bytes(),
                0o644,
            ),
        ];
        for (name, bytes) in &self.resources {
            if name.contains("..") || name.starts_with('/') {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("resource name {name:?} must be a relative path inside resources/"),
                ));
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
            library: vec![1, 2, 3, 4],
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
        assert!(names
            .iter()
            .any(|n| n.starts_with("binaries/") && n.ends_with("/m.so")));
    }

    #[test]
    fn refuses_escaping_resource_names() {
        let mut a = sample();
        a.resources.push(("../evil".into(), vec![]));
        assert!(a.to_bytes().is_err());
    }
}
