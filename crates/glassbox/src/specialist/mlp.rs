//! The multilayer perceptron, defined once over [`Scalar`]: `f64` for training and inference, the
//! symbolic [`Sx`] to place a frozen network into the graph.
//!
//! `y = denorm(W_L s_{L-1}(... s_1(W_1 norm(z) + b_1) ...) + b_L)` with Z-score normalisation of
//! inputs and outputs (`norm(z) = (z - mean) / std`, `denorm(y) = y std + mean`), statistics
//! stored with the weights, and a hidden activation `s_k` per layer ([`Activation`]; tanh, what
//! the trainer makes, unless the network was brought from elsewhere).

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

/// A hidden layer's activation, on the graph as on `f64` (the same formula in both):
///
/// * `tanh`;
/// * `relu(x) = (x + |x|) / 2` (exact: `x` or `0`);
/// * `softplus(x) = relu(x) + ln(1 + exp(-|x|))` (stable for large `|x|`; PyTorch's default
///   `threshold = 20` returns `x` above 20, within 2.1e-9 of this);
/// * `gelu(x) = x (1 + tanh(sqrt(2 / pi) (x + 0.044715 x^3))) / 2`, the tanh form (PyTorch's
///   `nn.GELU(approximate="tanh")`; the erf form is not an operation of the graph).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `tanh(x)`.
    Tanh,
    /// `max(x, 0)`.
    Relu,
    /// `ln(1 + exp(x))`.
    Softplus,
    /// The tanh approximation of `x Phi(x)`.
    Gelu,
}

impl Activation {
    /// Every activation, by name.
    pub const ALL: [Activation; 4] =
        [Activation::Tanh, Activation::Relu, Activation::Softplus, Activation::Gelu];

    /// The name in manifests.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Tanh => "tanh",
            Activation::Relu => "relu",
            Activation::Softplus => "softplus",
            Activation::Gelu => "gelu",
        }
    }

    /// Parses a name; the error lists the valid ones.
    pub fn parse(name: &str) -> Result<Self, crate::Error> {
        Self::ALL.into_iter().find(|a| a.name() == name).ok_or_else(|| crate::Error::UnknownName {
            what: "activation".into(),
            name: name.to_string(),
            valid: Self::ALL.map(Self::name).join(", "),
        })
    }

    /// `s(x)`.
    #[inline]
    pub fn apply<S: Scalar>(self, x: S) -> S {
        let relu = |x: S| (x + x.abs()) * 0.5;
        match self {
            Activation::Tanh => x.tanh(),
            Activation::Relu => relu(x),
            Activation::Softplus => relu(x) + (S::cst(1.0) + (-x.abs()).exp()).ln(),
            Activation::Gelu => {
                let inner = (x + x * x * x * 0.044715) * (2.0 / std::f64::consts::PI).sqrt();
                x * (S::cst(1.0) + inner.tanh()) * 0.5
            }
        }
    }
}

/// An MLP with normalised inputs and outputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    /// The layers, input first.
    pub layers: Vec<Dense>,
    /// The activation after each hidden layer (one fewer than the layers); empty: tanh after
    /// every one (what the trainer makes).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub activations: Vec<Activation>,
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
            activations: Vec::new(),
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

    /// The activation after hidden layer `k`.
    pub fn activation(&self, k: usize) -> Activation {
        self.activations.get(k).copied().unwrap_or(Activation::Tanh)
    }

    /// Layer `k` including its activation (hidden layers; identity for the last).
    fn layer<S: Scalar>(&self, k: usize, h: &[S]) -> Vec<S> {
        let y = self.layers[k].apply(h);
        if k + 1 < self.layers.len() {
            let a = self.activation(k);
            y.into_iter().map(|v| a.apply(v)).collect()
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

#[cfg(test)]
mod tests {
    use super::*;

    /// For each activation, on random 5 -> 32 -> 32 -> 3 networks at random points (several
    /// seeds): the compiled graph equals the `f64` forward pass, and the graph's Jacobian equals
    /// central differences of it (tolerance scaled by the entry).
    #[test]
    fn every_activation_on_the_graph_equals_f64_and_its_jacobian_finite_differences() {
        for a in Activation::ALL {
            for seed in 0..3u64 {
                let mut mlp = Mlp::random(&[5, 32, 32, 3], 10 + seed);
                mlp.activations = vec![a, a];
                mlp.input =
                    Normalization { mean: vec![1.0, 0.0, 0.0, 0.3, 0.0], std: vec![0.5, 0.2, 2.0, 0.4, 0.2] };
                mlp.output = Normalization { mean: vec![0.1, -0.2, 0.3], std: vec![2.0, 3.0, 20.0] };
                let g = Graph::new();
                let z = g.symbols("z", 5);
                let y = mlp.forward_sx(&g, &z);
                let mut outs = y.clone();
                outs.extend(g.jacobian(&y, &z).entries);
                let f = sx::Function::compile("mlp", &g, &z, &outs).unwrap();
                let mut ws = f.workspace();
                let mut rng = Rng::new(seed);
                for _ in 0..20 {
                    let p: Vec<f64> = (0..5)
                        .map(|i| mlp.input.mean[i] + 3.0 * mlp.input.std[i] * rng.range(-1.0, 1.0))
                        .collect();
                    let mut o = vec![0.0; outs.len()];
                    f.eval(&p, &mut o, &mut ws).unwrap();
                    let want = mlp.forward(&p);
                    for i in 0..3 {
                        let tol = 1e-13 * (1.0 + want[i].abs());
                        assert!((o[i] - want[i]).abs() <= tol, "{a:?}: output {i}: {} vs {}", o[i], want[i]);
                    }
                    for c in 0..5 {
                        let h = 1e-6 * mlp.input.std[c];
                        let (mut zp, mut zm) = (p.clone(), p.clone());
                        zp[c] += h;
                        zm[c] -= h;
                        let (yp, ym) = (mlp.forward(&zp), mlp.forward(&zm));
                        for r in 0..3 {
                            let fd = (yp[r] - ym[r]) / (2.0 * h);
                            let jac = o[3 + r * 5 + c];
                            // relu's kink: a difference across it is not the one-sided slope
                            let tol =
                                1e-5 * (1.0 + jac.abs()) * if a == Activation::Relu { 1e3 } else { 1.0 };
                            assert!((fd - jac).abs() <= tol, "{a:?} d{r}/dz{c}: {jac} vs {fd}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn activation_names_round_trip_and_an_unknown_one_is_named() {
        for a in Activation::ALL {
            assert_eq!(Activation::parse(a.name()).unwrap(), a);
            assert_eq!(serde_json::to_value(a).unwrap(), serde_json::Value::from(a.name()));
        }
        let e = Activation::parse("swish").unwrap_err().to_string();
        assert!(e.contains("swish") && e.contains("gelu"), "{e}");
    }
}
