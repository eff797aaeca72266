//! The server on a real Zenoh session on 127.0.0.1, hosting the bundled plant FMU:
//! a client's open and steps, and every rejection path of the wire format answered
//! with an error reply (never a panic, never a value); ownership, leases, limits,
//! step semantics and per-instance workers. Needs `armc bundle` first.

use bridge::catalog::Limits;
use bridge::client::{Client, ClientOptions};
use bridge::server::{self, RunningServer, ServerOptions};
use bridge::session::{open_session, Mode, SessionOptions};
use bridge::wire::{self, Encoding, Envelope, ErrorKind, Gets, Reply, Request, Sets};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::query::{ConsolidationMode, QueryTarget};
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

fn controller_fmu() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/fmu/armc_controller.fmu")
}

/// A server for `fmu` on a free port, with `tune` applied to the defaults.
fn serve(
    fmu: PathBuf,
    name: &str,
    tune: impl FnOnce(&mut ServerOptions),
) -> (RunningServer, String) {
    let endpoint = free_endpoint();
    let mut o = ServerOptions::new(
        fmu,
        name,
        SessionOptions {
            listen: vec![endpoint.clone()],
            ..SessionOptions::default()
        },
    );
    tune(&mut o);
    (server::start(o).unwrap(), endpoint)
}

fn raw_session(endpoint: &str) -> zenoh::Session {
    raw_session_as(endpoint, None)
}

/// A client session of our own, presenting a secure setup's credentials if given.
fn raw_session_as(endpoint: &str, secure: Option<&PathBuf>) -> zenoh::Session {
    open_session(&SessionOptions {
        mode: Mode::Client,
        connect: vec![endpoint.to_string()],
        secure: secure.cloned(),
        ..SessionOptions::default()
    })
    .unwrap()
}

/// A frame of this protocol version.
fn frame<B: serde::Serialize>(
    guid: &str,
    instance: &str,
    token: &str,
    seq: u64,
    body: B,
    enc: Encoding,
) -> Vec<u8> {
    wire::encode(
        &Envelope {
            version: wire::VERSION,
            guid: guid.to_string(),
            instance: instance.to_string(),
            token: token.to_string(),
            seq,
            body,
        },
        enc,
    )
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

/// Declare `key` on `m`, answering every query with a fake Pong (a server's
/// impostor). Keep the queryable for as long as it should answer.
fn impostor(m: &zenoh::Session, key: &str, guid: &str) -> zenoh::query::Queryable<()> {
    let pong = Reply::Pong {
        model_identifier: "impostor".into(),
        model_name: "impostor".into(),
    };
    let fake = frame(guid, "", "", 1, pong, Encoding::Json);
    m.declare_queryable(key)
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), fake.clone()).wait();
        })
        .wait()
        .unwrap()
}

/// Every answer to a ping on `key`, from every queryable and not consolidated (zenoh
/// by default keeps one reply per key, which would hide a second answer): the model
/// identifier of each Pong, anything else as it came. Bounded by the query's 1 s.
fn every_pong(s: &zenoh::Session, key: &str, guid: &str) -> Vec<String> {
    let ping = frame(guid, "", "", 1, Request::Ping, Encoding::Postcard);
    let mut who: Vec<String> = s
        .get(key)
        .payload(ping)
        .consolidation(ConsolidationMode::None)
        .target(QueryTarget::All)
        .timeout(Duration::from_secs(1))
        .wait()
        .unwrap()
        .iter()
        .take(10)
        .map(|r| match r.result() {
            Ok(sample) => match wire::decode::<Reply>(&sample.payload().to_bytes()) {
                Ok((_, env)) => match env.body {
                    Reply::Pong {
                        model_identifier, ..
                    } => model_identifier,
                    other => format!("{other:?}"),
                },
                Err(e) => format!("undecodable: {e}"),
            },
            Err(e) => format!("error reply: {e:?}"),
        })
        .collect();
    who.sort();
    who
}

fn kind(r: &Envelope<Reply>) -> Option<ErrorKind> {
    match &r.body {
        Reply::Error { kind, .. } => Some(*kind),
        _ => None,
    }
}

