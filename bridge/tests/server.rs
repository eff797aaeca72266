//! The server on a real Zenoh session on 127.0.0.1, hosting the bundled plant FMU:
//! a client's open and steps, and every rejection path of the wire format answered
//! with an error reply (never a panic, never a value). Needs `armc bundle` first.

use bridge::client::{Client, ClientOptions};
use bridge::server::{self, ServerOptions};
use bridge::session::{open_session, Mode, SessionOptions};
use bridge::wire::{self, Encoding, Envelope, ErrorKind, Gets, Reply, Request, Sets};
use std::path::PathBuf;
use std::time::Duration;
use zenoh::Wait;

fn plant_fmu() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/fmu/phantom_plant.fmu");
    assert!(p.exists(), "run `cargo run --release -- bundle` first");
    p
}

/// Value references of `base[1..3]` in the bundled plant FMU, by name.
fn plant_vrs(base: &str) -> Vec<u32> {
    use fmi::traits::FmiImport;
    let import: fmi::fmi2::import::Fmi2Import = fmi::import::from_path(plant_fmu()).unwrap();
    let md = import.model_description();
    (1..=3)
        .map(|i| {
            let name = format!("{base}[{i}]");
            md.model_variables
                .variables
                .iter()
                .find(|v| v.name == name)
                .unwrap_or_else(|| panic!("no {name}"))
                .value_reference
        })
        .collect()
}

fn free_endpoint() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())
}

fn client_options(endpoint: &str, server: &str) -> ClientOptions {
    ClientOptions {
        session: SessionOptions {
            mode: Mode::Client,
            connect: vec![endpoint.to_string()],
            ..SessionOptions::default()
        },
        server: server.into(),
        timeout: 2.0,
    }
}

/// Send raw bytes to a key and decode the one reply.
fn raw(session: &zenoh::Session, key: &str, bytes: Vec<u8>) -> Envelope<Reply> {
    let replies = session
        .get(key)
        .payload(bytes)
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap();
    let r = replies
        .recv_timeout(Duration::from_secs(3))
        .unwrap()
        .expect("a reply");
    let bytes = r.result().expect("an ok reply").payload().to_bytes();
    wire::decode::<Reply>(&bytes).unwrap().1
}

fn kind(r: &Envelope<Reply>) -> Option<ErrorKind> {
    match &r.body {
        Reply::Error { kind, .. } => Some(*kind),
        _ => None,
    }
}

