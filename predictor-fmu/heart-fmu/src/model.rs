//! A heart-motion record as an FMU (`armc_heart`): it plays a `t,x,y,z` CSV as the POI
//! signal, so co-simulation tools (and the SSP in models/) can run the loop without
//! our scripts.

use predictor::heart::HeartData;
use fmi2_export::per_component;
use fmi2_export::variable::indexed_name as name;
use fmi2_export::{Context, DefaultExperiment, Log, Model, StepOutcome, Variable};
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
    #[serde(skip)]
    data: Option<Arc<HeartData>>,
}

impl HeartSourceFmu {
    fn data(&mut self) -> Result<Arc<HeartData>, String> {
        if let Some(d) = &self.data {
            return Ok(d.clone());
        }
        let d = Arc::new(HeartData::read_csv(&self.path).map_err(|e| e.to_string())?);
        self.data = Some(d.clone());
        Ok(d)
    }
}

fn table() -> Vec<Variable<HeartSourceFmu>> {
    type V = Variable<HeartSourceFmu>;
    let mut t: Vec<V> = Vec::new();
    per_component!(t, I, n => V::real_output(
        name("poi", n), I as u32, "POI position from the record (NaN during a dropout)",
        |m| m.poi[I]).unit("mm"));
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
            data: None,
        })
    }

    fn initialize(&mut self, start_time: f64, log: &dyn Log) -> Result<(), String> {
        self.path = if self.data_file.is_empty() {
            let dir = self.resource_dir.clone().unwrap_or_default();
            dir.join(predictor::heart::DEFAULT_RECORD)
        } else {
            PathBuf::from(&self.data_file)
        };
        self.data = None;
        let d = self.data()?;
        self.poi = d.at(start_time);
        log.event(&format!(
            "playing {} ({} samples)",
            self.path.display(),
            d.len()
        ));
        Ok(())
    }

    fn do_step(&mut self, t: f64, h: f64, _log: &dyn Log) -> Result<StepOutcome, String> {
        let d = self.data()?;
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