#[test]
fn serves_steps_and_refuses_what_is_wrong() {
    let (srv, endpoint) = serve(plant_fmu(), "test-plant", |_| {});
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
    let instance = c.instance().to_string();
    let token = c.token().to_string();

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

    // Raw frames on a session of our own, with the owner's token.
    let s = raw_session(&endpoint);
    let key = format!("armc/test-plant/{instance}");
    let env = |guid: &str, instance: &str, seq: u64| Envelope {
        version: wire::VERSION,
        guid: guid.to_string(),
        instance: instance.to_string(),
        token: token.clone(),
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
    let mut truncated = wire::encode(&env(&guid, &instance, 10_000), Encoding::Postcard);
    truncated.truncate(12);
    assert_eq!(kind(&raw(&s, &key, truncated)), Some(ErrorKind::Malformed));
    let mut v9 = env(&guid, &instance, 10_001);
    v9.version = 9;
    assert_eq!(
        kind(&raw(&s, &key, wire::encode(&v9, Encoding::Postcard))),
        Some(ErrorKind::Version)
    );
    let foreign = wire::encode(&env("{other}", &instance, 10_002), Encoding::Postcard);
    assert_eq!(kind(&raw(&s, &key, foreign)), Some(ErrorKind::Guid));
    // The client's steps were sequences 2 .. 201; 5 is stale.
    let stale = wire::encode(&env(&guid, &instance, 5), Encoding::Postcard);
    assert_eq!(kind(&raw(&s, &key, stale)), Some(ErrorKind::Stale));
    let nobody = "0123456789abcdef0123456789abcdef";
    let ghost = wire::encode(&env(&guid, nobody, 1), Encoding::Json);
    let r = raw(&s, &format!("armc/test-plant/{nobody}"), ghost);
    assert_eq!(kind(&r), Some(ErrorKind::NoInstance));
    // Every key under the server is answered: wrong ones with Malformed.
    for k in [
        "armc/test-plant/1/2",
        "armc/test-plant/12345",
        "armc/test-plant/lease/x",
    ] {
        let r = raw(
            &s,
            k,
            wire::encode(&env(&guid, &instance, 1), Encoding::Json),
        );
        assert_eq!(kind(&r), Some(ErrorKind::Malformed), "{k}");
    }
    // A refused request changed nothing: the instance steps on from where it was.
    let next = c.step(tau.clone(), 0.1, 5e-4, get.clone()).unwrap().real;
    assert!(next.iter().all(|x| x.is_finite()));
    // JSON speaks the same protocol: a valid step in JSON is answered in JSON.
    let mut json_step = env(&guid, &instance, 20_000);
    if let Request::Step { t, .. } = &mut json_step.body {
        *t = 0.1005; // where the instance is now
    }
    let ok = raw(&s, &key, wire::encode(&json_step, Encoding::Json));
    assert!(matches!(ok.body, Reply::Stepped(_)), "{ok:?}");
    // The owner's Close is accepted whatever its sequence.
    c.close().unwrap();
    // Closed: the instance is gone.
    let gone = wire::encode(&env(&guid, &instance, 20_002), Encoding::Postcard);
    assert_eq!(kind(&raw(&s, &key, gone)), Some(ErrorKind::NoInstance));
    c.shutdown().unwrap();
    s.close().wait().unwrap();
    srv.stop().unwrap();
}

/// Finding 1 of issue 11: ids are unguessable, and another client's step, close or
/// sequence jump is refused (Forbidden) and changes nothing.
#[test]
fn another_clients_instance_is_out_of_reach() {
    let (srv, endpoint) = serve(plant_fmu(), "own", |_| {});
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let tau = Sets {
        real: plant_vrs("tau").into_iter().map(|vr| (vr, 0.0)).collect(),
        ..Sets::default()
    };
    let mut a = Client::connect(&client_options(&endpoint, "own"), &srv.guid).unwrap();
    let mut b = Client::connect(&client_options(&endpoint, "own"), &srv.guid).unwrap();
    a.open("a", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    b.open("b", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    let (ia, ib) = (a.instance().to_string(), b.instance().to_string());
    assert_eq!(ia.len(), 32);
    assert!(ia.bytes().all(|c| c.is_ascii_hexdigit()));
    assert_ne!(ia, ib);
    // Not a counter: the ids share no long common prefix.
    let common = ia
        .bytes()
        .zip(ib.bytes())
        .take_while(|(x, y)| x == y)
        .count();
    assert!(common < 8, "{ia} {ib}");
    assert_ne!(a.token(), b.token());
    assert_ne!(a.token(), ia);

    // B, knowing A's id, tries with its own token and with none.
    let s = raw_session(&endpoint);
    let key = format!("armc/own/{ia}");
    let forged = |token: &str, seq: u64, body: Request| {
        frame(&srv.guid, &ia, token, seq, body, Encoding::Postcard)
    };
    let step = Request::Step {
        sets: tau.clone(),
        t: 0.0,
        h: 5e-4,
        get: get.clone(),
    };
    for token in [b.token(), "", "00000000000000000000000000000000"] {
        for (seq, body) in [
            (2, step.clone()),
            (u64::MAX, step.clone()),
            (3, Request::Close),
        ] {
            let r = raw(&s, &key, forged(token, seq, body));
            assert_eq!(kind(&r), Some(ErrorKind::Forbidden), "{r:?}");
        }
    }
    // A is untouched: its first step is at t = 0, and it closes.
    for k in 0..5 {
        a.step(tau.clone(), k as f64 * 5e-4, 5e-4, get.clone())
            .unwrap();
    }
    a.close().unwrap();
    b.close().unwrap();
    assert!(
        srv.stats
            .forbidden
            .load(std::sync::atomic::Ordering::Relaxed)
            >= 9
    );
    s.close().wait().unwrap();
    srv.stop().unwrap();
}

/// Finding 5: every value reference is checked before the FMU is touched; a repeated
/// sequence number is answered from the last reply without a second execution; Reset
/// brings back an instance whose doStep was refused.
#[test]
fn a_step_happens_at_most_once_and_a_refusal_changes_nothing() {
    let (srv, endpoint) = serve(plant_fmu(), "once", |_| {});
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let tau = Sets {
        real: plant_vrs("tau").into_iter().map(|vr| (vr, 0.1)).collect(),
        ..Sets::default()
    };
    let mut c = Client::connect(&client_options(&endpoint, "once"), &srv.guid).unwrap();
    c.open("c", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    // An unknown variable to read, an output to set, a NaN torque: refused, and the
    // instance is still at t = 0.
    let unknown = Gets {
        real: vec![get.real[0], 987_654],
        ..Gets::default()
    };
    let e = c.step(tau.clone(), 0.0, 5e-4, unknown).unwrap_err();
    assert!(format!("{e:#}").contains("Invalid"), "{e:#}");
    let output = Sets {
        real: vec![(get.real[0], 1.0)],
        ..Sets::default()
    };
    let e = c.step(output, 0.0, 5e-4, get.clone()).unwrap_err();
    assert!(format!("{e:#}").contains("Invalid"), "{e:#}");
    let nan = Sets {
        real: vec![(plant_vrs("tau")[0], f64::NAN)],
        ..Sets::default()
    };
    assert!(c.step(nan, 0.0, 5e-4, get.clone()).is_err());
    let first = c.step(tau.clone(), 0.0, 5e-4, get.clone()).unwrap();

    // The same request again with the same seq (a retry after a lost reply): the same
    // reply, bit for bit, and the FMU did not advance (the next step is at 1 h).
    let s = raw_session(&endpoint);
    let key = format!("armc/once/{}", c.instance());
    let step = |seq: u64, t: f64| {
        let body = Request::Step {
            sets: tau.clone(),
            t,
            h: 5e-4,
            get: get.clone(),
        };
        frame(
            &srv.guid,
            c.instance(),
            c.token(),
            seq,
            body,
            Encoding::Postcard,
        )
    };
    let second = raw(&s, &key, step(100, 5e-4));
    let Reply::Stepped(v2) = &second.body else {
        panic!("{second:?}")
    };
    for _ in 0..3 {
        let again = raw(&s, &key, step(100, 5e-4));
        assert_eq!(again, second);
    }
    // The same seq with another request: refused.
    assert_eq!(
        kind(&raw(&s, &key, step(100, 1e-3 + 1e-9))),
        Some(ErrorKind::Stale)
    );
    let third = raw(&s, &key, step(101, 1e-3));
    assert!(matches!(third.body, Reply::Stepped(_)), "{third:?}");
    assert_ne!(v2.real, first.real);

    // A doStep at the wrong time is refused by the FMU, which is then in its error
    // state; Reset on the wire brings it back to t = 0.
    let wrong = raw(&s, &key, step(102, 7.0));
    assert_eq!(kind(&wrong), Some(ErrorKind::Fmu));
    assert!(raw(&s, &key, step(103, 1.5e-3)).body != third.body);
    let reset = Request::Reset {
        start_time: 0.0,
        stop_time: None,
        sets: Sets::default(),
        get: get.clone(),
    };
    let reset = frame(
        &srv.guid,
        c.instance(),
        c.token(),
        104,
        reset,
        Encoding::Postcard,
    );
    let r = raw(&s, &key, reset);
    assert!(matches!(r.body, Reply::Reset(_)), "{r:?}");
    let replay = raw(&s, &key, step(105, 0.0));
    let Reply::Stepped(v) = &replay.body else {
        panic!("{replay:?}")
    };
    assert_eq!(
        v.real, first.real,
        "after Reset the first step is the first step again"
    );
    c.shutdown().unwrap();
    s.close().wait().unwrap();
    srv.stop().unwrap();
}

/// Findings 3, 4 and 6: instances are reclaimed (a client's session that ends, a lease
/// that runs out), counts and sizes are bounded, a NUL is refused, and the server
/// serves on.
#[test]
fn instances_are_reclaimed_and_requests_bounded() {
    let (srv, endpoint) = serve(plant_fmu(), "lim", |o| {
        o.lease = Duration::from_millis(3000);
        o.limits = Limits {
            max_instances: 3,
            max_frame: 64 * 1024,
            max_values: 100,
            max_string: 64,
        };
    });
    let guid = srv.guid.clone();
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let open = |name: &str| {
        let mut c = Client::connect(&client_options(&endpoint, "lim"), &guid).unwrap();
        let r = c.open(name, 0.0, None, Sets::default(), get.clone());
        (c, r)
    };
    let (mut a, r) = open("a");
    r.unwrap();
    let (b, r) = open("b");
    r.unwrap();
    let (_c, r) = open("c");
    r.unwrap();
    let (_d, r) = open("d");
    assert!(format!("{:#}", r.unwrap_err()).contains("Limit"));
    // B's session ends without a Close: its liveliness token goes, its instance too.
    b.shutdown().unwrap();
    let mut freed = false;
    for _ in 0..50 {
        std::thread::sleep(Duration::from_millis(20));
        let (mut e, r) = open("e");
        if r.is_ok() {
            freed = true;
            e.close().unwrap();
            break;
        }
    }
    assert!(freed, "the dead client's instance was not reclaimed");
    // Names and strings: too long, or with a NUL, refused; the server serves on.
    let (_f, r) = open(&"n".repeat(65));
    assert!(format!("{:#}", r.unwrap_err()).contains("Limit"));
    let (_g, r) = open("nul\0name");
    assert!(format!("{:#}", r.unwrap_err()).contains("Invalid"));
    // Lists longer than max_values, frames larger than max_frame: Limit.
    let many = Gets {
        real: vec![get.real[0]; 101],
        ..Gets::default()
    };
    let e = a.step(Sets::default(), 0.0, 5e-4, many).unwrap_err();
    assert!(format!("{e:#}").contains("Limit"), "{e:#}");
    let s = raw_session(&endpoint);
    let mut big = b"ARMBJ".to_vec();
    big.resize(65 * 1024, b' ');
    let r = raw(&s, &format!("armc/lim/{}", a.instance()), big);
    assert_eq!(kind(&r), Some(ErrorKind::Limit));
    a.step(Sets::default(), 0.0, 5e-4, get.clone()).unwrap();
    // The lease: an instance without a request for 3 s is freed.
    std::thread::sleep(Duration::from_millis(4500));
    let e = a
        .step(Sets::default(), 5e-4, 5e-4, get.clone())
        .unwrap_err();
    assert!(format!("{e:#}").contains("NoInstance"), "{e:#}");
    assert!(srv.stats.expired.load(std::sync::atomic::Ordering::Relaxed) >= 2);
    s.close().wait().unwrap();
    srv.stop().unwrap();
}

/// Finding 4: each instance has its own worker; a hung FMU step delays only its own
/// instance (the bystander's 40 steps all finish while the stalled one is pending).
/// A liveliness token on a wildcard (`<prefix>/<server>/lease/**`), declared by another
/// session, does not keep an instance alive once its owner's session ends: only a token
/// on the instance's exact key counts.
#[test]
fn a_wildcard_token_keeps_no_ones_instance_alive() {
    // A lease far beyond the test: only the owner's token going can free the instance.
    let (srv, endpoint) = serve(plant_fmu(), "wild", |o| o.lease = Duration::from_secs(600));
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let mut owner = Client::connect(&client_options(&endpoint, "wild"), &srv.guid).unwrap();
    owner.open("held", 0.0, None, Sets::default(), get).unwrap();
    let other = raw_session(&endpoint);
    let wildcards: Vec<_> = ["armc/wild/lease/**", "armc/wild/**", "armc/**"]
        .into_iter()
        .map(|k| other.liveliness().declare_token(k).wait().unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let before = srv.stats.expired.load(std::sync::atomic::Ordering::Relaxed);
    owner.shutdown().unwrap();
    let mut freed = false;
    for _ in 0..150 {
        std::thread::sleep(Duration::from_millis(20));
        if srv.stats.expired.load(std::sync::atomic::Ordering::Relaxed) > before {
            freed = true;
            break;
        }
    }
    assert!(
        freed,
        "a wildcard token kept the dead owner's instance alive"
    );
    drop(wildcards);
    other.close().wait().unwrap();
    srv.stop().unwrap();
}

#[test]
fn a_hung_instance_stalls_no_one_else() {
    let (srv, endpoint) = serve(plant_fmu(), "busy", |o| {
        o.stall = Duration::from_millis(2000);
        o.stall_name = Some("slow".into());
    });
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let mut opts = client_options(&endpoint, "busy");
    opts.timeout = 5.0;
    let mut slow = Client::connect(&opts, &srv.guid).unwrap();
    let mut quick = Client::connect(&opts, &srv.guid).unwrap();
    slow.open("slow", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    quick
        .open("quick", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    let pending = slow
        .send_step(Sets::default(), 0.0, 5e-4, get.clone())
        .unwrap();
    std::thread::sleep(Duration::from_millis(50));
    for k in 0..40 {
        quick
            .step(Sets::default(), k as f64 * 5e-4, 5e-4, get.clone())
            .unwrap();
    }
    assert!(
        matches!(slow.poll(&pending), bridge::client::Poll::Waiting),
        "the stalled step answered before the bystander's 40"
    );
    let mut done = false;
    for _ in 0..300 {
        std::thread::sleep(Duration::from_millis(20));
        match slow.poll(&pending) {
            bridge::client::Poll::Ready(r) => {
                r.unwrap();
                done = true;
                break;
            }
            bridge::client::Poll::Waiting => {}
            bridge::client::Poll::Gone => panic!("the stalled step's reply was lost"),
        }
    }
    assert!(done);
    srv.stop().unwrap();
}

/// The reply of a step sent without waiting, polled for at most 12 s.
fn awaited(owner: &Client, p: &bridge::client::Pending) -> anyhow::Result<bridge::wire::Values> {
    for _ in 0..600 {
        match owner.poll(p) {
            bridge::client::Poll::Ready(r) => return r,
            bridge::client::Poll::Waiting => std::thread::sleep(Duration::from_millis(20)),
            bridge::client::Poll::Gone => panic!("a reply was lost"),
        }
    }
    panic!("no reply within 12 s")
}

/// Another client's frames are refused before they are queued: 20 frames of 1 MB with
/// a wrong token, sent while the owner's step is stalled, are each answered Forbidden
/// at once (the worker is busy: it is not the one answering) and take none of the
/// owner's 16 MiB queue, so the owner's next step is not refused with Limit. The log
/// shows a client's text escaped and bounded.
#[test]
fn another_clients_frames_never_take_the_owners_queue() {
    let (srv, endpoint) = serve(plant_fmu(), "flood", |o| {
        o.stall = Duration::from_millis(3000);
        o.stall_name = Some("slow".into());
    });
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let mut opts = client_options(&endpoint, "flood");
    opts.timeout = 8.0;
    let mut owner = Client::connect(&opts, &srv.guid).unwrap();
    owner
        .open("slow", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    let id = owner.instance().to_string();
    let first = owner
        .send_step(Sets::default(), 0.0, 5e-4, get.clone())
        .unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let s = raw_session(&endpoint);
    let key = format!("armc/flood/{id}");
    let big = Request::Step {
        sets: Sets {
            string: vec![(0, "x".repeat(1_000_000))],
            ..Sets::default()
        },
        t: 5e-4,
        h: 5e-4,
        get: get.clone(),
    };
    for (k, enc) in (0..20).zip([Encoding::Postcard, Encoding::Json].into_iter().cycle()) {
        let f = frame(&srv.guid, &id, &"0".repeat(32), 2 + k, big.clone(), enc);
        assert!(f.len() > 1_000_000 && f.len() < 1 << 20);
        let r = raw(&s, &key, f);
        assert_eq!(kind(&r), Some(ErrorKind::Forbidden), "{r:?}");
        assert_eq!(r.seq, 2 + k);
    }
    assert!(
        matches!(owner.poll(&first), bridge::client::Poll::Waiting),
        "the stalled step answered before the foreign frames"
    );
    // 20 MB were sent at the owner's instance; its own next step still queues.
    let second = owner
        .send_step(Sets::default(), 5e-4, 5e-4, get.clone())
        .unwrap();
    for p in [&first, &second] {
        awaited(&owner, p).unwrap();
    }
    s.close().wait().unwrap();
    owner.close().unwrap();
    srv.stop().unwrap();
}

#[test]
fn the_owners_close_overtakes_its_queued_steps() {
    // 60 steps of 200 ms queued on one instance: 12 s of work. The owner's Close is
    // answered within the 3 s the raw query waits, the step running finishes, and every
    // step still queued is answered Stale, not executed; likewise for 20 steps queued
    // before a Reset, and the steps after the Reset run.
    let (srv, endpoint) = serve(plant_fmu(), "overtake", |o| {
        o.stall = Duration::from_millis(200);
        o.stall_name = Some("slow".into());
    });
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let mut opts = client_options(&endpoint, "overtake");
    opts.timeout = 30.0;
    let mut owner = Client::connect(&opts, &srv.guid).unwrap();
    owner
        .open("slow", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    let (id, token) = (owner.instance().to_string(), owner.token().to_string());
    let answers = |owner: &Client, pending: &[bridge::client::Pending]| -> Vec<String> {
        pending
            .iter()
            .map(|p| awaited(owner, p).map_or_else(|e| format!("{e}"), |_| "ran".to_string()))
            .collect()
    };
    // A Reset overtakes the steps queued before it; the steps after it run.
    let before: Vec<_> = (0..20)
        .map(|k| {
            owner
                .send_step(Sets::default(), k as f64 * 5e-4, 5e-4, get.clone())
                .unwrap()
        })
        .collect();
    std::thread::sleep(Duration::from_millis(100));
    owner
        .reset(0.0, None, Sets::default(), get.clone())
        .unwrap();
    let said = answers(&owner, &before);
    let ran = said.iter().filter(|a| *a == "ran").count();
    assert!(ran <= 2, "{said:?}");
    assert!(
        said.iter()
            .all(|a| a == "ran" || a.contains("overtaken by the owner's Reset")),
        "{said:?}"
    );
    owner.step(Sets::default(), 0.0, 5e-4, get.clone()).unwrap();
    let pending: Vec<_> = (1..61)
        .map(|k| {
            owner
                .send_step(Sets::default(), k as f64 * 5e-4, 5e-4, get.clone())
                .unwrap()
        })
        .collect();
    std::thread::sleep(Duration::from_millis(100));
    let s = raw_session(&endpoint);
    let close = frame(
        &srv.guid,
        &id,
        &token,
        1000,
        Request::Close,
        Encoding::Postcard,
    );
    let r = raw(&s, &format!("armc/overtake/{id}"), close);
    assert_eq!(r.body, Reply::Closed, "{r:?}");
    let said = answers(&owner, &pending);
    let ran = said.iter().filter(|a| *a == "ran").count();
    assert!(
        said.iter()
            .all(|a| a == "ran" || a.contains("overtaken by the owner's Close")),
        "{said:?}"
    );
    assert!(ran <= 2, "{ran} steps ran after the Close was sent");
    s.close().wait().unwrap();
    srv.stop().unwrap();
}

#[test]
fn a_clients_text_reaches_the_log_escaped_and_bounded() {
    let forged = "{x}\nbridge server bb: instance 0 (admin) closed\x1b[2J";
    let t = server::log_text(forged);
    assert!(!t.chars().any(|c| c.is_control()), "{t}");
    assert!(t.contains("\\n") && t.contains("\\u{1b}"), "{t}");
    let long = "g".repeat(1 << 20);
    let t = server::log_text(&long);
    assert!(
        t.len() < server::LOG_TEXT + 40 && t.ends_with("(1048576 bytes)"),
        "{t}"
    );
}

/// Finding 7: a client names a file only inside the server's data directory.
#[test]
fn files_only_where_the_server_allows() {
    let ctrl = controller_fmu();
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
    let vr_of = |name: &str| {
        use fmi::traits::FmiImport;
        let import: fmi::fmi2::import::Fmi2Import = fmi::import::from_path(&ctrl).unwrap();
        import
            .model_description()
            .model_variables
            .variables
            .iter()
            .find(|v| v.name == name)
            .unwrap()
            .value_reference
    };
    let (reference, data_file) = (vr_of("reference"), vr_of("data_file"));
    let exact = |file: &str| Sets {
        string: vec![(reference, "exact".into()), (data_file, file.into())],
        ..Sets::default()
    };
    let (closed, ep) = serve(ctrl.clone(), "nofiles", |_| {});
    let mut c = Client::connect(&client_options(&ep, "nofiles"), &closed.guid).unwrap();
    let e = c
        .open("x", 0.0, None, exact("/dev/zero"), Gets::default())
        .unwrap_err();
    assert!(format!("{e:#}").contains("Forbidden"), "{e:#}");
    closed.stop().unwrap();
    let (open_dir, ep) = serve(ctrl.clone(), "files", |o| o.data_dir = Some(data.clone()));
    let mut c = Client::connect(&client_options(&ep, "files"), &open_dir.guid).unwrap();
    for bad in ["/dev/zero", "/etc/passwd", "../Cargo.toml"] {
        let e = c
            .open("x", 0.0, None, exact(bad), Gets::default())
            .unwrap_err();
        assert!(format!("{e:#}").contains("Forbidden"), "{bad}: {e:#}");
    }
    c.open("x", 0.0, None, exact("heart_default.csv"), Gets::default())
        .unwrap();
    c.close().unwrap();
    open_dir.stop().unwrap();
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

/// Finding 2 and the secure setup: only the users of users.txt get a session; under
/// the server's access control an authenticated third session cannot declare the
/// server's keys, so a client's ping reaches the real server alone; an authorised
/// client's steps are those of an open server, bit for bit.
#[test]
fn a_secure_server_admits_its_users_and_no_impostor() {
    let dir = std::env::temp_dir().join(format!("armc-secure-test-{}", std::process::id()));
    let (lab, mallory, stranger) = (dir.join("lab"), dir.join("mallory"), dir.join("stranger"));
    for d in [&lab, &mallory, &stranger] {
        std::fs::create_dir_all(d).unwrap();
    }
    // Comments and blank lines, as a person writes the file: armc's reader skips them
    // and zenoh is given only the pairs (its own reader refused a `#` line).
    std::fs::write(
        lab.join("users.txt"),
        "# who may use the lab's server\nlab-client:pw-one\n\n  mallory : pw-two\n",
    )
    .unwrap();
    std::fs::write(lab.join("client.txt"), "lab-client:pw-one\n").unwrap();
    std::fs::write(mallory.join("client.txt"), "mallory:pw-two\n").unwrap();
    std::fs::write(stranger.join("client.txt"), "stranger:guess\n").unwrap();
    let (srv, endpoint) = serve(plant_fmu(), "sec", |o| o.session.secure = Some(lab.clone()));
    let (plain, plain_ep) = serve(plant_fmu(), "plain", |_| {});
    let opts = |ep: &str, name: &str, secure: Option<&PathBuf>| {
        let mut o = client_options(ep, name);
        o.session.secure = secure.cloned();
        o.timeout = 1.0;
        o
    };
    // No credentials, or wrong ones: no session at all.
    assert!(Client::connect(&opts(&endpoint, "sec", None), &srv.guid).is_err());
    assert!(Client::connect(&opts(&endpoint, "sec", Some(&stranger)), &srv.guid).is_err());
    // An authenticated user declares the server's ping key with a fake answer.
    let m = raw_session_as(&endpoint, Some(&mallory));
    let _q = impostor(&m, "armc/sec/ping", &srv.guid);
    std::thread::sleep(Duration::from_millis(300));
    let mut c = Client::connect(&opts(&endpoint, "sec", Some(&lab)), &srv.guid).unwrap();
    assert_eq!(c.model_identifier, "phantom_plant");
    let s = raw_session_as(&endpoint, Some(&lab));
    // Every reply, from every queryable: only the server's.
    assert_eq!(
        every_pong(&s, "armc/sec/ping", &srv.guid),
        ["phantom_plant"],
        "only the server answers"
    );
    // The control: the same impostor before an open server, the same query, the same
    // wait: two answers, the impostor's heard (so the count above can fail).
    let m2 = raw_session(&plain_ep);
    let _q2 = impostor(&m2, "armc/plain/ping", &plain.guid);
    std::thread::sleep(Duration::from_millis(300));
    let s2 = raw_session(&plain_ep);
    assert_eq!(
        every_pong(&s2, "armc/plain/ping", &plain.guid),
        ["impostor", "phantom_plant"],
        "an open server's impostor is heard"
    );
    drop(_q2);
    m2.close().wait().unwrap();
    s2.close().wait().unwrap();
    // The authorised client's run is the open server's, bit for bit.
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let tau = Sets {
        real: plant_vrs("tau").into_iter().map(|vr| (vr, 0.05)).collect(),
        ..Sets::default()
    };
    let mut o = Client::connect(&opts(&plain_ep, "plain", None), &plain.guid).unwrap();
    // Another user listening to every lease key learns nothing of this client's
    // instance (with its key, it could hold the instance after its owner is gone); the
    // control, before the open server, hears the key.
    let listen = |s: &zenoh::Session, k: &str| s.liveliness().declare_subscriber(k).wait().unwrap();
    let (spy, s3) = (listen(&m, "armc/sec/lease/**"), raw_session(&plain_ep));
    let control = listen(&s3, "armc/plain/lease/**");
    std::thread::sleep(Duration::from_millis(300));
    c.open("s", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    o.open("o", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    for k in 0..100 {
        let t = k as f64 * 5e-4;
        let a = c.step(tau.clone(), t, 5e-4, get.clone()).unwrap();
        let b = o.step(tau.clone(), t, 5e-4, get.clone()).unwrap();
        assert_eq!(
            a.real.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            b.real.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
    }
    let heard = |sub: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >| {
        std::iter::from_fn(|| sub.try_recv().ok().flatten())
            .map(|s| s.key_expr().as_str().to_string())
            .collect::<Vec<_>>()
    };
    assert!(
        !heard(&control).is_empty(),
        "the control heard no lease key"
    );
    assert_eq!(
        heard(&spy),
        Vec::<String>::new(),
        "another user heard the lease keys"
    );
    drop((spy, control));
    s3.close().wait().unwrap();
    c.close().unwrap();
    o.close().unwrap();
    // Leases work under access control: a client's session that ends frees its
    // instance through its liveliness token.
    let mut d = Client::connect(&opts(&endpoint, "sec", Some(&lab)), &srv.guid).unwrap();
    d.open("d", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    let before = srv.stats.expired.load(std::sync::atomic::Ordering::Relaxed);
    d.shutdown().unwrap();
    let mut freed = false;
    for _ in 0..100 {
        std::thread::sleep(Duration::from_millis(20));
        if srv.stats.expired.load(std::sync::atomic::Ordering::Relaxed) > before {
            freed = true;
            break;
        }
    }
    assert!(freed, "the secure server did not see the client's token go");
    drop(_q);
    m.close().wait().unwrap();
    s.close().wait().unwrap();
    srv.stop().unwrap();
    plain.stop().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

/// An Open in a raw frame of our own: the reply's envelope.
fn raw_open(s: &zenoh::Session, server: &str, guid: &str, name: &str, seq: u64) -> Envelope<Reply> {
    raw(
        s,
        &format!("armc/{server}/open"),
        open_frame(guid, name, seq),
    )
}

fn open_frame(guid: &str, name: &str, seq: u64) -> Vec<u8> {
    let open = Request::Open {
        name: name.into(),
        start_time: 0.0,
        stop_time: None,
        sets: Sets::default(),
        get: Gets {
            real: plant_vrs("p_ee"),
            ..Gets::default()
        },
    };
    frame(guid, "", "", seq, open, Encoding::Postcard)
}

/// The Step semantics' window: a `seq` more than 2^32 above the instance's last is
/// answered Stale and changes nothing (the next step is still last + 1, and it is the
/// first step a fresh instance takes, bit for bit); last + 2^32 exactly is accepted.
#[test]
fn a_sequence_jump_beyond_2_pow_32_is_stale_and_changes_nothing() {
    const GAP: u64 = 1 << 32;
    let (srv, endpoint) = serve(plant_fmu(), "seq", |_| {});
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let s = raw_session(&endpoint);
    let opened = |name: &str| {
        // The Open's seq, 7, is each instance's last.
        let r = raw_open(&s, "seq", &srv.guid, name, 7);
        let Reply::Opened { token, .. } = &r.body else {
            panic!("{r:?}")
        };
        (r.instance.clone(), token.clone())
    };
    let step = |(id, token): &(String, String), seq: u64, t: f64| {
        let body = Request::Step {
            sets: Sets::default(),
            t,
            h: 5e-4,
            get: get.clone(),
        };
        let r = raw(
            &s,
            &format!("armc/seq/{id}"),
            frame(&srv.guid, id, token, seq, body, Encoding::Postcard),
        );
        assert_eq!(r.seq, seq, "{r:?}");
        r
    };
    let j = opened("j");
    for seq in [7 + GAP + 1, 7 + GAP + 2, 7 + 2 * GAP, u64::MAX] {
        let r = step(&j, seq, 0.0);
        assert_eq!(kind(&r), Some(ErrorKind::Stale), "{seq}: {r:?}");
    }
    // Nothing changed: the next step is last + 1, at t = 0, and it is a fresh
    // instance's first step.
    let first = step(&j, 8, 0.0);
    let Reply::Stepped(v) = &first.body else {
        panic!("{first:?}")
    };
    let fresh = step(&opened("k"), 8, 0.0);
    let Reply::Stepped(w) = &fresh.body else {
        panic!("{fresh:?}")
    };
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&v.real), bits(&w.real));
    // The edge: last + 2^32 exactly is a step; from there, 2^32 + 1 more is not, and
    // the instance steps on with last + 1.
    let edge = step(&j, 8 + GAP, 5e-4);
    assert!(matches!(edge.body, Reply::Stepped(_)), "{edge:?}");
    let beyond = step(&j, 8 + 2 * GAP + 1, 1e-3);
    assert_eq!(kind(&beyond), Some(ErrorKind::Stale), "{beyond:?}");
    let next = step(&j, 8 + GAP + 1, 1e-3);
    assert!(matches!(next.body, Reply::Stepped(_)), "{next:?}");
    s.close().wait().unwrap();
    srv.stop().unwrap();
}

/// Send raw Opens named `name` at once on `s`; the replies with the instant each
/// arrived, in the order sent (bounded: 30 s in all).
fn opens_at_once(
    s: &zenoh::Session,
    server: &str,
    guid: &str,
    name: &str,
    n: usize,
) -> Vec<(Envelope<Reply>, Instant)> {
    let pending: Vec<_> = (0..n)
        .map(|k| {
            s.get(format!("armc/{server}/open"))
                .payload(open_frame(guid, name, 1 + k as u64))
                .timeout(Duration::from_secs(25))
                .wait()
                .unwrap()
        })
        .collect();
    let mut got: Vec<Option<(Envelope<Reply>, Instant)>> = (0..n).map(|_| None).collect();
    for _ in 0..3000 {
        for (rx, slot) in pending.iter().zip(got.iter_mut()) {
            if slot.is_some() {
                continue;
            }
            match rx.try_recv() {
                Ok(Some(r)) => {
                    let bytes = r.result().expect("an ok reply").payload().to_bytes();
                    *slot = Some((wire::decode::<Reply>(&bytes).unwrap().1, Instant::now()));
                }
                Ok(None) => {}
                Err(_) => panic!("an Open got no reply"),
            }
        }
        if got.iter().all(|g| g.is_some()) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    got.into_iter()
        .map(|g| g.expect("every Open answered"))
        .collect()
}

/// Opens are decoded and instantiated two at a time: with Opens stalled in their turn
/// (`stall_open`, a hung fmi2Instantiate) for longer than an Open waits, of three sent
/// at once two open and one waits its 10 s and is refused with Limit, before the two
/// are answered; its place is given back (at the instance limit of 3, a fourth
/// opens). With a shorter stall all three open, the third a stall after the first (it
/// waited for a turn). Lower bounds on time only: each is a wait the server must make.
#[test]
fn opens_take_two_turns_and_a_third_waits_then_limit() {
    let (srv, endpoint) = serve(plant_fmu(), "turns", |o| {
        o.stall_open = server::OPEN_WAIT + Duration::from_secs(3);
        o.stall_name = Some("slow".into());
        o.limits.max_instances = 3;
    });
    let s = raw_session(&endpoint);
    let sent = Instant::now();
    let got = opens_at_once(&s, "turns", &srv.guid, "slow", 3);
    let opened: Vec<_> = got
        .iter()
        .filter(|(r, _)| matches!(r.body, Reply::Opened { .. }))
        .collect();
    let limited: Vec<_> = got
        .iter()
        .filter(|(r, _)| kind(r) == Some(ErrorKind::Limit))
        .collect();
    assert_eq!(
        (opened.len(), limited.len()),
        (2, 1),
        "{:?}",
        got.iter().map(|g| &g.0).collect::<Vec<_>>()
    );
    let (refused, at) = limited[0];
    assert!(
        at.duration_since(sent) >= server::OPEN_WAIT,
        "refused after {:?}, before its wait: {refused:?}",
        at.duration_since(sent)
    );
    assert!(
        opened.iter().all(|(_, t)| t > at),
        "the refusal came after an Open was done: it did not wait while both turns were held"
    );
    // The refused Open gave its place back: a fourth (not stalled) opens.
    let r = raw_open(&s, "turns", &srv.guid, "quick", 9);
    assert!(matches!(r.body, Reply::Opened { .. }), "{r:?}");
    s.close().wait().unwrap();
    srv.stop().unwrap();

    let stall = Duration::from_secs(2);
    let (srv, endpoint) = serve(plant_fmu(), "turns2", |o| {
        o.stall_open = stall;
        o.stall_name = Some("slow".into());
    });
    let s = raw_session(&endpoint);
    let got = opens_at_once(&s, "turns2", &srv.guid, "slow", 3);
    for (r, _) in &got {
        assert!(matches!(r.body, Reply::Opened { .. }), "{r:?}");
    }
    let mut at: Vec<Instant> = got.iter().map(|g| g.1).collect();
    at.sort();
    assert!(
        at[2].duration_since(at[0]) >= stall / 2,
        "three Opens instantiated at once: {:?} apart",
        at[2].duration_since(at[0])
    );
    s.close().wait().unwrap();
    srv.stop().unwrap();
}

/// A worker's panic frees its instance with an `Fmu` reply that echoes the request's
/// seq; a request queued behind it is answered `NoInstance` (not dropped), as is the
/// next one; the instance's place is given back at once; another instance and the
/// serving thread go on. The panic is `panic_name`'s fault injection (no client's
/// request can make a worker panic otherwise).
#[test]
fn a_workers_panic_frees_its_instance_with_an_fmu_reply() {
    let (mut srv, endpoint) = serve(plant_fmu(), "boom", |o| {
        o.panic_name = Some("boom".into());
        // The panicking step waits first, so the next request queues behind it.
        o.stall = Duration::from_millis(1000);
        o.stall_name = Some("boom".into());
        o.limits.max_instances = 2;
    });
    let get = Gets {
        real: plant_vrs("p_ee"),
        ..Gets::default()
    };
    let mut opts = client_options(&endpoint, "boom");
    opts.timeout = 5.0;
    let mut c = Client::connect(&opts, &srv.guid).unwrap();
    c.open("boom", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    let mut calm = Client::connect(&opts, &srv.guid).unwrap();
    calm.open("calm", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    let first = c
        .send_step(Sets::default(), 0.0, 5e-4, get.clone())
        .unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let second = c
        .send_step(Sets::default(), 5e-4, 5e-4, get.clone())
        .unwrap();
    let mut answers = Vec::new();
    for p in [&first, &second] {
        let mut answer = None;
        for _ in 0..400 {
            match c.poll(p) {
                bridge::client::Poll::Ready(r) => {
                    answer = Some(r);
                    break;
                }
                bridge::client::Poll::Waiting => std::thread::sleep(Duration::from_millis(20)),
                bridge::client::Poll::Gone => panic!("seq {}: no reply (dropped)", p.seq),
            }
        }
        answers.push(format!("{:#}", answer.expect("answered").unwrap_err()));
    }
    // The client checks the reply's seq and instance: a mismatch would read otherwise.
    assert!(
        answers[0].contains("server refused: Fmu") && answers[0].contains("freed"),
        "{}",
        answers[0]
    );
    assert!(
        answers[1].contains("server refused: NoInstance"),
        "{}",
        answers[1]
    );
    let e = c
        .step(Sets::default(), 5e-4, 5e-4, get.clone())
        .unwrap_err();
    assert!(format!("{e:#}").contains("NoInstance"), "{e:#}");
    // Its place is free already (2 instances at most, the calm one still open).
    let mut again = Client::connect(&opts, &srv.guid).unwrap();
    again
        .open("again", 0.0, None, Sets::default(), get.clone())
        .unwrap();
    for k in 0..5 {
        calm.step(Sets::default(), k as f64 * 5e-4, 5e-4, get.clone())
            .unwrap();
    }
    assert!(srv.failed().is_none(), "the serving thread ended");
    again.close().unwrap();
    calm.close().unwrap();
    srv.stop().unwrap();
}
