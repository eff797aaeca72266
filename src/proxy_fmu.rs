//! The proxy FMU of a target FMU (`armc bundle` makes the controller's; `armc proxy`
//! any FMU's): the target's modelDescription.xml with its model identifier renamed,
//! state saving switched off and the bridge's own variables added
//! ([`bridge::proxy_spec`]), the generic proxy library under the new name, and
//! `resources/bridge.json` (where the server is).

use anyhow::{anyhow, bail, Context as _, Result};
use bridge::proxy_spec::{Kind, VARIABLES};
use fmi2_export::bundle::FmuArchive;
use std::path::Path;

/// Where the proxy connects by default (its resources/bridge.json).
#[derive(Debug, Clone)]
pub struct ProxyEndpoint {
    pub connect: String,
    pub server: String,
    pub prefix: String,
    /// A secure setup's directory (`armc secure`; its client.txt holds the
    /// credentials), or "" for an open server.
    pub secure: String,
}

impl Default for ProxyEndpoint {
    fn default() -> Self {
        ProxyEndpoint {
            connect: "tcp/127.0.0.1:7447".into(),
            server: "armc".into(),
            prefix: "armc".into(),
            secure: String::new(),
        }
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn attr<'a>(xml: &'a str, element: &str, name: &str) -> Option<&'a str> {
    let start = xml.find(&format!("<{element}"))?;
    let tag = &xml[start..start + xml[start..].find('>')?];
    let key = format!(" {name}=\"");
    let i = tag.find(&key)? + key.len();
    Some(&tag[i..i + tag[i..].find('"')?])
}

/// The proxy's model description from the target's, and the proxy's model identifier.
pub fn proxy_description(target: &str, endpoint: &ProxyEndpoint) -> Result<(String, String)> {
    let id = attr(target, "CoSimulation", "modelIdentifier")
        .ok_or_else(|| {
            anyhow!("the target is not a Co-Simulation FMU (no CoSimulation modelIdentifier)")
        })?
        .to_string();
    if target.contains("<ModelExchange") {
        bail!("the target also declares Model Exchange; the proxy serves Co-Simulation only");
    }
    let proxy_id = format!("{id}_proxy");
    let mut xml = target.replacen(
        &format!("modelIdentifier=\"{id}\""),
        &format!("modelIdentifier=\"{proxy_id}\""),
        1,
    );
    for a in ["canGetAndSetFMUstate", "canSerializeFMUstate"] {
        xml = xml.replace(&format!("{a}=\"true\""), &format!("{a}=\"false\""));
    }
    let n = xml.matches("<ScalarVariable").count();
    let has_s = xml.contains("<Unit name=\"s\"");
    let mut vars = String::new();
    let mut outputs = Vec::new();
    for (i, v) in VARIABLES.iter().enumerate() {
        let start = match v.vr {
            bridge::proxy_spec::ENDPOINT => endpoint.connect.clone(),
            bridge::proxy_spec::SERVER => endpoint.server.clone(),
            bridge::proxy_spec::PREFIX => endpoint.prefix.clone(),
            _ if v.causality == "output" => "0".into(),
            _ => v.start.to_string(),
        };
        let initial = if v.causality == "output" {
            " initial=\"exact\""
        } else {
            ""
        };
        let mut elem = format!(
            "<{}",
            match v.kind {
                Kind::Real => "Real",
                Kind::Integer => "Integer",
                Kind::String => "String",
            }
        );
        elem += &format!(" start=\"{}\"", escape(&start));
        if v.kind != Kind::String {
            if let Some(m) = v.min {
                elem += &format!(" min=\"{m}\"");
            }
            if let Some(m) = v.max {
                elem += &format!(" max=\"{m}\"");
            }
        }
        if let (Some(u), true) = (v.unit, has_s) {
            elem += &format!(" unit=\"{u}\"");
        }
        elem += "/>";
        vars += &format!(
            "    <ScalarVariable name=\"{}\" valueReference=\"{}\" description=\"{}\" causality=\"{}\" variability=\"{}\"{initial}>\n      {elem}\n    </ScalarVariable>\n",
            v.name,
            v.vr,
            escape(v.description),
            v.causality,
            v.variability
        );
        if v.causality == "output" {
            outputs.push(n + i + 1);
        }
    }
    let at = xml
        .find("</ModelVariables>")
        .ok_or_else(|| anyhow!("the target has no </ModelVariables>"))?;
    xml.insert_str(at, &vars);
    let unknowns: String = outputs
        .iter()
        .map(|k| format!("      <Unknown index=\"{k}\"/>\n"))
        .collect();
    if let Some(at) = xml.find("</Outputs>") {
        xml.insert_str(at, &unknowns);
    } else if let Some(at) = xml.find("<ModelStructure>") {
        xml.insert_str(
            at + "<ModelStructure>".len(),
            &format!("\n    <Outputs>\n{unknowns}    </Outputs>"),
        );
    } else {
        bail!("the target has no <ModelStructure> to list the proxy's outputs in");
    }
    Ok((xml, proxy_id))
}

/// The model description inside an .fmu.
pub fn read_description(fmu: &Path) -> Result<String> {
    fmi2_export::docs::read_description(fmu).map_err(anyhow::Error::msg)
}

/// The proxy archive of `target` (an .fmu), with the proxy library's bytes per platform.
pub fn proxy_archive(
    target: &Path,
    binaries: Vec<(fmi2_export::bundle::Platform, Vec<u8>)>,
    endpoint: &ProxyEndpoint,
) -> Result<FmuArchive> {
    let (xml, id) = proxy_description(&read_description(target)?, endpoint)
        .with_context(|| format!("making the proxy of {}", target.display()))?;
    let mut json = serde_json::json!({
        "connect": endpoint.connect, "server": endpoint.server, "prefix": endpoint.prefix});
    if !endpoint.secure.is_empty() {
        json["secure"] = endpoint.secure.clone().into();
    }
    let json = serde_json::to_vec_pretty(&json)?;
    let rows: String = VARIABLES
        .iter()
        .map(|v| {
            format!(
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
                v.name,
                v.causality,
                escape(v.start),
                escape(v.description)
            )
        })
        .collect();
    let documentation = format!(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{id}</title></head><body>\n<h1>{id}</h1>\n<p>Proxy of <code>{}</code>: every communication step is one request to an armc bridge server over Eclipse Zenoh (see the armc README, Bridge). It connects at fmi2Instantiate to the endpoint in resources/bridge.json (connect, server, prefix, secure) or ARMC_BRIDGE_CONNECT, ARMC_BRIDGE_SERVER, ARMC_BRIDGE_PREFIX, ARMC_BRIDGE_SECURE.</p>\n<table><tr><th>variable</th><th>causality</th><th>start</th><th>description</th></tr>\n{rows}</table>\n</body></html>\n",
        id.trim_end_matches("_proxy")
    );
    Ok(FmuArchive {
        model_identifier: id,
        model_description: xml.clone(),
        binaries,
        // The proxy reads its own description from resources/ only: an importer may
        // unpack nothing else (FMPy unpacks binaries/ and resources/).
        resources: vec![
            ("bridge.json".into(), json),
            ("modelDescription.xml".into(), xml.clone().into_bytes()),
        ],
        documentation,
    })
}
