//! The closed loop through both bundled FMUs (fmi crate master): the ordering the
//! physics implies on the default record. Needs `cargo run --release -- bundle`.

use armc::simulate::run_loop;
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
    // Measured (10 s, after 4 s): exact 0.120, rls-correlated 0.217, none 0.280 mm.
    // The exact reference sits at the sensor-noise floor (0.07 mm per axis: 0.12 mm).
    assert!(exact.rms_mm < 0.15, "{exact:?}");
    assert!(
        exact.rms_mm < rls.rms_mm && rls.rms_mm < none.rms_mm,
        "{exact:?} {rls:?} {none:?}"
    );
    assert_eq!(exact.steps, 20_000);
}
