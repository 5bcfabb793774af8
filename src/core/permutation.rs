//! Signed permutations: the linear maps that mirror a robot's joints, observations and
//! actions left to right (`robot::mirror` builds them; PPO's mirror loss applies them).

/// A signed permutation: `out[to[i]] = sign[i] * x[i]`. Mirrors are involutions, so
/// applying one twice gives the input back.
#[derive(Clone, Debug, PartialEq)]
pub struct SignedPermutation {
    pub to: Vec<usize>,
    pub sign: Vec<f64>,
}

impl SignedPermutation {
    pub fn identity(n: usize) -> SignedPermutation {
        SignedPermutation {
            to: (0..n).collect(),
            sign: vec![1.0; n],
        }
    }

    pub fn len(&self) -> usize {
        self.to.len()
    }

    pub fn is_empty(&self) -> bool {
        self.to.is_empty()
    }

    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; x.len()];
        for (i, v) in x.iter().enumerate() {
            out[self.to[i]] = self.sign[i] * v;
        }
        out
    }

    /// Applies the permutation to every row of a row-major `[rows x len]` batch.
    pub fn apply_rows(&self, batch: &[f32]) -> Vec<f32> {
        let n = self.len();
        let mut out = vec![0.0f32; batch.len()];
        for (row, o) in batch.chunks(n).zip(out.chunks_mut(n)) {
            for (i, v) in row.iter().enumerate() {
                o[self.to[i]] = self.sign[i] as f32 * v;
            }
        }
        out
    }

    /// Appends `other` acting on the entries after this one's.
    pub fn extend(&mut self, other: &SignedPermutation) {
        let off = self.len();
        self.to.extend(other.to.iter().map(|t| t + off));
        self.sign.extend(&other.sign);
    }

    /// Appends `n` entries multiplied by `sign` each, in place.
    pub fn extend_signs(&mut self, signs: &[f64]) {
        let off = self.len();
        self.to.extend((0..signs.len()).map(|i| i + off));
        self.sign.extend(signs);
    }
}
