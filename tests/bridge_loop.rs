//! The controller FMU behind the Zenoh bridge, loaded through its proxy FMU by the
//! Rust master (fmi crate), against a server on 127.0.0.1 started here. One test, in
//! order, because the proxies find their server through process-wide environment
//! variables. Needs `cargo run --release -- bundle`.

use armc::remote::LocalServer;
use armc::simulate::{run_loop_with, LoopOptions};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common};
use predictor::heart::HeartData;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn fmu(id: &str) -> PathBuf {
    let p = armc::fmus::fmu_path(id);
    assert!(
        p.exists(),
        "run `cargo run --release -- bundle` first ({id})"
    );
    p
}

fn set_env(endpoint: &str, server: &str) {
    std::env::set_var("ARMC_BRIDGE_CONNECT", endpoint);
    std::env::set_var("ARMC_BRIDGE_SERVER", server);
}

#[test]
fn the_remote_controller_is_the_local_one_and_faults_are_errors() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let data_path = root.join("models/heart_default.csv");
    let models = root.join("models").canonicalize().unwrap();
    let data = HeartData::read_csv(&data_path).unwrap();
    let (plant, ctrl, proxy) = (
        fmu("phantom_plant"),
        fmu("armc_controller"),
        fmu("armc_controller_proxy"),
    );
    let import: Fmi2Import = fmi::import::from_path(&proxy).unwrap();

    // 1. No server: fmi2Instantiate fails at once (client mode does not retry).
    let port = armc::remote::free_port().unwrap();
    set_env(&format!("tcp/127.0.0.1:{port}"), "armc");
    let t0 = Instant::now();
    assert!(import.instantiate_cs("absent", false, false).is_err());
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());

    // 2. A server hosting another FMU: the GUID check refuses it at instantiate.
    let wrong = LocalServer::start(&plant, "armc", None).unwrap();
    set_env(&wrong.endpoint, &wrong.name);
    assert!(import.instantiate_cs("foreign", false, false).is_err());
    wrong.server.stop().unwrap();

    // 3. Lock-step: the remote run is the local run, step for step, bit for bit.
    let srv = LocalServer::start(&ctrl, "armc", Some(&models)).unwrap();
    set_env(&srv.endpoint, &srv.name);
    let trace = LoopOptions {
        trace: true,
        ..LoopOptions::default()
    };
    let run = |f: &PathBuf, opt: LoopOptions| {
        run_loop_with(
            &plant,
            f,
            &data,
            &data_path,
            "rls-correlated",
            0.5,
            2.0,
            opt,
        )
        .unwrap()
    };
    let local = run(&ctrl, trace.clone());
    let remote = run(&proxy, trace.clone());
    assert_eq!(local.steps, 4000);
    assert_eq!(local.trace.len(), remote.trace.len());
    // Every step's error, tip, torques and prediction, to the bit.
    let bits = |r: &armc::simulate::TraceRow| -> Vec<u64> {
        std::iter::once(r.error)
            .chain(r.tip)
            .chain(r.tau)
            .chain(r.predicted)
            .map(f64::to_bits)
            .collect()
    };
    for (a, b) in local.trace.iter().zip(&remote.trace) {
        assert_eq!(bits(a), bits(b), "t = {}: {a:?} vs {b:?}", a.t);
    }
    // The emulated link with a zero delay is lock-step too; with 20 ms it is not.
    let link = |delay: &str| LoopOptions {
        params: vec![
            ("bridge.mode".into(), "1".into()),
            ("bridge.delay".into(), delay.into()),
        ],
        ..trace.clone()
    };
    let zero = run(&proxy, link("0"));
    assert_eq!(zero.rms_mm.to_bits(), local.rms_mm.to_bits());
    // 20 ms round trip, 4 s: uncompensated the loop goes unstable (the arm ends on
    // its stops, hundreds of mm off); with the controller planning for the delay
    // (latency = 20 ms, plan played by age) it tracks. Measured over 4 s: 145 mm and
    // 0.66 mm (`armc latency`).
    let run4 = |opt: LoopOptions| {
        run_loop_with(
            &plant,
            &proxy,
            &data,
            &data_path,
            "rls-correlated",
            2.0,
            4.0,
            opt,
        )
        .unwrap()
    };
    let late = run4(link("0.02"));
    let mut predict = link("0.02");
    predict
        .params
        .push(("bridge.compensate".into(), "1".into()));
    predict.params.push(("latency".into(), "0.02".into()));
    let predicted = run4(predict);
    assert!(late.rms_mm > 10.0, "{late:?}");
    assert!(predicted.rms_mm < 1.0, "{predicted:?}");

    // 4. The server stops mid-run: the next doStep is an error within the timeout,
    // not a hang; a new server and a new instance then run.
    let mut inst = import.instantiate_cs("killed", false, false).unwrap();
    Common::setup_experiment(&mut inst, None, 0.0, None).unwrap();
    Common::enter_initialization_mode(&mut inst).unwrap();
    let timeout = bridge::proxy_spec::TIMEOUT;
    inst.set_real(&[timeout], &[0.5]).unwrap();
    Common::exit_initialization_mode(&mut inst).unwrap();
    for k in 0..10 {
        inst.do_step(k as f64 * 5e-4, 5e-4, true).unwrap();
    }
    srv.server.stop().unwrap();
    let t0 = Instant::now();
    assert!(inst.do_step(10.0 * 5e-4, 5e-4, true).is_err());
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    drop(inst);

    // 4b. In real time the same loss is not an error: the outputs hold (the safe
    // fallback) and the counters report it.
    let rt = LocalServer::start(&ctrl, "armc", Some(&models)).unwrap();
    set_env(&rt.endpoint, &rt.name);
    let mut inst = import.instantiate_cs("realtime", false, false).unwrap();
    Common::setup_experiment(&mut inst, None, 0.0, None).unwrap();
    Common::enter_initialization_mode(&mut inst).unwrap();
    inst.set_integer(&[bridge::proxy_spec::MODE], &[2]).unwrap();
    Common::exit_initialization_mode(&mut inst).unwrap();
    for k in 0..20 {
        inst.do_step(k as f64 * 5e-4, 5e-4, true).unwrap();
        std::thread::sleep(Duration::from_micros(500));
    }
    rt.server.stop().unwrap();
    let mut before = [0; 2];
    inst.get_integer(
        &[bridge::proxy_spec::HELD, bridge::proxy_spec::LOST],
        &mut before,
    )
    .unwrap();
    for k in 20..60 {
        inst.do_step(k as f64 * 5e-4, 5e-4, true).unwrap();
    }
    let mut after = [0; 2];
    inst.get_integer(
        &[bridge::proxy_spec::HELD, bridge::proxy_spec::LOST],
        &mut after,
    )
    .unwrap();
    assert!(after[0] >= before[0] + 39, "held {before:?} -> {after:?}");
    assert!(after[1] > before[1], "lost {before:?} -> {after:?}");
    drop(inst);
    let again = LocalServer::start(&ctrl, "armc", Some(&models)).unwrap();
    set_env(&again.endpoint, &again.name);
    let after = run(&proxy, LoopOptions::default());
    assert_eq!(after.rms_mm.to_bits(), local.rms_mm.to_bits());
    again.server.stop().unwrap();

    // 5. A hung remote FMU (the server stalls 1.5 s in each step) does not hang the
    // master: with bridge.timeout 0.3 s the step is an error well before the stall ends.
    let hung =
        LocalServer::start_with(&ctrl, "armc", Some(&models), Duration::from_millis(1500)).unwrap();
    set_env(&hung.endpoint, &hung.name);
    let mut inst = import.instantiate_cs("hung", false, false).unwrap();
    Common::setup_experiment(&mut inst, None, 0.0, None).unwrap();
    Common::enter_initialization_mode(&mut inst).unwrap();
    inst.set_real(&[timeout], &[0.3]).unwrap();
    Common::exit_initialization_mode(&mut inst).unwrap();
    let t0 = Instant::now();
    assert!(inst.do_step(0.0, 5e-4, true).is_err());
    assert!(
        t0.elapsed() < Duration::from_millis(1400),
        "{:?}",
        t0.elapsed()
    );
    drop(inst);
    hung.server.stop().unwrap();

    // 6. Free releases everything: after a warm-up, ten more instances made and freed
    // leave no thread and no socket behind (zenoh's shared runtime stays, once).
    let srv = LocalServer::start(&ctrl, "armc", Some(&models)).unwrap();
    set_env(&srv.endpoint, &srv.name);
    let count = |dir: &str| std::fs::read_dir(dir).map(|d| d.count()).unwrap_or(0);
    let cycle = |n: usize| {
        for i in 0..n {
            let mut inst = import
                .instantiate_cs(&format!("c{i}"), false, false)
                .unwrap();
            Common::setup_experiment(&mut inst, None, 0.0, None).unwrap();
            Common::enter_initialization_mode(&mut inst).unwrap();
            Common::exit_initialization_mode(&mut inst).unwrap();
            inst.do_step(0.0, 5e-4, true).unwrap();
            Common::terminate(&mut inst).unwrap();
        }
    };
    cycle(2);
    std::thread::sleep(Duration::from_millis(300));
    let (threads, fds) = (count("/proc/self/task"), count("/proc/self/fd"));
    cycle(10);
    std::thread::sleep(Duration::from_millis(300));
    let (threads2, fds2) = (count("/proc/self/task"), count("/proc/self/fd"));
    assert!(threads2 <= threads + 2, "threads {threads} -> {threads2}");
    assert!(fds2 <= fds + 2, "fds {fds} -> {fds2}");
    srv.server.stop().unwrap();
}
