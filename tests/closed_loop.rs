//! The closed loop through both bundled FMUs (fmi crate master): the ordering the
//! physics implies on the default record. Needs `cargo run --release -- bundle`.

use armc::simulate::{run_loop, run_loop_with, LoopOptions};
use predictor::heart::HeartData;
use std::path::PathBuf;

#[test]
fn exact_reference_beats_prediction_beats_none() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let data_path = root.join("models/heart_default.csv");
    let data = HeartData::read_csv(&data_path).unwrap();
    let plant = armc::fmus::fmu_path("phantom_plant");
    let ctrl = armc::fmus::fmu_path("armc_controller");
    assert!(
        plant.exists() && ctrl.exists(),
        "run `cargo run --release -- bundle` first"
    );
    let run = |r: &str| run_loop(&plant, &ctrl, &data, &data_path, r, 4.0, 10.0).unwrap();
    let (exact, rls, none) = (run("exact"), run("rls-correlated"), run("none"));
    assert!(
        exact.rms_mm < rls.rms_mm && rls.rms_mm < none.rms_mm,
        "{exact:?} {rls:?} {none:?}"
    );
    assert_eq!(exact.steps, 20_000);
    // A stiff loop (effort 1e-11, about 90 Hz) with the exact future sits at the sensor
    // noise floor (0.07 mm per axis: 0.121 mm); measured 0.120 mm.
    let stiff = LoopOptions {
        params: vec![("effort".into(), "1e-11".into())],
        ..LoopOptions::default()
    };
    let ideal = run_loop_with(&plant, &ctrl, &data, &data_path, "exact", 4.0, 10.0, stiff).unwrap();
    assert!(ideal.rms_mm < 0.13, "{ideal:?}");
    assert!(ideal.rms_mm < exact.rms_mm, "{ideal:?} {exact:?}");
}
