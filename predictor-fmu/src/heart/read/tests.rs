//! Tests of the record reader: layouts, units, delimiters, refusals with their line and field.

use super::*;
use crate::heart::MAX_CHANNELS;
use std::path::PathBuf;

fn write(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("armc-heart-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn reads_any_constant_rate_and_dropouts() {
    let p = write("ok.csv", "t,x,y,z\n0,1,2,3\n0.01,nan,,3\n0.02, 1.5 ,2,3\n");
    let d = HeartData::read_csv(&p).unwrap();
    assert_eq!(d.len(), 3);
    assert!((d.sample_rate - 100.0).abs() < 1e-9);
    assert!(d.p[1][0].is_nan() && d.p[1][1].is_nan());
    assert_eq!(d.p[2][0], 1.5);
}

#[test]
fn errors_name_file_line_and_field() {
    let cases = [
        ("h.csv", "a,b,c,d\n0,1,2,3\n", ":1:", "no time column"),
        (
            "f.csv",
            "t,x,y,z\n0,1,2,3\n0.1,1,abc,3\n",
            ":3: field y",
            "\"abc\"",
        ),
        ("n.csv", "t,x,y,z\n0,1,2,3\n0.1,1,2\n", ":3:", "4 fields"),
        (
            "t.csv",
            "t,x,y,z\n0,1,2,3\n0,1,2,3\n",
            ":3: field t",
            "does not increase",
        ),
        (
            "r.csv",
            "t,x,y,z\n0,1,2,3\n0.1,1,2,3\n0.1001,1,2,3\n",
            ":4: field t",
            "a repeated row?",
        ),
        ("e.csv", "t,x,y,z\n", "field t", "two samples"),
        (
            "u.csv",
            "t,x,y,z\n0,1,2,3\n0.1,1,2,3\n0.1,1,2,3\n",
            ":4: field t",
            "does not increase",
        ),
        (
            "b.csv",
            "t,x,y,z\n0,1,2,3\n0.1,1,2,1e300\n",
            ":3: field z",
            "beyond",
        ),
        (
            "c.csv",
            "t,x,y,z,a\n0,1,2,3,4\n0.1,1,2,3,-2e12\n",
            ":3:",
            "field a",
        ),
        ("d.csv", "t,x,y,z,a,b,a\n", ":1:", "\"a\" appears twice"),
        ("q.csv", "t,x,y,z,\"a,b\"\n", ":1:", "a comma"),
    ];
    for (name, text, at, what) in cases {
        let p = write(name, text);
        let e = HeartData::read_csv(&p).unwrap_err().to_string();
        assert!(
            e.contains(name) && e.contains(at) && e.contains(what),
            "{e}"
        );
    }
    let e = HeartData::read_csv(Path::new("/no/such/file.csv")).unwrap_err();
    assert!(e.to_string().contains("cannot open"));
    // A line longer than any record's (a 100 MB line of commas took 6.4 GB to parse)
    // is refused as it is read, by its number; so is a header of too many names.
    let commas = format!("t,x,y,z{}\n", ",".repeat(MAX_LINE_BYTES));
    let e = HeartData::read_csv(&write("w.csv", &commas)).unwrap_err();
    assert!(
        e.to_string().contains("line 1 is longer than 65536 bytes"),
        "{e}"
    );
    // One missing coordinate is a dropout of the whole sample.
    let p = write(
        "z.csv",
        "t,x,y,z\n0,1,2,3\n0.1,1,2,\n0.2,1,nan,3\n0.3,1,2,3\n",
    );
    let d = HeartData::read_csv(&p).unwrap();
    assert!(
        d.p[1].iter().chain(&d.p[2]).all(|v| v.is_nan()),
        "{:?}",
        d.p
    );
    assert_eq!(d.p[3], [1.0, 2.0, 3.0]);
    let row = format!(
        "t,x,y,z\n0,1,2,3\n0.1,1,2,3{}\n",
        " ".repeat(MAX_LINE_BYTES)
    );
    let e = HeartData::read_csv(&write("l.csv", &row)).unwrap_err();
    assert!(e.to_string().contains("line 3 is longer"), "{e}");
    let names: Vec<String> = (0..=MAX_CHANNELS).map(|i| format!("c{i}")).collect();
    let wide = format!("t,x,y,z,{}\n", names.join(","));
    let e = HeartData::read_csv(&write("m.csv", &wide)).unwrap_err();
    assert!(
        e.to_string()
            .contains("257 channels after t,x,y,z: at most 256"),
        "{e}"
    );
}

#[test]
fn further_named_channels_are_read_and_written() {
    let p = write(
        "ch.csv",
        "t,x,y,z,a1_x,ecg\n0,1,2,3,4,0.5\n0.04,1,2,3,,0.7\n0.08,1,2,3,4.5,nan\n",
    );
    let d = HeartData::read_csv(&p).unwrap();
    assert_eq!(d.channel_names, vec!["a1_x", "ecg"]);
    assert_eq!(d.channels_of(0), &[4.0, 0.5]);
    assert!(d.channels_of(1)[0].is_nan() && d.channels_of(2)[1].is_nan());
    let mut buf = Vec::new();
    d.write_csv(&mut buf).unwrap();
    let again = HeartData::read_csv(&write("ch2.csv", std::str::from_utf8(&buf).unwrap())).unwrap();
    assert_eq!(again.channel_names, d.channel_names);
    assert_eq!(again.channels_of(2)[0], 4.5);
    for (text, what) in [
        ("t,x,y,z,x\n0,1,2,3,4\n0.1,1,2,3,4\n", "appears twice"),
        ("t,x,y,z,ecg\n0,1,2,3,4\n0.1,1,2,3\n", "expected 5 fields"),
        (
            "t,x,y,z,ecg\n0,1,2,3,4\n0.1,1,2,3,oops\n",
            "field ecg: cannot read",
        ),
    ] {
        let e = HeartData::read_csv(&write("bad.csv", text))
            .unwrap_err()
            .to_string();
        assert!(e.contains(what), "{e}");
    }
}

#[test]
fn the_phantom_record_reads_with_its_auxiliary_points() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/phantom_25hz.csv");
    let d = HeartData::read_csv(&path).unwrap();
    assert_eq!(d.len(), 750);
    assert!((d.sample_rate - 25.0).abs() < 1e-9);
    assert_eq!(d.channel_count(), 9);
    assert_eq!(d.channel_names[0], "a1_x");
}

