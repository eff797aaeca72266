//! Lock-step round trip of the bridge on loopback against a raw zenoh query/reply of
//! the same payload sizes, measured in the same run, interleaved in blocks so both see
//! the same machine. `cargo bench -p bridge --bench roundtrip` (needs `armc bundle`).
//! Prints median, 99th percentile and mean per exchange.

use bridge::client::{Client, ClientOptions};
use bridge::server::{self, ServerOptions};
use bridge::session::{open_session, Mode, SessionOptions};
use bridge::wire::{Gets, Sets};
use fmi::fmi2::schema::Fmi2ModelDescription;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::{Duration, Instant};
use zenoh::Wait;

fn free_endpoint() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let fmu = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/fmu/armc_controller.fmu");
    assert!(fmu.exists(), "run `cargo run --release -- bundle` first");
    let md_text = fmi2_export::docs::read_description(&fmu).unwrap();
    let md = Fmi2ModelDescription::from_str(&md_text).unwrap();
    let vr = |n: &str| {
        md.model_variables
            .variables
            .iter()
            .find(|v| v.name == n)
            .unwrap()
            .value_reference
    };
    let outputs: Vec<u32> = md
        .model_variables
        .variables
        .iter()
        .filter(|v| {
            v.causality == fmi::fmi2::schema::Causality::Output
                && matches!(v.elem, fmi::fmi2::schema::ScalarVariableElement::Real(_))
        })
        .map(|v| v.value_reference)
        .collect();

    let bridge_ep = free_endpoint();
    let srv = server::start(ServerOptions::new(
        fmu.clone(),
        "bench",
        SessionOptions {
            listen: vec![bridge_ep.clone()],
            ..SessionOptions::default()
        },
    ))
    .unwrap();
    let mut c = Client::connect(
        &ClientOptions {
            session: SessionOptions {
                mode: Mode::Client,
                connect: vec![bridge_ep],
                ..SessionOptions::default()
            },
            server: "bench".into(),
            timeout: 2.0,
        },
        &srv.guid,
    )
    .unwrap();
    let get = Gets {
        real: outputs.clone(),
        ..Gets::default()
    };
    c.open(
        "bench",
        0.0,
        None,
        Sets {
            real: vec![(vr("step"), 5e-4)],
            ..Sets::default()
        },
        get.clone(),
    )
    .unwrap();
    let inputs: Vec<u32> = [
        "poi[1]", "poi[2]", "poi[3]", "q[1]", "q[2]", "q[3]", "qd[1]", "qd[2]", "qd[3]",
    ]
    .iter()
    .map(|n| vr(n))
    .collect();
    let sets = |k: usize| Sets {
        real: inputs
            .iter()
            .enumerate()
            .map(|(i, &r)| (r, if i < 3 { (k as f64 * 1e-3).sin() } else { 0.0 }))
            .collect(),
        ..Sets::default()
    };
    // Frame sizes of one step, for the raw exchange.
    let req_len = bridge::wire::encode(
        &bridge::wire::Envelope {
            version: bridge::wire::VERSION,
            guid: srv.guid.clone(),
            instance: c.instance().to_string(),
            token: c.token().to_string(),
            seq: 1000,
            body: bridge::wire::Request::Step {
                sets: sets(1),
                t: 0.5,
                h: 5e-4,
                get: get.clone(),
            },
        },
        bridge::wire::Encoding::Postcard,
    )
    .len();
    let rep_len = bridge::wire::encode(
        &bridge::wire::Envelope {
            version: bridge::wire::VERSION,
            guid: srv.guid.clone(),
            instance: c.instance().to_string(),
            token: String::new(),
            seq: 1000,
            body: bridge::wire::Reply::Stepped(bridge::wire::Values {
                real: vec![0.5; outputs.len()],
                ..bridge::wire::Values::default()
            }),
        },
        bridge::wire::Encoding::Postcard,
    )
    .len();

    // A raw zenoh queryable answering a fixed payload, on its own peer session.
    let raw_ep = free_endpoint();
    let raw_srv = open_session(&SessionOptions {
        listen: vec![raw_ep.clone()],
        ..SessionOptions::default()
    })
    .unwrap();
    let q = raw_srv.declare_queryable("raw/echo").wait().unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop2 = stop.clone();
    let echo = std::thread::spawn(move || {
        let answer = vec![7u8; rep_len];
        while !stop2.load(std::sync::atomic::Ordering::SeqCst) {
            if let Ok(Some(query)) = q.recv_timeout(Duration::from_millis(50)) {
                query
                    .reply(query.key_expr().clone(), answer.clone())
                    .wait()
                    .unwrap();
            }
        }
    });
    let raw_cli = open_session(&SessionOptions {
        mode: Mode::Client,
        connect: vec![raw_ep],
        ..SessionOptions::default()
    })
    .unwrap();
    let payload = vec![3u8; req_len];

    let (blocks, per) = (10, 1000);
    let raw_q = raw_cli
        .declare_querier("raw/echo")
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap();
    let (mut tb, mut tr, mut tq, mut tt) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let tau_only = Gets {
        real: ["tau[1]", "tau[2]", "tau[3]"]
            .iter()
            .map(|n| vr(n))
            .collect(),
        ..Gets::default()
    };
    let mut k = 0usize;
    for _ in 0..blocks {
        for _ in 0..per {
            let t0 = Instant::now();
            c.step(sets(k), k as f64 * 5e-4, 5e-4, get.clone()).unwrap();
            tb.push(t0.elapsed().as_secs_f64() * 1e6);
            k += 1;
        }
        for _ in 0..per {
            let t0 = Instant::now();
            let r = raw_cli
                .get("raw/echo")
                .payload(payload.clone())
                .timeout(Duration::from_secs(2))
                .wait()
                .unwrap();
            let rep = r.recv().unwrap();
            assert!(rep.result().is_ok());
            tr.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        for _ in 0..per {
            let t0 = Instant::now();
            c.step(sets(k), k as f64 * 5e-4, 5e-4, tau_only.clone())
                .unwrap();
            tt.push(t0.elapsed().as_secs_f64() * 1e6);
            k += 1;
        }
        for _ in 0..per {
            let t0 = Instant::now();
            let r = raw_q.get().payload(payload.clone()).wait().unwrap();
            assert!(r.recv().unwrap().result().is_ok());
            tq.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (mb, mr, mq) = (mean(&tb), mean(&tr), mean(&tq));
    let (q50, q99) = (pct(&mut tq, 0.5), pct(&mut tq, 0.99));
    let mt = mean(&tt);
    let (t50, t99) = (pct(&mut tt, 0.5), pct(&mut tt, 0.99));
    let (b50, b99) = (pct(&mut tb, 0.5), pct(&mut tb, 0.99));
    let (r50, r99) = (pct(&mut tr, 0.5), pct(&mut tr, 0.99));
    println!(
        "loopback round trip, {} exchanges each, interleaved in {blocks} blocks; request {req_len} B, reply about {rep_len} B",
        blocks * per
    );
    println!(
        "{:<40} {:>9} {:>9} {:>9}",
        "", "p50 us", "p99 us", "mean us"
    );
    println!(
        "{:<40} {:>9.1} {:>9.1} {:>9.1}",
        "raw zenoh query/reply (session.get)", r50, r99, mr
    );
    println!(
        "{:<40} {:>9.1} {:>9.1} {:>9.1}",
        "raw zenoh query/reply (querier)", q50, q99, mq
    );
    println!(
        "{:<40} {:>9.1} {:>9.1} {:>9.1}",
        "bridge step (all 85 outputs read back)", b50, b99, mb
    );
    println!(
        "{:<40} {:>9.1} {:>9.1} {:>9.1}",
        "bridge step, reading only tau[1..3]", t50, t99, mt
    );
    println!(
        "bridge (all outputs) / raw session.get: p50 {:.2}, p99 {:.2}, mean {:.2}",
        b50 / r50,
        b99 / r99,
        mb / mr
    );
    println!(
        "bridge (all outputs) / raw querier:     p50 {:.2}, p99 {:.2}, mean {:.2}",
        b50 / q50,
        b99 / q99,
        mb / mq
    );
    println!(
        "bridge (tau only) / raw session.get:    p50 {:.2}, p99 {:.2}, mean {:.2}",
        t50 / r50,
        t99 / r99,
        mt / mr
    );
    drop(raw_q);
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    echo.join().unwrap();
    c.close().unwrap();
    c.shutdown().unwrap();
    raw_cli.close().wait().unwrap();
    raw_srv.close().wait().unwrap();
    srv.stop().unwrap();
}
