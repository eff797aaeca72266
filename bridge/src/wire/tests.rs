//! Tests of the wire format: both encodings, headers, bounds and refusals.

use super::*;

#[test]
fn the_header_names_every_body_in_both_encodings() {
    let body = |t| match t {
        BodyTag::Ping => Request::Ping,
        BodyTag::Open => Request::Open {
            name: "x".into(),
            start_time: 0.0,
            stop_time: None,
            sets: Sets::default(),
            get: Gets::default(),
        },
        BodyTag::Step => step().body,
        BodyTag::Reset => Request::Reset {
            start_time: 0.0,
            stop_time: Some(1.0),
            sets: Sets::default(),
            get: Gets::default(),
        },
        BodyTag::Close => Request::Close,
    };
    for t in BodyTag::ALL {
        for enc in [Encoding::Postcard, Encoding::Json] {
            let env = Envelope {
                body: body(t),
                ..step()
            };
            let h = header(&encode(&env, enc)).unwrap();
            assert_eq!(h.body, Some(t), "{enc:?}");
            assert_eq!(h.seq, 42);
        }
    }
}

fn step() -> Envelope<Request> {
    Envelope {
        version: VERSION,
        guid: "{abc}".into(),
        instance: "0123456789abcdef0123456789abcdef".into(),
        token: "fedcba9876543210fedcba9876543210".into(),
        seq: 42,
        body: Request::Step {
            sets: Sets {
                real: vec![(0, 1.5), (3, -2.0)],
                integer: vec![(101, 15)],
                boolean: vec![(5, true)],
                string: vec![(0, "exact".into())],
            },
            t: 0.25,
            h: 0.0005,
            get: Gets {
                real: vec![10, 11, 12],
                ..Gets::default()
            },
        },
    }
}

#[test]
fn round_trips_in_both_encodings() {
    for enc in [Encoding::Postcard, Encoding::Json] {
        let f = encode(&step(), enc);
        let (e2, back) = decode::<Request>(&f).unwrap();
        assert_eq!(e2, enc);
        assert_eq!(back, step());
    }
    let r = Envelope {
        version: VERSION,
        guid: "g".into(),
        instance: "1".into(),
        token: String::new(),
        seq: 2,
        body: Reply::Stepped(Values {
            real: vec![f64::MIN_POSITIVE, -0.0, 1e300],
            ..Values::default()
        }),
    };
    let (_, back) = decode::<Reply>(&encode(&r, Encoding::Postcard)).unwrap();
    assert_eq!(back, r);
}

#[test]
fn a_frame_of_another_version_still_gives_its_sequence_number() {
    let mut old = step();
    old.version = 2;
    for enc in [Encoding::Postcard, Encoding::Json] {
        let f = encode(&old, enc);
        assert_eq!(decode::<Request>(&f).unwrap_err().kind, ErrorKind::Version);
        assert_eq!(seq_hint(&f), 42);
    }
    assert_eq!(seq_hint(b"ARMBJ{\"seq\": 7, \"body\": \"Nonsense\"}"), 7);
    assert_eq!(seq_hint(b"ARMBJ not json"), 0);
    assert_eq!(seq_hint(b"ARMBP\x03"), 0);
}

#[test]
fn a_header_is_read_without_its_body() {
    for enc in [Encoding::Postcard, Encoding::Json] {
        let h = header(&encode(&step(), enc)).unwrap();
        assert_eq!(h.instance, step().instance);
        assert_eq!((h.token.as_str(), h.seq), (step().token.as_str(), 42));
        // A body far past the scan, even one that would not decode, is not read.
        let mut big = encode(&step(), enc);
        big.extend(std::iter::repeat_n(b'{', 2 * HEADER_SCAN));
        assert_eq!(header(&big).unwrap().seq, 42);
    }
    // JSON: the header's fields must come before the body; token may be absent.
    let late =
        br#"ARMBJ{"body":"Close","version":3,"guid":"g","instance":"i","token":"t","seq":5}"#;
    assert_eq!(header(late).unwrap_err().kind, ErrorKind::Malformed);
    let ping = br#"ARMBJ{"version":3,"guid":"g","instance":"","seq":5,"body":"Ping"}"#;
    assert_eq!(header(ping).unwrap().token, "");
    let twice = br#"ARMBJ{"version":3,"guid":"g","instance":"i","token":"a","token":"b","seq":1,"body":"Close"}"#;
    assert_eq!(header(twice).unwrap_err().kind, ErrorKind::Malformed);
    let mut old = step();
    old.version = 2;
    let e = header(&encode(&old, Encoding::Postcard)).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Version);
    assert_eq!(header(b"ARMBP").unwrap_err().kind, ErrorKind::Malformed);
    assert_eq!(
        header(b"ARMBP\x03\x05g").unwrap_err().kind,
        ErrorKind::Malformed
    );
}

