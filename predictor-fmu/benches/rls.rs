//! One RLS update plus a 7-step horizon (the paper's case: order 25 correlated, 75
//! regressors; and order 50), and the whole default 60 s record offline.
//!
//!     cargo bench -p predictor-fmu --bench rls

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use predictor::eval::{evaluate, EvalSpec};
use predictor::heart::generate::{generate, HeartParams};
use predictor::multirate::MultirateSettings;
use predictor::predict::{Predictor, RlsPredictor, Structure};
use predictor::rls::{Form, RlsSettings};
use std::hint::black_box;

fn trained(structure: Structure, order: usize, form: Form, samples: &[[f64; 3]]) -> RlsPredictor {
    let mut p = RlsPredictor::with_form(structure, order, RlsSettings::default(), form);
    for s in samples {
        p.observe(Some(*s));
    }
    p
}

fn update_and_horizon(c: &mut Criterion) {
    let g = generate(&HeartParams {
        duration: 20.0,
        ..Default::default()
    })
    .unwrap();
    // Decimated by 15 as in the paper (no filtering needed for a timing).
    let low: Vec<[f64; 3]> = g.data.p.iter().step_by(15).copied().collect();
    for (structure, order, form) in [
        (Structure::Correlated, 25, Form::Standard),
        (Structure::Correlated, 50, Form::Standard),
        (Structure::Independent, 25, Form::Standard),
        (Structure::Correlated, 25, Form::InverseQr),
    ] {
        let name = format!("{structure:?} order {order}, {form:?}").to_lowercase();
        let base = trained(structure, order, form, &low[..1000]);
        let mut out = [[0.0; 3]; 7];
        let mut k = 1000;
        c.bench_function(&format!("update + 7-step horizon, {name}"), |b| {
            b.iter_batched_ref(
                || base.clone(),
                |p| {
                    k = if k + 1 < low.len() { k + 1 } else { 1000 };
                    p.observe(Some(black_box(low[k])));
                    p.predict(&mut out);
                    black_box(out[6]);
                },
                BatchSize::LargeInput,
            )
        });
        let mut p = base.clone();
        c.bench_function(&format!("update only, {name}"), |b| {
            b.iter(|| {
                k = if k + 1 < low.len() { k + 1 } else { 1000 };
                p.observe(Some(black_box(low[k])));
            })
        });
    }
}

fn whole_record(c: &mut Criterion) {
    let g = generate(&HeartParams::default()).unwrap();
    let mut group = c.benchmark_group("60 s record offline");
    group.sample_size(10);
    for factor in [15, 1] {
        let spec = EvalSpec::online(
            (1..=7).map(|k| k as f64 * factor as f64 / 2000.0).collect(),
            5.0,
            MultirateSettings {
                factor,
                ..Default::default()
            },
        );
        group.bench_function(format!("correlated order 25, D = {factor}"), |b| {
            b.iter(|| {
                evaluate(
                    &g.data,
                    &|_| {
                        Box::new(RlsPredictor::new(
                            Structure::Correlated,
                            25,
                            RlsSettings::default(),
                        )) as Box<dyn Predictor>
                    },
                    &spec,
                )
            })
        });
    }
    group.finish();
}

/// The defaults in physical units, on both records at their predictors' rates: the
/// default record at 133 Hz (history 0.5 s: 33 taps over 67 samples) and the phantom at
/// its 25 Hz (13 taps, dense), with the kinds that use its three further points.
fn defaults(c: &mut Criterion) {
    use predictor::heart::HeartData;
    use predictor::predict::kinds::Extras;
    use predictor::predict::{shape, Adaptation, Kind, Shape};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let default = HeartData::read_csv(&root.join("models/heart_default.csv")).unwrap();
    let phantom = HeartData::read_csv(&root.join("models/phantom_25hz.csv")).unwrap();
    let cases: [(&str, &HeartData, usize, Kind); 10] = [
        ("default record, 133 Hz", &default, 15, Kind::RlsCorrelated),
        ("phantom, 25 Hz", &phantom, 1, Kind::RlsBank),
        ("default record, 133 Hz", &default, 15, Kind::RlsBank),
        ("default record, 133 Hz", &default, 15, Kind::RlsGated),
        ("default record, 133 Hz", &default, 15, Kind::RlsVarx),
        ("phantom, 25 Hz", &phantom, 1, Kind::RlsGated),
        ("default record, 133 Hz", &default, 15, Kind::Krls),
        ("phantom, 25 Hz", &phantom, 1, Kind::Krls),
        ("phantom, 25 Hz", &phantom, 1, Kind::RlsCorrelated),
        ("phantom, 25 Hz", &phantom, 1, Kind::RlsVarx),
    ];
    for (what, data, factor, kind) in cases {
        let rate = data.sample_rate / factor as f64;
        let sh = Shape::from_history(shape::HISTORY_S, rate, shape::MAX_TAPS).unwrap();
        let settings = RlsSettings {
            lambda: shape::lambda_for(shape::MEMORY_S, rate),
            ..RlsSettings::default()
        };
        let channels = data.channel_count();
        let mut p = kind.build_with_channels(
            sh,
            settings,
            Form::Standard,
            Adaptation::at_rate(rate),
            None,
            rate,
            Extras {
                channels,
                ..Extras::default()
            },
        );
        let samples: Vec<usize> = (0..data.len()).step_by(factor).collect();
        for &i in &samples[..samples.len() / 2] {
            p.observe_aux(Some(data.p[i]), data.channels_of(i));
        }
        let mut k = samples.len() / 2;
        let horizon = ((0.05 * rate).round() as usize).max(1);
        let mut out = vec![[0.0; 3]; horizon];
        c.bench_function(
            &format!(
                "{}, {} taps over {} ({what}): update + {horizon}-step horizon",
                kind.name(),
                sh.taps,
                sh.span
            ),
            |b| {
                b.iter(|| {
                    k = if k + 1 < samples.len() {
                        k + 1
                    } else {
                        samples.len() / 2
                    };
                    let i = samples[k];
                    p.observe_aux(Some(black_box(data.p[i])), data.channels_of(i));
                    p.predict(&mut out);
                    black_box(out[horizon - 1]);
                })
            },
        );
    }
}

criterion_group!(benches, defaults, update_and_horizon, whole_record);
criterion_main!(benches, raw);

fn raw_update(c: &mut Criterion) {
    use predictor::rls::Rls;
    let mut r = Rls::new(75, 3, RlsSettings::default());
    let phis: Vec<Vec<f64>> = (0..64)
        .map(|k| {
            (0..75)
                .map(|i| ((i * 7 + k * 13) % 17) as f64 * 0.1 - 0.8)
                .collect()
        })
        .collect();
    let mut e = [0.0; 3];
    let mut k = 0;
    c.bench_function("Rls::update alone, 75 regressors x 3 outputs", |b| {
        b.iter(|| {
            k = (k + 1) % 64;
            r.update(black_box(&phis[k]), &[0.1, 0.2, 0.3], &mut e);
        })
    });
}
criterion_group!(raw, raw_update);