fn read(name: &str, text: &str) -> Record {
    read_record(&write(name, text), &Layout::default()).unwrap()
}

#[test]
fn a_tab_separated_millisecond_log_with_jitter_is_taken_at_its_rate() {
    // 30 Hz stamped in whole milliseconds: 33, 34, 33, ... ms apart.
    let mut text = String::from("time_ms\tx\ty\tz\n");
    for k in 0..300 {
        let ms = (k as f64 * 1000.0 / 30.0).round();
        text += &format!("{ms}\t{}\t1\t2\n", (k as f64 / 30.0).sin());
    }
    let r = read("jitter.tsv", &text);
    assert!(
        (r.data.sample_rate - 30.0).abs() < 0.01,
        "{}",
        r.data.sample_rate
    );
    assert!(r.data.p.iter().all(|y| y[0].is_finite()));
    let notes = r.notes.join("; ");
    assert!(
        notes.contains("tab") && notes.contains("time in ms"),
        "{notes}"
    );
    assert!(
        notes.contains("33.0000 to 34.0000 ms apart") && notes.contains("taken at 29.99"),
        "{notes}"
    );
    // Linear between the stamps: within the jitter's error of the true signal.
    let t = 5.0;
    let got = r.data.at(t)[0];
    assert!((got - (t * 30.0 / 30.0).sin()).abs() < 0.02, "{got}");
}

#[test]
fn usual_names_delimiters_and_headerless_files_are_read() {
    let cases = [
        ("time_s,px,py,pz\n0,1,2,3\n0.04,1,2,4\n0.08,1,2,5\n", "px"),
        ("t;x;y;z\n0;1,5;2;3\n0,04;1,5;2;4\n0,08;1,5;2;5\n", "semicolon"),
        ("# a logger's comment\n0 1 2 3\n0.04 1 2 4\n0.08 1 2 5\n", "no header"),
        ("\u{feff}Time (ms),X,Y,Z\n0,1,2,3\n40,1,2,4\n80,1,2,5\n", "time in ms"),
        ("t,poi_x,poi_y,poi_z,a1_x,a1_y,a1_z\n0,1,2,3,0,0,0\n0.04,1,2,4,0,0,0\n0.08,1,2,5,0,0,0\n", "poi_x"),
        ("timestamp,tip_x,tip_y,tip_z\n0,1,2,3\n0.04,1,2,4\n0.08,1,2,5\n", "tip_x"),
    ];
    for (i, (text, note)) in cases.iter().enumerate() {
        let r = read(&format!("n{i}.csv"), text);
        assert!(
            (r.data.sample_rate - 25.0).abs() < 1e-6,
            "{text}: {}",
            r.data.sample_rate
        );
        assert_eq!(
            r.data.p[2],
            [if i == 1 { 1.5 } else { 1.0 }, 2.0, 5.0],
            "{text}"
        );
        assert!(
            r.notes.join("; ").contains(note) || *note == "poi_x",
            "{:?}",
            r.notes
        );
    }
    let r = read("n4.csv", cases[4].0);
    assert_eq!(r.data.channel_names, vec!["a1_x", "a1_y", "a1_z"]);
}

#[test]
fn columns_and_a_time_unit_name_what_a_header_does_not() {
    let p = write(
        "cols.csv",
        "stamp,u,v,w,ecg\n0,1,2,3,9\n20,1,2,4,9\n40,1,2,5,9\n",
    );
    let e = read_record(&p, &Layout::default()).unwrap_err().to_string();
    assert!(e.contains(":1:") && e.contains("no time column"), "{e}");
    let layout = Layout {
        columns: Some(Columns::parse("time=stamp,x=u,y=v,z=w").unwrap()),
        time_unit: Some(TimeUnit::Milliseconds),
    };
    let r = read_record(&p, &layout).unwrap();
    assert!((r.data.sample_rate - 50.0).abs() < 1e-9);
    assert_eq!(r.data.channel_names, vec!["ecg"]);
    assert!(Columns::parse("time=a,x=b").is_err());
    assert!(Columns::parse("when=a,x=b,y=c,z=d").is_err());
}

#[test]
fn a_gap_is_kept_as_dropouts_and_said() {
    let mut text = String::from("t,x,y,z\n");
    for k in (0..100).filter(|k| !(40..45).contains(k)) {
        text += &format!("{},{k},0,0\n", k as f64 * 0.01);
    }
    let r = read("gap.csv", &text);
    assert_eq!(r.data.len(), 100);
    assert!((r.data.sample_rate - 100.0).abs() < 1e-6);
    for k in 0..100 {
        let y = r.data.p[k];
        if (40..45).contains(&k) {
            assert!(y[0].is_nan(), "{k}: {y:?}");
        } else {
            assert_eq!(y[0], k as f64, "{k}");
        }
    }
    assert!(
        r.notes
            .join(";")
            .contains("1 gap over 1.5 samples kept as 5 dropout samples"),
        "{:?}",
        r.notes
    );
}