#[test]
fn postcard_step_is_compact() {
    // 3 reals in, 3 out, the id and the token (64 hex digits): the per-step
    // request stays well under a TCP segment.
    assert!(encode(&step(), Encoding::Postcard).len() < 200);
}

#[test]
fn rejects_what_is_not_a_frame() {
    for bad in [&b""[..], b"ARM", b"HTTP/1.1 200", b"ARMBX{}"] {
        let e = decode::<Request>(bad).unwrap_err();
        assert_eq!(e.kind, ErrorKind::Malformed, "{bad:?}: {e}");
    }
    let mut f = encode(&step(), Encoding::Postcard);
    f.truncate(f.len() - 3);
    assert_eq!(
        decode::<Request>(&f).unwrap_err().kind,
        ErrorKind::Malformed
    );
    let e = decode::<Request>(b"ARMBJ{\"version\":3,\"guid\":3}").unwrap_err();
    assert_eq!(e.kind, ErrorKind::Malformed);
    // Bytes after a whole envelope are refused in both encodings.
    for enc in [Encoding::Postcard, Encoding::Json] {
        let mut f = encode(&step(), enc);
        f.extend_from_slice(b"xyz");
        let e = decode::<Request>(&f).unwrap_err();
        assert_eq!(e.kind, ErrorKind::Malformed, "{enc:?}: {e}");
    }
}

#[test]
fn rejects_another_version_by_name() {
    let mut s = step();
    s.version = 9;
    for enc in [Encoding::Postcard, Encoding::Json] {
        let e = decode::<Request>(&encode(&s, enc)).unwrap_err();
        assert_eq!(e.kind, ErrorKind::Version, "{enc:?}: {e}");
        assert!(e.message.contains('9'));
    }
}

#[test]
fn json_is_what_the_readme_says() {
    let f = encode(&step(), Encoding::Json);
    let v: serde_json::Value = serde_json::from_slice(&f[5..]).unwrap();
    assert_eq!(v["version"], 3);
    assert_eq!(v["token"], "fedcba9876543210fedcba9876543210");
    assert_eq!(v["seq"], 42);
    assert_eq!(v["body"]["Step"]["h"], 0.0005);
    assert_eq!(v["body"]["Step"]["sets"]["real"][1][0], 3);
    assert_eq!(v["body"]["Step"]["get"]["real"][2], 12);
}

#[test]
fn json_carries_what_is_not_finite_as_names() {
    let mut s = step();
    if let Request::Step { sets, t, .. } = &mut s.body {
        sets.real = vec![(0, f64::NAN), (1, f64::INFINITY), (2, f64::NEG_INFINITY)];
        *t = f64::NAN;
    }
    let f = encode(&s, Encoding::Json);
    let v: serde_json::Value = serde_json::from_slice(&f[5..]).unwrap();
    assert_eq!(v["body"]["Step"]["sets"]["real"][0][1], "NaN");
    assert_eq!(v["body"]["Step"]["sets"]["real"][1][1], "Infinity");
    assert_eq!(v["body"]["Step"]["sets"]["real"][2][1], "-Infinity");
    assert_eq!(v["body"]["Step"]["t"], "NaN");
    let (_, back) = decode::<Request>(&f).unwrap();
    let Request::Step { sets, t, .. } = back.body else {
        panic!()
    };
    assert!(t.is_nan() && sets.real[0].1.is_nan());
    assert_eq!(sets.real[1].1, f64::INFINITY);
    assert_eq!(sets.real[2].1, f64::NEG_INFINITY);
    // Postcard keeps the bits; a word that is not a number is refused.
    let (_, p) = decode::<Request>(&encode(&s, Encoding::Postcard)).unwrap();
    assert!(matches!(p.body, Request::Step { t, .. } if t.is_nan()));
    let bad = br#"ARMBJ{"version":3,"guid":"g","instance":"","seq":1,"body":{"Step":{"sets":{"real":[[0,"nan"]],"integer":[],"boolean":[],"string":[]},"t":0,"h":1,"get":{"real":[],"integer":[],"boolean":[],"string":[]}}}}"#;
    let e = decode::<Request>(bad).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Malformed);
    assert!(e.message.contains("not a number"), "{e}");
    let values = Envelope {
        version: VERSION,
        guid: "g".into(),
        instance: "i".into(),
        token: String::new(),
        seq: 1,
        body: Reply::Stepped(Values {
            real: vec![1.5, f64::NAN],
            ..Values::default()
        }),
    };
    let f = encode(&values, Encoding::Json);
    assert!(std::str::from_utf8(&f[5..])
        .unwrap()
        .contains(r#""real":[1.5,"NaN"]"#));
}
