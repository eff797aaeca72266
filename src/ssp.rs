//! The SSP (System Structure and Parameterization 1.0) of the closed loop: the heart
//! record, the controller and the plant FMUs and their connections, so SSP-capable
//! tools run the system without our scripts. `armc bundle` writes
//! `target/fmu/armc_loop.ssp` (the SSD plus the three FMUs in `resources/`);
//! `models/armc_loop.ssd` is the same SSD, kept in the repository.

use anyhow::{Context as _, Result};
use std::io::{Cursor, Write};
use std::path::Path;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipWriter};

/// (component, FMU modelIdentifier, [(connector, kind)]).
type Component = (&'static str, &'static str, Vec<(String, &'static str)>);

fn three(base: &str, kind: &'static str) -> Vec<(String, &'static str)> {
    (1..=3).map(|i| (format!("{base}[{i}]"), kind)).collect()
}

fn components() -> Vec<Component> {
    let mut ctrl = three("poi", "input");
    ctrl.extend(three("q", "input"));
    ctrl.extend(three("qd", "input"));
    ctrl.extend(three("tau", "output"));
    let mut plant = three("tau", "input");
    plant.extend(three("q_enc", "output"));
    plant.extend(three("qd", "output"));
    plant.extend(three("p_ee", "output"));
    vec![
        ("heart", "armc_heart", three("poi", "output")),
        ("controller", "armc_controller", ctrl),
        ("plant", "phantom_plant", plant),
    ]
}

/// (from element, from connector, to element, to connector).
fn connections() -> Vec<(&'static str, String, &'static str, String)> {
    let mut c = Vec::new();
    for i in 1..=3 {
        c.push((
            "heart",
            format!("poi[{i}]"),
            "controller",
            format!("poi[{i}]"),
        ));
        c.push((
            "plant",
            format!("q_enc[{i}]"),
            "controller",
            format!("q[{i}]"),
        ));
        c.push((
            "plant",
            format!("qd[{i}]"),
            "controller",
            format!("qd[{i}]"),
        ));
        c.push((
            "controller",
            format!("tau[{i}]"),
            "plant",
            format!("tau[{i}]"),
        ));
    }
    c
}

/// SystemStructure.ssd.
pub fn ssd() -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\
         <ssd:SystemStructureDescription xmlns:ssc=\"http://ssp-standard.org/SSP1/SystemStructureCommon\" \
         xmlns:ssd=\"http://ssp-standard.org/SSP1/SystemStructureDescription\" version=\"1.0\" name=\"armc_loop\" \
         description=\"ARMC closed loop: heart record, predictor + MPC controller, PHANToM plant at 2 kHz\">\n\
         \x20 <ssd:System name=\"armc\">\n    <ssd:Elements>\n",
    );
    for (name, id, conns) in components() {
        s.push_str(&format!(
            "      <ssd:Component name=\"{name}\" type=\"application/x-fmu-sharedlibrary\" source=\"resources/{id}.fmu\">\n        <ssd:Connectors>\n"
        ));
        for (c, kind) in conns {
            s.push_str(&format!(
                "          <ssd:Connector name=\"{c}\" kind=\"{kind}\">\n            <ssc:Real/>\n          </ssd:Connector>\n"
            ));
        }
        s.push_str("        </ssd:Connectors>\n      </ssd:Component>\n");
    }
    s.push_str("    </ssd:Elements>\n    <ssd:Connections>\n");
    for (a, ac, b, bc) in connections() {
        s.push_str(&format!(
            "      <ssd:Connection startElement=\"{a}\" startConnector=\"{ac}\" endElement=\"{b}\" endConnector=\"{bc}\"/>\n"
        ));
    }
    s.push_str(
        "    </ssd:Connections>\n  </ssd:System>\n  <ssd:DefaultExperiment startTime=\"0\" stopTime=\"60\"/>\n</ssd:SystemStructureDescription>\n",
    );
    s
}

/// Write `out/armc_loop.ssp` from the FMUs in `fmu_dir` (deterministic bytes).
pub fn write_ssp(fmu_dir: &Path, out: &Path) -> Result<()> {
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    let opt = SimpleFileOptions::default()
        .compression_method(CompressionMethod::Deflated)
        .last_modified_time(DateTime::default())
        .unix_permissions(0o644);
    zip.start_file("SystemStructure.ssd", opt)?;
    zip.write_all(ssd().as_bytes())?;
    let mut ids: Vec<&str> = components().iter().map(|c| c.1).collect();
    ids.sort();
    for id in ids {
        let p = fmu_dir.join(format!("{id}.fmu"));
        let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
        zip.start_file(
            format!("resources/{id}.fmu"),
            opt.compression_method(CompressionMethod::Stored),
        )?;
        zip.write_all(&bytes)?;
    }
    let bytes = zip.finish()?.into_inner();
    std::fs::write(out, bytes).with_context(|| format!("writing {}", out.display()))
}