#[test]
fn serves_steps_and_refuses_what_is_wrong() {
    let endpoint = free_endpoint();
    let srv = server::start(ServerOptions {
        fmu: plant_fmu(),
        name: "test-plant".into(),
        session: SessionOptions {
            listen: vec![endpoint.clone()],
            ..SessionOptions::default()
        },
        stall: std::time::Duration::ZERO,
    })
    .unwrap();
    let guid = srv.guid.clone();
    assert_eq!(srv.model_identifier, "phantom_plant");

    // A whole initialization and a few steps, one round trip each.
    let mut c = Client::connect(&client_options(&endpoint, "test-plant"), &guid).unwrap();
    assert_eq!(c.model_identifier, "phantom_plant");
    let p_ee = plant_vrs("p_ee");
    let get = Gets {
        real: p_ee.to_vec(),
        ..Gets::default()
    };
    let v0 = c
        .open("p", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    assert_eq!(v0.real.len(), 3);
    let tau = Sets {
        real: plant_vrs("tau").into_iter().map(|vr| (vr, 0.0)).collect(),
        ..Sets::default()
    };
    let mut last = v0.real.clone();
    for k in 0..200 {
        last = c
            .step(tau.clone(), k as f64 * 5e-4, 5e-4, get.clone())
            .unwrap()
            .real;
    }
    // With no torque the arm sags under gravity: the tip moved.
    assert!(last != v0.real, "{last:?} {:?}", v0.real);
    let instance = c.instance();

    // The same client to a server name nobody serves: no reply, a clear error.
    let e = Client::connect(&client_options(&endpoint, "nobody"), &guid)
        .err()
        .expect("nobody answers");
    assert!(format!("{e:#}").contains("nobody"), "{e:#}");
    // Another FMU's GUID: refused at ping.
    let e = Client::connect(&client_options(&endpoint, "test-plant"), "{not-it}")
        .err()
        .expect("GUID mismatch");
    assert!(format!("{e:#}").contains("GUID"), "{e:#}");

    // Raw frames on a session of our own.
    let s = open_session(&SessionOptions {
        mode: Mode::Client,
        connect: vec![endpoint.clone()],
        ..SessionOptions::default()
    })
    .unwrap();
    let key = format!("armc/test-plant/{instance}");
    let env = |guid: &str, instance: u64, seq: u64| Envelope {
        version: wire::VERSION,
        guid: guid.to_string(),
        instance,
        seq,
        body: Request::Step {
            sets: Sets::default(),
            t: 0.1,
            h: 5e-4,
            get: get.clone(),
        },
    };
    let garbage = raw(&s, &key, b"GET / HTTP/1.1".to_vec());
    assert_eq!(kind(&garbage), Some(ErrorKind::Malformed));
    let mut truncated = wire::encode(&env(&guid, instance, 10_000), Encoding::Postcard);
    truncated.truncate(12);
    assert_eq!(kind(&raw(&s, &key, truncated)), Some(ErrorKind::Malformed));
    let mut v9 = env(&guid, instance, 10_001);
    v9.version = 9;
    assert_eq!(
        kind(&raw(&s, &key, wire::encode(&v9, Encoding::Postcard))),
        Some(ErrorKind::Version)
    );
    let foreign = wire::encode(&env("{other}", instance, 10_002), Encoding::Postcard);
    assert_eq!(kind(&raw(&s, &key, foreign)), Some(ErrorKind::Guid));
    // The client used sequences 1 (ping) .. 202; 5 is stale.
    let stale = wire::encode(&env(&guid, instance, 5), Encoding::Postcard);
    assert_eq!(kind(&raw(&s, &key, stale)), Some(ErrorKind::Stale));
    let ghost = wire::encode(&env(&guid, 999, 1), Encoding::Json);
    let r = raw(&s, "armc/test-plant/999", ghost);
    assert_eq!(kind(&r), Some(ErrorKind::NoInstance));
    // A refused request changed nothing: the instance steps on from where it was.
    let next = c.step(tau.clone(), 0.1, 5e-4, get.clone()).unwrap().real;
    assert!(next.iter().all(|x| x.is_finite()));
    // JSON speaks the same protocol: a valid step in JSON is answered in JSON.
    let mut json_step = env(&guid, instance, 20_000);
    if let Request::Step { t, .. } = &mut json_step.body {
        *t = 0.1005; // where the instance is now
    }
    let ok = raw(&s, &key, wire::encode(&json_step, Encoding::Json));
    assert!(matches!(ok.body, Reply::Stepped(_)), "{ok:?}");
    // The client's own next request is now stale: sequences belong to one client.
    let e = c.close().expect_err("stale");
    assert!(format!("{e:#}").contains("Stale"), "{e:#}");
    let mut close = env(&guid, instance, 20_001);
    close.body = Request::Close;
    let r = raw(&s, &key, wire::encode(&close, Encoding::Postcard));
    assert!(matches!(r.body, Reply::Closed), "{r:?}");
    // Closed: the instance is gone.
    let gone = wire::encode(&env(&guid, instance, 20_002), Encoding::Postcard);
    assert_eq!(kind(&raw(&s, &key, gone)), Some(ErrorKind::NoInstance));
    c.shutdown().unwrap();
    s.close().wait().unwrap();
    srv.stop().unwrap();
}

#[test]
fn an_absent_server_is_an_error_at_once() {
    let endpoint = free_endpoint();
    let t0 = std::time::Instant::now();
    let e = Client::connect(&client_options(&endpoint, "armc"), "{g}")
        .err()
        .expect("nothing listens there");
    // Client mode: the open fails without waiting for any timeout.
    assert!(t0.elapsed() < Duration::from_secs(10), "{:?}", t0.elapsed());
    assert!(format!("{e:#}").contains("zenoh"), "{e:#}");
}
