//! The bundled plant FMU through a second, independent importer: the `fmi` crate
//! (rust-fmi). Needs `target/fmu/phantom_plant.fmu` (`cargo run --release -- bundle`).

use armc::plant_sim::{self, Fmu, Plant, Scenario};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common};
use fmi::traits::{FmiImport, FmiStatus};
use nalgebra::Vector3;
use std::path::PathBuf;

fn plant_fmu() -> PathBuf {
    let p = armc::fmus::fmu_path("phantom_plant");
    assert!(
        p.exists(),
        "{} is missing: run `cargo run --release -- bundle` first",
        p.display()
    );
    p
}

fn short() -> Scenario {
    Scenario {
        duration: 2.0,
        ..Scenario::default()
    }
}

#[test]
fn the_fmi_crate_reads_our_model_description() {
    let import: Fmi2Import = fmi::import::from_path(plant_fmu()).unwrap();
    let md = import.model_description();
    assert_eq!(md.fmi_version, "2.0");
    assert_eq!(md.model_name, "PHANToM Premium 1.5A");
    let cs = md.co_simulation.as_ref().expect("CoSimulation element");
    assert_eq!(cs.model_identifier, "phantom_plant");
    // The GUID the bundler wrote is the one the binary itself answers to.
    let lib = armc::fmus::library_path("phantom_plant");
    let files = armc::fmus::model_files(&lib).unwrap();
    let xml = String::from_utf8(files[0].1.clone()).unwrap();
    assert!(
        xml.contains(&format!("guid=\"{}\"", md.guid)),
        "{}",
        md.guid
    );
}

#[test]
fn closed_loop_through_the_fmu_equals_the_library_bit_for_bit() {
    let s = short();
    let mut fmu = Fmu::load(&plant_fmu(), 0.0).unwrap();
    let a = plant_sim::run(&mut fmu, &s, true).unwrap();
    let b = plant_sim::run(&mut plant_sim::direct_default(), &s, true).unwrap();
    assert_eq!(a.steps, 4000);
    assert_eq!(a.trace, b.trace);
    // The controller does track: the joint error stays well under the 0.2-0.3 rad swing.
    assert!(a.rms_joint_error < 0.1, "{}", a.rms_joint_error);
}

#[test]
fn fmu_state_round_trip_through_the_fmi_crate() {
    let mut fmu = Fmu::load(&plant_fmu(), 0.0).unwrap();
    let h = 0.0005;
    let tau = Vector3::new(0.02, -0.05, 0.01);
    let mut t = 0.0;
    for _ in 0..500 {
        fmu.step(&tau, t, h).unwrap();
        t += h;
    }
    let saved = fmu.inst.get_fmu_state().unwrap();
    let blob = fmu.inst.serialize_fmu_state(&saved).unwrap();
    let mut first = Vec::new();
    let t0 = t;
    for _ in 0..500 {
        fmu.step(&tau, t, h).unwrap();
        t += h;
        first.push(fmu.read().unwrap());
    }
    for restore in 0..2 {
        if restore == 0 {
            fmu.inst.set_fmu_state(&saved).ok().unwrap();
        } else {
            let s = fmu.inst.deserialize_fmu_state(&blob).unwrap();
            fmu.inst.set_fmu_state(&s).ok().unwrap();
        }
        let mut again = Vec::new();
        let mut t = t0;
        for _ in 0..500 {
            fmu.step(&tau, t, h).unwrap();
            t += h;
            again.push(fmu.read().unwrap());
        }
        assert_eq!(first, again, "restore #{restore}");
    }
}

#[test]
fn bad_calls_are_errors_not_crashes() {
    let import: Fmi2Import = fmi::import::from_path(plant_fmu()).unwrap();
    // Value references by name, from the description (none written here as a number).
    let vr = |name: &str| {
        import
            .model_description()
            .model_variables
            .variables
            .iter()
            .find(|v| v.name == name)
            .map(|v| v.value_reference)
            .unwrap_or_else(|| panic!("no variable {name}"))
    };
    let mut inst = import.instantiate_cs("bad", false, false).unwrap();
    assert!(
        inst.do_step(0.0, 0.0005, true).is_err(),
        "doStep before initialization"
    );
    Common::setup_experiment(&mut inst, None, 0.0, None).unwrap();
    Common::enter_initialization_mode(&mut inst).unwrap();
    assert!(
        inst.set_real(&[vr("gravity")], &[-1.0]).is_err(),
        "gravity < 0"
    );
    Common::exit_initialization_mode(&mut inst).unwrap();
    assert!(
        inst.set_real(&[vr("tau[1]")], &[f64::NAN]).is_err(),
        "NaN torque"
    );
    assert!(inst.do_step(0.0, -1.0, true).is_err(), "negative step");
}
