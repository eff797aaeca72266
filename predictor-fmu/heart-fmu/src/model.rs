//! A heart-motion record as an FMU (`armc_heart`): it plays a `t,x,y,z[,channels]`
//! CSV at any constant rate as the POI signal and up to [`MAX_AUX`] further channels,
//! so co-simulation tools (and the SSP in models/) can run the loop without our
//! scripts.

use fmi2_export::per_component;
use fmi2_export::variable::indexed_name as name;
use fmi2_export::{Context, DefaultExperiment, Log, Model, StepOutcome, Variable};
use predictor::heart::end::{AtEnd, DEFAULT_CROSSFADE};
use predictor::heart::HeartData;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

/// Further channels the FMU outputs (`aux[1..16]`); a record with more is refused.
pub const MAX_AUX: usize = 16;

/// The model: the record (read at initialization) and the current output.
#[derive(Clone, Serialize, Deserialize)]
pub struct HeartSourceFmu {
    pub data_file: String,
    /// Rate the record is brought to before it is played, Hz (Lanczos interpolation).
    pub rate: f64,
    /// Past the record's end: 0 hold, 1 loop, 2 stop (see [`AtEnd`]).
    pub at_end: i32,
    pub crossfade: f64,
    #[serde(with = "fmu_state::live")]
    pub poi: [f64; 3],
    #[serde(with = "fmu_state::live")]
    pub aux: [f64; MAX_AUX],
    pub aux_names: String,
    #[serde(with = "fmu_state::local")]
    resource_dir: Option<PathBuf>,
    #[serde(with = "fmu_state::local")]
    path: PathBuf,
    /// Whether playing past the record's last sample was logged (once per run).
    #[serde(default, with = "fmu_state::live")]
    past_end_logged: bool,
    /// One immutable copy per record and rate, shared by every instance that plays it.
    #[serde(skip)]
    data: Option<Arc<HeartData>>,
}

impl HeartSourceFmu {
    fn data(&mut self) -> Result<Arc<HeartData>, String> {
        if let Some(d) = &self.data {
            return Ok(d.clone());
        }
        let d = HeartData::shared_at_rate(&self.path, self.rate).map_err(|e| e.to_string())?;
        if d.channel_count() > MAX_AUX {
            return Err(format!(
                "{}: {} further channels, the FMU outputs at most {MAX_AUX} (aux[1..{MAX_AUX}])",
                self.path.display(),
                d.channel_count()
            ));
        }
        self.data = Some(d.clone());
        Ok(d)
    }

    fn end(&self) -> AtEnd {
        AtEnd::from_code(self.at_end).unwrap_or(AtEnd::Hold)
    }

    /// Outputs at time `t`; false past the end of a stopped record.
    fn play(&mut self, d: &HeartData, t: f64) -> bool {
        let (end, fade) = (self.end(), self.crossfade);
        let Some(p) = d.at_extended(t, end, fade) else {
            return false;
        };
        self.poi = p;
        let n = d.channel_count();
        d.channels_at_extended(t, end, fade, &mut self.aux[..n]);
        true
    }
}

/// The heart FMU's value references, one namespace per FMI 2.0 type (a value
/// reference names a variable within its type). A vector's constant is its first
/// element's; element i (from 0) is that plus i.
pub mod vr {
    /// Real variables.
    pub mod real {
        /// `poi[1]`.
        pub const POI: u32 = 0;
        /// `aux[1]`; `aux[k + 1]` is `AUX + k`.
        pub const AUX: u32 = 10;
        /// `rate`.
        pub const RATE: u32 = 100;
        /// `crossfade`.
        pub const CROSSFADE: u32 = 101;
    }
    /// Integer variables.
    pub mod integer {
        /// `at_end`.
        pub const AT_END: u32 = 100;
    }
    /// String variables.
    pub mod string {
        /// `data_file`.
        pub const DATA_FILE: u32 = 0;
        /// `aux_names`.
        pub const AUX_NAMES: u32 = 1;
    }
}

macro_rules! aux_outputs {
    ($t:ident; $($k:literal)*) => {
        $(
            $t.push(Variable::real_output(
                Box::leak(format!("aux[{}]", $k + 1).into_boxed_str()),
                vr::real::AUX + $k,
                "Further channel of the record, in the order of aux_names (its own unit)",
                |m: &HeartSourceFmu| m.aux[$k])
                .nan_means("missing in the record, or a channel it does not have"));
        )*
    };
}

