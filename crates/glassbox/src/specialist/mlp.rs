//! The multilayer perceptron, defined once over [`Scalar`]: `f64` for training and inference, the
//! symbolic [`Sx`] to place a frozen network into the graph.
//!
//! `y = denorm(W_L tanh(... tanh(W_1 norm(z) + b_1) ...) + b_L)` with Z-score normalisation of
//! inputs and outputs (`norm(z) = (z - mean) / std`, `denorm(y) = y std + mean`), statistics
//! stored with the weights.

use crate::util::rng::Rng;
use serde::{Deserialize, Serialize};
use sx::{Graph, Scalar, Sx};

/// A dense layer `y = W x + b`, `W` row-major (`out x in`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dense {
    /// Inputs.
    pub n_in: usize,
    /// Outputs.
    pub n_out: usize,
    /// Weights, row-major `n_out x n_in`.
    pub w: Vec<f64>,
    /// Biases.
    pub b: Vec<f64>,
}

impl Dense {
    /// `W x + b`, accumulated left to right as `((w_0 x_0 + w_1 x_1) + ...) + b` ([`Scalar::dot`]:
    /// on a graph, one linear-combination node per output).
    #[inline]
    pub fn apply<S: Scalar>(&self, x: &[S]) -> Vec<S> {
        (0..self.n_out).map(|j| S::dot(x, &self.w[j * self.n_in..(j + 1) * self.n_in]) + self.b[j]).collect()
    }
}

/// Z-score statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// Per-component mean.
    pub mean: Vec<f64>,
    /// Per-component standard deviation.
    pub std: Vec<f64>,
}

impl Normalization {
    /// Means and (population) standard deviations of `rows`, each standard deviation at least
    /// 1e-12.
    pub fn of<const N: usize>(rows: &[[f64; N]]) -> Self {
        let n = rows.len().max(1) as f64;
        let mean: Vec<f64> = (0..N).map(|i| rows.iter().map(|r| r[i]).sum::<f64>() / n).collect();
        let std = (0..N)
            .map(|i| (rows.iter().map(|r| (r[i] - mean[i]).powi(2)).sum::<f64>() / n).sqrt().max(1e-12))
            .collect();
        Normalization { mean, std }
    }

    /// The identity (`mean = 0`, `std = 1`).
    pub fn identity(n: usize) -> Self {
        Normalization { mean: vec![0.0; n], std: vec![1.0; n] }
    }
}

/// A tanh MLP with normalised inputs and outputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    /// The layers, input first.
    pub layers: Vec<Dense>,
    /// Normalisation of the inputs.
    pub input: Normalization,
    /// Normalisation of the outputs.
    pub output: Normalization,
}

impl Mlp {
    /// Glorot-uniform weights and zero biases for layer sizes `sizes` (input first), identity
    /// normalisation.
    pub fn random(sizes: &[usize], seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let layers = sizes
            .windows(2)
            .map(|s| {
                let (n_in, n_out) = (s[0], s[1]);
                let a = (6.0 / (n_in + n_out) as f64).sqrt();
                let w = (0..n_in * n_out).map(|_| rng.range(-a, a)).collect();
                let b = (0..n_out).map(|_| rng.range(-0.1, 0.1)).collect();
                Dense { n_in, n_out, w, b }
            })
            .collect();
        Mlp {
            layers,
            input: Normalization::identity(sizes[0]),
            output: Normalization::identity(*sizes.last().unwrap_or(&0)),
        }
    }

    /// Number of inputs.
    pub fn n_in(&self) -> usize {
        self.layers.first().map_or(0, |l| l.n_in)
    }

    /// Number of outputs.
    pub fn n_out(&self) -> usize {
        self.layers.last().map_or(0, |l| l.n_out)
    }

    /// Layer widths, input first (`[5, 64, 64, 64, 3]`).
    pub fn sizes(&self) -> Vec<usize> {
        self.layers.iter().map(|l| l.n_in).chain([self.n_out()]).collect()
    }

    /// Normalised input.
    fn normalize<S: Scalar>(&self, z: &[S]) -> Vec<S> {
        z.iter().zip(self.input.mean.iter().zip(&self.input.std)).map(|(x, (m, s))| (*x - *m) / *s).collect()
    }

    /// Layer `k` including its activation (tanh for hidden layers, identity for the last).
    fn layer<S: Scalar>(&self, k: usize, h: &[S]) -> Vec<S> {
        let y = self.layers[k].apply(h);
        if k + 1 < self.layers.len() {
            y.into_iter().map(Scalar::tanh).collect()
        } else {
            y
        }
    }

    /// Denormalised output.
    fn denormalize<S: Scalar>(&self, y: Vec<S>) -> Vec<S> {
        y.into_iter()
            .zip(self.output.mean.iter().zip(&self.output.std))
            .map(|(v, (m, s))| v * *s + *m)
            .collect()
    }

    /// The network's output for input `z` (physical units).
    pub fn forward<S: Scalar>(&self, z: &[S]) -> Vec<S> {
        let mut h = self.normalize(z);
        for k in 0..self.layers.len() {
            h = self.layer(k, &h);
        }
        self.denormalize(h)
    }

    /// As [`Mlp::forward`] on a graph, with each layer in scope `layer[k]` (nested in the caller's
    /// scope) and the normalisations in `input_norm` and `output_norm`.
    pub fn forward_sx(&self, g: &Graph, z: &[Sx]) -> Vec<Sx> {
        let mut h = g.scope("input_norm", || self.normalize(z));
        for k in 0..self.layers.len() {
            h = g.scope(&format!("layer[{k}]"), || self.layer(k, &h));
        }
        g.scope("output_norm", || self.denormalize(h))
    }
}
