//! A heart-motion record as an FMU (`armc_heart`): it plays a `t,x,y,z` CSV as the POI
//! signal, so co-simulation tools (and the SSP in models/) can run the loop without
//! our scripts.

use fmi2_export::per_component;
use fmi2_export::variable::indexed_name as name;
use fmi2_export::{Context, DefaultExperiment, Log, Model, StepOutcome, Variable};
use predictor::heart::HeartData;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

/// The model: the record (read at initialization) and the current output.
#[derive(Clone, Serialize, Deserialize)]
pub struct HeartSourceFmu {
    pub data_file: String,
    pub poi: [f64; 3],
    resource_dir: Option<PathBuf>,
    path: PathBuf,
    /// Whether playing past the record's last sample was logged (once per run).
    #[serde(default)]
    past_end_logged: bool,
    /// One immutable copy per record, shared by every instance that plays it.
    #[serde(skip)]
    data: Option<Arc<HeartData>>,
}

impl HeartSourceFmu {
    fn data(&mut self) -> Result<Arc<HeartData>, String> {
        if let Some(d) = &self.data {
            return Ok(d.clone());
        }
        let d = HeartData::shared(&self.path).map_err(|e| e.to_string())?;
        self.data = Some(d.clone());
        Ok(d)
    }
}

fn table() -> Vec<Variable<HeartSourceFmu>> {
    type V = Variable<HeartSourceFmu>;
    let mut t: Vec<V> = Vec::new();
    per_component!(t, I, n => V::real_output(
        name("poi", n), I as u32, "POI position from the record",
        |m| m.poi[I]).unit("mm").nan_means("a dropout in the record"));
    t.push(V::string_parameter(
        "data_file",
        0,
        "Record to play (t,x,y,z CSV); empty: the default record in resources/",
        "",
        |m| &m.data_file,
        |m, v| m.data_file = v.to_string(),
    ));
    t
}

impl Model for HeartSourceFmu {
    const MODEL_IDENTIFIER: &'static str = "armc_heart";
    const MODEL_NAME: &'static str = "ARMC heart-motion record";
    const DESCRIPTION: &'static str =
        "Plays a t,x,y,z heart-motion record (s, mm) as the POI signal.";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const DEFAULT_EXPERIMENT: DefaultExperiment = DefaultExperiment {
        start_time: 0.0,
        stop_time: 10.0,
        step_size: 0.0005,
    };

    fn variables() -> &'static [Variable<Self>] {
        static TABLE: OnceLock<Vec<Variable<HeartSourceFmu>>> = OnceLock::new();
        TABLE.get_or_init(table)
    }

    fn new(ctx: &Context) -> Result<Self, String> {
        Ok(HeartSourceFmu {
            data_file: String::new(),
            poi: [0.0; 3],
            resource_dir: ctx.resource_dir.clone(),
            path: PathBuf::new(),
            past_end_logged: false,
            data: None,
        })
    }

    fn initialize(&mut self, start_time: f64, log: &dyn Log) -> Result<(), String> {
        self.path = if !self.data_file.is_empty() {
            PathBuf::from(&self.data_file)
        } else if let Some(dir) = &self.resource_dir {
            dir.join(predictor::heart::DEFAULT_RECORD)
        } else {
            // Resources come only from the FMU's own location, never the working folder.
            return Err(
                "no record to play: fmi2Instantiate gave no fmuResourceLocation (where the \
                 default record ships), so set data_file"
                    .into(),
            );
        };
        self.data = None;
        self.past_end_logged = false;
        let d = self.data()?;
        self.poi = d.at(start_time);
        log.event(&format!(
            "playing {} ({} samples)",
            self.path.display(),
            d.len()
        ));
        Ok(())
    }

    fn do_step(&mut self, t: f64, h: f64, log: &dyn Log) -> Result<StepOutcome, String> {
        let d = self.data()?;
        let end = d.t[d.len() - 1];
        if t + h > end && !self.past_end_logged {
            self.past_end_logged = true;
            log.warning(&format!(
                "t = {} s is past the record's last sample at {end} s: holding that sample",
                t + h
            ));
        }
        self.poi = d.at(t + h);
        Ok(StepOutcome::Complete)
    }

    fn resources() -> Vec<(String, Vec<u8>)> {
        predictor::heart::default_record_resource()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn table_passes_the_fmi_rules() {
        if let Err(p) = fmi2_export::description::check::<super::HeartSourceFmu>() {
            panic!("{p:#?}");
        }
    }
}