fn table() -> Vec<Variable<HeartSourceFmu>> {
    type V = Variable<HeartSourceFmu>;
    let mut t: Vec<V> = Vec::new();
    per_component!(t, I, n => V::real_output(
        name("poi", n), vr::real::POI + I as u32, "POI position from the record",
        |m| m.poi[I]).unit("mm").nan_means("a dropout in the record"));
    aux_outputs!(t; 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15);
    t.push(V::string_output(
        "aux_names",
        vr::string::AUX_NAMES,
        "Names of the record's further channels (its CSV header after t,x,y,z), comma separated: aux[1], aux[2], ...",
        |m| &m.aux_names,
    ));
    t.push(V::string_parameter(
        "data_file",
        vr::string::DATA_FILE,
        "Record to play (t,x,y,z[,channels] CSV at any constant rate); empty: the default record in resources/",
        "",
        |m| &m.data_file,
        |m, v| m.data_file = v.to_string(),
    ));
    t.push(
        V::real_parameter(
            "rate",
            vr::real::RATE,
            "Rate the record is brought to by Lanczos (a = 8) interpolation before it is played (linear between those samples)",
            2000.0,
            |m| m.rate,
            |m, v| m.rate = v,
        )
        .unit("Hz")
        .range(1.0, 1e5),
    );
    t.push(
        V::integer_parameter(
            "at_end",
            vr::integer::AT_END,
            "Past the record's last sample: 0 hold it (a warning, once), 1 loop the record (crossfaded), 2 stop (fmi2Terminated)",
            0,
            |m| m.at_end,
            |m, v| m.at_end = v,
        )
        .int_range(0, 2),
    );
    t.push(
        V::real_parameter(
            "crossfade",
            vr::real::CROSSFADE,
            "Crossfade of a looped record (at_end = 1): its last crossfade seconds blend into its start",
            DEFAULT_CROSSFADE,
            |m| m.crossfade,
            |m, v| m.crossfade = v,
        )
        .unit("s")
        .range(0.0, 10.0),
    );
    t
}

impl Model for HeartSourceFmu {
    const MODEL_IDENTIFIER: &'static str = "armc_heart";
    const MODEL_NAME: &'static str = "ARMC heart-motion record";
    const DESCRIPTION: &'static str =
        "Plays a t,x,y,z heart-motion record (s, mm) at any constant rate, with its further channels, as the POI signal.";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    /// The bundled record's length (models/heart_default.csv, 60 s), which it plays
    /// when `data_file` is not set; another record's length is known only once set.
    const DEFAULT_EXPERIMENT: DefaultExperiment = DefaultExperiment {
        start_time: 0.0,
        stop_time: 60.0,
        step_size: 0.0005,
    };

    fn variables() -> &'static [Variable<Self>] {
        static TABLE: OnceLock<Vec<Variable<HeartSourceFmu>>> = OnceLock::new();
        TABLE.get_or_init(table)
    }

    fn new(ctx: &Context) -> Result<Self, String> {
        Ok(HeartSourceFmu {
            data_file: String::new(),
            rate: 2000.0,
            at_end: 0,
            crossfade: DEFAULT_CROSSFADE,
            poi: [0.0; 3],
            aux: [f64::NAN; MAX_AUX],
            aux_names: String::new(),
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
                "no record to play: fmi2Instantiate gave no fmuResourceLocation \
                 that is a file URI (where the \
                 default record ships), so set data_file"
                    .into(),
            );
        };
        self.data = None;
        self.past_end_logged = false;
        let d = self.data()?;
        self.aux = [f64::NAN; MAX_AUX];
        self.aux_names = d.channel_names.join(",");
        if !self.play(&d, start_time) {
            return Err(format!(
                "start time {start_time} s is past the record's end ({} s) and at_end = 2 (stop)",
                d.t[d.len() - 1]
            ));
        }
        log.event(&format!(
            "playing {} ({} samples at {} Hz, {} further channels; past its end: {})",
            self.path.display(),
            d.len(),
            d.sample_rate,
            d.channel_count(),
            self.end().name()
        ));
        Ok(())
    }

    fn do_step(&mut self, t: f64, h: f64, log: &dyn Log) -> Result<StepOutcome, String> {
        let d = self.data()?;
        let end = d.t[d.len() - 1];
        if t + h > end && !self.past_end_logged {
            self.past_end_logged = true;
            let what = match self.end() {
                AtEnd::Hold => "holding that sample",
                AtEnd::Loop => "playing it again (crossfaded)",
                AtEnd::Stop => "stopping (fmi2Terminated)",
            };
            log.warning(&format!(
                "t = {} s is past the record's last sample at {end} s: {what}",
                t + h
            ));
        }
        if !self.play(&d, t + h) {
            return Ok(StepOutcome::Terminate);
        }
        Ok(StepOutcome::Complete)
    }

    fn resources() -> Vec<(String, Vec<u8>)> {
        predictor::heart::default_record_resource()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fmi2_export::instance::Instance;
    use fmi2_export::tamper::{self, Scenario};

    fn vr(name: &str) -> u32 {
        HeartSourceFmu::variables()
            .iter()
            .find(|v| v.name == name)
            .map(|v| v.vr)
            .unwrap()
    }

    #[test]
    fn table_passes_the_fmi_rules() {
        if let Err(p) = fmi2_export::description::check::<super::HeartSourceFmu>() {
            panic!("{p:#?}");
        }
    }

    #[test]
    fn tampered_states_are_refused_or_keep_working() {
        tamper::in_child(
            module_path!(),
            "tampered_states_are_refused_or_keep_working",
            600,
            || {
                let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
                tamper::run(&Scenario {
                    resource_dir: Some(models),
                    // The phantom record: further channels, and its end inside the run.
                    setup: |i: &mut Instance<HeartSourceFmu>| {
                        let f = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                            .join("../../models/phantom_25hz.csv");
                        i.set_string(&[vr("data_file")], &[f.display().to_string()])?;
                        i.set(&[vr("crossfade")], &[1.0])?;
                        i.set(&[vr("at_end")], &[1])
                    },
                    inputs: |_, _| Ok(()),
                    step: 0.01,
                    steps_before: 2990,
                    steps_after: 40,
                })
            },
        );
    }
}
