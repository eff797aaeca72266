//! What a record says of itself: its sensor noise, hence the floor no predictor scored
//! against its noisy samples can go below, and its heart rate, hence how slowly the
//! predictors may run.

use super::HeartData;
use crate::predict::period::Autocorrelation;

/// The neighbourhood a sample is interpolated from, s a side (at least two and at
/// most [`MAX_NEIGHBOURS`] samples): a beat's fast phase lasts about 0.1 s.
pub const NEIGHBOURS_S: f64 = 0.12;
pub const MAX_NEIGHBOURS: usize = 8;

/// The median of a chi-square variable of one degree of freedom: the median of e^2
/// for e ~ N(0, 1).
const CHI2_MEDIAN: f64 = 0.454_936_423_119_572_7;

/// The white sensor noise's standard deviation per axis, mm, estimated from the
/// record: each axis of each sample is interpolated from its neighbours on both sides
/// (every axis of them, the sample itself left out) by weights fitted over the whole
/// record by least squares, and the residuals' median square, less the noise the
/// weights carry over, is sigma^2 plus what the interpolation misses of the motion.
/// So the figure is an upper bound, tighter the faster the record is sampled. None
/// with fewer than 50 complete neighbourhoods.
pub fn noise_sd(data: &HeartData) -> Option<[f64; 3]> {
    use nalgebra::{DMatrix, DVector};
    let h = ((NEIGHBOURS_S * data.sample_rate).round() as usize).clamp(2, MAX_NEIGHBOURS);
    let ok = |j: usize| data.p[j][0].is_finite();
    let rows: Vec<usize> = (h..data.len().saturating_sub(h))
        .filter(|&i| (i - h..=i + h).all(ok))
        .collect();
    if rows.len() < 50 {
        return None;
    }
    // Regressors: 1 and every axis at i - h..i - 1, i + 1..i + h.
    let n = 1 + 6 * h;
    let phi = |i: usize, out: &mut [f64]| {
        out[0] = 1.0;
        let mut c = 1;
        for k in (1..=h).flat_map(|k| [i - k, i + k]) {
            out[c..c + 3].copy_from_slice(&data.p[k]);
            c += 3;
        }
    };
    // The record's first sample as the origin keeps the normal equations scaled.
    let mut ata = DMatrix::<f64>::zeros(n, n);
    let mut aty = DMatrix::<f64>::zeros(n, 3);
    let mut x = vec![0.0; n];
    for &i in &rows {
        phi(i, &mut x);
        let xv = DVector::from_column_slice(&x);
        ata.ger(1.0, &xv, &xv, 1.0);
        for a in 0..3 {
            let mut col = aty.column_mut(a);
            col.axpy(data.p[i][a], &xv, 1.0);
        }
    }
    // A little ridge: the neighbours of a smooth record are nearly collinear.
    let scale = ata.diagonal().max() * 1e-10;
    for d in 0..n {
        ata[(d, d)] += scale;
    }
    let w = ata.cholesky()?.solve(&aty);
    // Each axis' residual holds its own noise and the noise its weights carry from
    // every axis' neighbours: m_a = s_a^2 + sum_b G_ab s_b^2, solved for s^2.
    let mut m = nalgebra::Vector3::zeros();
    let mut g = nalgebra::Matrix3::identity();
    for a in 0..3 {
        let wa = w.column(a);
        for c in 1..n {
            g[(a, (c - 1) % 3)] += wa[c] * wa[c];
        }
        let mut r2: Vec<f64> = rows
            .iter()
            .map(|&i| {
                phi(i, &mut x);
                let fit: f64 = x.iter().zip(wa.iter()).map(|(p, q)| p * q).sum();
                (data.p[i][a] - fit).powi(2)
            })
            .collect();
        let mid = r2.len() / 2;
        let (_, med, _) = r2.select_nth_unstable_by(mid, f64::total_cmp);
        m[a] = *med / CHI2_MEDIAN;
    }
    let s2 = g.lu().solve(&m)?;
    let out = [0, 1, 2].map(|a| s2[a].max(0.0).sqrt());
    Some(out)
}

/// The RMS error of a perfect predictor of the clean motion, scored against samples
/// with white noise of `sd` per axis: the noise itself, sqrt(sx^2 + sy^2 + sz^2).
pub fn floor(sd: [f64; 3]) -> f64 {
    sd.iter().map(|s| s * s).sum::<f64>().sqrt()
}

/// The rate the heart rate is looked for at, Hz: block means of a faster record (at 2
/// kHz the increments of single samples are the sensor's noise, not the motion).
const RATE_FOR_BEATS: f64 = 50.0;

/// The heart rate, beats per minute, from the autocorrelation of the POI's increments
/// over the record's first 20 s (periods 0.25 to 2 s: 30 to 240 bpm), at about
/// [`RATE_FOR_BEATS`]; None if the record is shorter than two of the longest periods.
pub fn heart_rate_bpm(data: &HeartData) -> Option<f64> {
    let block = ((data.sample_rate / RATE_FOR_BEATS).floor() as usize).max(1);
    let rate = data.sample_rate / block as f64;
    let n = ((20.0 * data.sample_rate) as usize).min(data.len()) / block;
    let means: Vec<[f64; 3]> = (0..n)
        .map(|b| {
            let rows = &data.p[b * block..(b + 1) * block];
            let ok: Vec<&[f64; 3]> = rows.iter().filter(|y| y[0].is_finite()).collect();
            if ok.is_empty() {
                [f64::NAN; 3]
            } else {
                [0, 1, 2].map(|a| ok.iter().map(|y| y[a]).sum::<f64>() / ok.len() as f64)
            }
        })
        .collect();
    let (lo, hi) = (
        ((0.25 * rate) as usize).max(1),
        ((2.0 * rate) as usize).max(2),
    );
    if n < 2 * hi + 2 {
        return None;
    }
    let mut acf = Autocorrelation::new(lo, hi, n - 1 - hi);
    let mut last: Option<[f64; 3]> = None;
    for y in &means {
        let y = if y[0].is_finite() { *y } else { last? };
        if let Some(l) = last {
            acf.push((0..3).map(|a| y[a] - l[a]).sum());
        }
        last = Some(y);
    }
    acf.refined_period().map(|p| 60.0 * rate / p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heart::generate::{generate, HeartParams};

    #[test]
    fn the_noise_of_a_generated_record_is_found_from_above() {
        for (rate, noise) in [(2000.0, 0.05), (250.0, 0.1), (100.0, 0.3)] {
            let g = generate(&HeartParams {
                duration: 20.0,
                sample_rate: rate,
                noise_sd: noise,
                ..Default::default()
            })
            .unwrap();
            let sd = noise_sd(&g.data).unwrap();
            for s in sd {
                assert!(
                    s > 0.9 * noise && s < 1.5 * noise,
                    "{rate} Hz, {noise}: {sd:?}"
                );
            }
            assert!((floor(sd) - 3f64.sqrt() * noise).abs() < 0.5 * noise);
        }
    }

    #[test]
    fn the_heart_rate_of_a_generated_record_is_found() {
        for bpm in [60.0, 90.0, 140.0] {
            let g = generate(&HeartParams {
                duration: 20.0,
                heart_rate_bpm: bpm,
                ..Default::default()
            })
            .unwrap();
            let got = heart_rate_bpm(&g.data).unwrap();
            assert!((got - bpm).abs() < 0.05 * bpm, "{bpm}: {got}");
        }
    }
}
