//! Running observation normalization (mean and variance over everything seen so far),
//! accumulated in f64 in a fixed order so it is reproducible and checkpointable.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Normalizer {
    pub count: f64,
    pub mean: Vec<f64>,
    /// Sum of squared deviations (Chan et al.'s parallel update).
    pub m2: Vec<f64>,
    pub clip: f64,
}

impl Normalizer {
    pub fn new(dim: usize) -> Normalizer {
        Normalizer {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
            clip: 5.0,
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Adds the rows of `batch` (`[rows x dim]`).
    pub fn update(&mut self, batch: &[f32]) {
        let d = self.dim();
        if d == 0 || batch.is_empty() {
            return;
        }
        let rows = batch.len() / d;
        let mut bmean = vec![0.0; d];
        for r in batch.chunks(d) {
            for (m, v) in bmean.iter_mut().zip(r) {
                *m += *v as f64;
            }
        }
        bmean.iter_mut().for_each(|m| *m /= rows as f64);
        let mut bm2 = vec![0.0; d];
        for r in batch.chunks(d) {
            for ((s, v), m) in bm2.iter_mut().zip(r).zip(&bmean) {
                let e = *v as f64 - m;
                *s += e * e;
            }
        }
        let (na, nb) = (self.count, rows as f64);
        let n = na + nb;
        for i in 0..d {
            let delta = bmean[i] - self.mean[i];
            self.mean[i] += delta * nb / n;
            self.m2[i] += bm2[i] + delta * delta * na * nb / n;
        }
        self.count = n;
    }

    /// Normalizes `batch` in place: (x - mean) / sqrt(var + 1e-8), clipped.
    pub fn apply(&self, batch: &mut [f32]) {
        let d = self.dim();
        if d == 0 || self.count < 2.0 {
            return;
        }
        let inv: Vec<f64> = self
            .m2
            .iter()
            .map(|s| 1.0 / (s / self.count + 1e-8).sqrt())
            .collect();
        for r in batch.chunks_mut(d) {
            for ((v, m), k) in r.iter_mut().zip(&self.mean).zip(&inv) {
                *v = (((*v as f64) - m) * k).clamp(-self.clip, self.clip) as f32;
            }
        }
    }
}
