//! Physics-informed training of MLP specialists: Adam on mini-batches with early stopping on the
//! validation set, then (protocol `hybrid`) full-batch L-BFGS with a strong-Wolfe line search
//! from the best Adam weights.
//!
//! Loss `L = L_data + lambda_phy L_phy`: `L_data` is the mean squared error on normalised outputs;
//! `L_phy` the mean squared mirror-symmetry residual on raw collocation states,
//! `Psi(vx, -vy, -omega, D, -delta) - M Psi(vx, vy, omega, D, delta)` with `M = diag(1, -1, -1)`,
//! divided by the output standard deviations (every regime satisfies it exactly). Batched `f64`
//! forward and backward passes over the flat parameter vector `theta = [W_1, b_1, W_2, ...]`.

use super::data::Dataset;
use super::gemm::{gemm_acc, Strided};
use crate::specialist::mlp::{Dense, Mlp, Normalization};
pub use crate::specialist::provenance::{Protocol, TrainReport, TrainSettings};
use crate::util::linalg::dot;
use crate::util::rng::Rng;
use crate::vehicle::{NV, NZ};

/// Where training stands (for a progress bar).
#[derive(Clone, Copy, Debug)]
pub enum Progress {
    /// In the Adam phase.
    Adam {
        /// Epochs done.
        epoch: usize,
        /// The epoch limit.
        max_epochs: usize,
        /// Validation loss of the last epoch.
        val_loss: f64,
    },
    /// In the L-BFGS phase.
    Lbfgs {
        /// Iterations done.
        iteration: usize,
        /// The iteration limit.
        max_iterations: usize,
        /// Training loss.
        loss: f64,
        /// Validation loss.
        val_loss: f64,
    },
}

/// The network's shapes and the flat parameter layout.
#[derive(Clone, Debug)]
struct Shape {
    sizes: Vec<usize>,
}

impl Shape {
    fn n_params(&self) -> usize {
        self.sizes.windows(2).map(|s| s[0] * s[1] + s[1]).sum()
    }
    fn layers(&self) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        // (offset, n_in, n_out)
        let mut off = 0;
        self.sizes.windows(2).map(move |s| {
            let o = off;
            off += s[0] * s[1] + s[1];
            (o, s[0], s[1])
        })
    }
}

/// Forward pass of a batch of normalised inputs `x` (`rows x n_in`) keeping every layer's
/// activations (for the backward pass); the last are the normalised outputs.
fn forward(shape: &Shape, theta: &[f64], x: &[f64], rows: usize, acts: &mut Vec<Vec<f64>>) {
    let n_layers = shape.sizes.len() - 1;
    crate::util::simd::with_avx2(|| forward_impl(shape, theta, x, rows, acts, 0..n_layers))
}

/// Accumulates into `grad` the gradient of `sum(dy . y)` for the batch of the last
/// [`forward`] (`dy`: the loss's derivative with respect to the normalised outputs).
fn backward(shape: &Shape, theta: &[f64], acts: &[Vec<f64>], rows: usize, dy: &[f64], grad: &mut [f64]) {
    crate::util::simd::with_avx2(|| backward_impl(shape, theta, acts, rows, dy, grad))
}

/// The layers `range` of a forward pass: `acts[l + 1]` from `acts[l]` (`acts[0] = x` when the
/// range starts at 0). Reuses the buffers in `acts`.
#[inline(always)]
fn forward_impl(
    shape: &Shape,
    theta: &[f64],
    x: &[f64],
    rows: usize,
    acts: &mut Vec<Vec<f64>>,
    range: std::ops::Range<usize>,
) {
    let n_layers = shape.sizes.len() - 1;
    acts.resize_with(n_layers + 1, Vec::new);
    if range.start == 0 {
        acts[0].clear();
        acts[0].extend_from_slice(x);
    }
    let mut wt = Vec::new();
    for (l, (off, n_in, n_out)) in shape.layers().enumerate().take(range.end).skip(range.start) {
        let (w, b) =
            (&theta[off..off + n_in * n_out], &theta[off + n_in * n_out..off + n_in * n_out + n_out]);
        // a = b + h W' row by row, W' (n_in x n_out) so the product runs along the outputs
        wt.clear();
        wt.resize(n_in * n_out, 0.0);
        for j in 0..n_out {
            for i in 0..n_in {
                wt[i * n_out + j] = w[j * n_in + i];
            }
        }
        let (done, rest) = acts.split_at_mut(l + 1);
        let a = &mut rest[0];
        a.clear();
        for _ in 0..rows {
            a.extend_from_slice(b);
        }
        gemm_acc((rows, n_out, n_in), Strided::rows(&done[l], n_in), &wt, a);
        if l + 1 < n_layers {
            a.iter_mut().for_each(|v| *v = sx::fastmath::tanh(*v));
        }
    }
}

#[inline(always)]
fn backward_impl(shape: &Shape, theta: &[f64], acts: &[Vec<f64>], rows: usize, dy: &[f64], grad: &mut [f64]) {
    let layers: Vec<_> = shape.layers().collect();
    let n_layers = layers.len();
    let mut delta = dy.to_vec();
    for l in (0..n_layers).rev() {
        let (off, n_in, n_out) = layers[l];
        let h = &acts[l];
        let w = &theta[off..off + n_in * n_out];
        {
            // dW += delta' h, db += sum of the rows of delta
            let (gw, gb) = grad[off..off + n_in * n_out + n_out].split_at_mut(n_in * n_out);
            gemm_acc((n_out, n_in, rows), Strided::transposed(&delta, n_out), h, gw);
            for dr in delta.chunks_exact(n_out) {
                gb.iter_mut().zip(dr).for_each(|(g, d)| *g += d);
            }
        }
        if l == 0 {
            break;
        }
        // back through W and the previous layer's tanh
        let mut prev = vec![0.0; rows * n_in];
        gemm_acc((rows, n_in, n_out), Strided::rows(&delta, n_out), w, &mut prev);
        for (p, a) in prev.iter_mut().zip(h) {
            *p *= 1.0 - a * a;
        }
        delta = prev;
    }
}

/// The training problem: normalised data, collocation states, the loss and its gradient.
struct Problem<'a> {
    shape: Shape,
    output: &'a Normalization,
    phy_weight: f64,
    /// [`TrainSettings::lbfgs_ridge`].
    ridge: f64,
    /// Normalised mirrored and direct collocation inputs.
    colloc: Vec<f64>,
    colloc_mirror: Vec<f64>,
    colloc_rows: usize,
}

const MIRROR_OUT: [f64; NV] = [1.0, -1.0, -1.0];

/// Rows per forward/backward block of a full-batch pass.
const ROW_BLOCK: usize = 512;

fn normalize_rows(z: &[[f64; NZ]], n: &Normalization) -> Vec<f64> {
    z.iter().flat_map(|r| (0..NZ).map(move |i| (r[i] - n.mean[i]) / n.std[i])).collect()
}

fn normalize_out(y: &[[f64; NV]], n: &Normalization) -> Vec<f64> {
    y.iter().flat_map(|r| (0..NV).map(move |i| (r[i] - n.mean[i]) / n.std[i])).collect()
}

impl Problem<'_> {
    /// `L_data + lambda L_phy` on the batch `(x, t)` (normalised) and its gradient (added to
    /// `grad`, which is zeroed first).
    fn loss_grad(&self, theta: &[f64], x: &[f64], t: &[f64], rows: usize, grad: &mut [f64]) -> f64 {
        grad.fill(0.0);
        let scale = 1.0 / (rows * NV) as f64;
        let mut loss = 0.0;
        let (mut acts, mut dy) = (Vec::new(), Vec::new());
        // blocks of rows whose activations stay in cache (a full batch is ~10 MB of them)
        for r0 in (0..rows).step_by(ROW_BLOCK) {
            let nr = ROW_BLOCK.min(rows - r0);
            forward(&self.shape, theta, &x[r0 * NZ..(r0 + nr) * NZ], nr, &mut acts);
            let y = acts.last().expect("output layer");
            data_term(y, &t[r0 * NV..(r0 + nr) * NV], scale, &mut loss, &mut dy);
            backward(&self.shape, theta, &acts, nr, &dy, grad);
        }
        if self.phy_weight > 0.0 && self.colloc_rows > 0 {
            loss += self.phy_weight * self.physics(theta, grad);
        }
        loss
    }

    /// `L_phy`, its gradient (times `lambda`) added to `grad`.
    fn physics(&self, theta: &[f64], grad: &mut [f64]) -> f64 {
        let rows = self.colloc_rows;
        let (mut a1, mut a2) = (Vec::new(), Vec::new());
        forward(&self.shape, theta, &self.colloc_mirror, rows, &mut a1);
        forward(&self.shape, theta, &self.colloc, rows, &mut a2);
        let (ym, yd) = (a1.last().expect("output"), a2.last().expect("output"));
        // r = y(m z) - M y(z) + (mean - M mean) / std, in normalised output units
        let scale = 1.0 / (rows * NV) as f64;
        let mut loss = 0.0;
        let mut d1 = vec![0.0; rows * NV];
        let mut d2 = vec![0.0; rows * NV];
        for r in 0..rows {
            for d in 0..NV {
                let m = MIRROR_OUT[d];
                let offset = (self.output.mean[d] - m * self.output.mean[d]) / self.output.std[d];
                let res = ym[r * NV + d] - m * yd[r * NV + d] + offset;
                loss += res * res * scale;
                d1[r * NV + d] = self.phy_weight * 2.0 * res * scale;
                d2[r * NV + d] = -m * self.phy_weight * 2.0 * res * scale;
            }
        }
        backward(&self.shape, theta, &a1, rows, &d1, grad);
        backward(&self.shape, theta, &a2, rows, &d2, grad);
        loss
    }

    /// Variable projection: overwrites the output layer of `theta` with the one that minimises
    /// `L + rho |W|^2` for its hidden layers, and returns `rho |W|^2`.
    ///
    /// The network is linear in its last layer, `y_d = w_d . phi(z)` with `phi = [h_L(z), 1]`,
    /// and so is the mirror residual, `w_d . (phi(m z) - M_d phi(z)) + c_d`. Each output's
    /// loss is therefore a linear least-squares problem in `w_d`, solved by its normal equations
    /// `(Phi'Phi / 3N + lambda Psi_d'Psi_d / 3R + rho I) w_d = Phi't_d / 3N - lambda c_d Psi_d'1 / 3R`.
    /// The tiny ridge `rho` (relative to the Gram's trace) keeps saturated, collinear features
    /// solvable; it is part of the objective so that values and gradients stay consistent.
    fn project_output(
        &self,
        theta: &mut [f64],
        x: &[f64],
        t: &[f64],
        rows: usize,
        stash: &mut Vec<Vec<Vec<f64>>>,
    ) -> f64 {
        let (off, h, n_out) = self.shape.layers().last().expect("output layer");
        debug_assert_eq!(n_out, NV);
        let k = h + 1;
        let n_layers = self.shape.sizes.len() - 1;
        let mut acts = Vec::new();
        let mut phi = Vec::new();
        let features = |acts: &[Vec<f64>], nr: usize, phi: &mut Vec<f64>| {
            let hl = &acts[n_layers - 1];
            phi.clear();
            for r in 0..nr {
                phi.extend_from_slice(&hl[r * h..(r + 1) * h]);
                phi.push(1.0);
            }
        };
        let gram = |a: &[f64], nr: usize, out: &mut [f64]| {
            crate::util::simd::with_avx2(|| gemm_acc((k, k, nr), Strided::transposed(a, k), a, out))
        };
        let (mut g, mut rhs) = (vec![0.0; k * k], vec![0.0; k * NV]);
        // the hidden layers once per block, kept for the loss and gradient that follow
        stash.resize_with(rows.div_ceil(ROW_BLOCK), Vec::new);
        for (b, r0) in (0..rows).step_by(ROW_BLOCK).enumerate() {
            let nr = ROW_BLOCK.min(rows - r0);
            let xb = &x[r0 * NZ..(r0 + nr) * NZ];
            crate::util::simd::with_avx2(|| {
                forward_impl(&self.shape, theta, xb, nr, &mut stash[b], 0..n_layers - 1)
            });
            features(&stash[b], nr, &mut phi);
            gram(&phi, nr, &mut g);
            let tb = &t[r0 * NV..(r0 + nr) * NV];
            crate::util::simd::with_avx2(|| {
                gemm_acc((k, NV, nr), Strided::transposed(&phi, k), tb, &mut rhs)
            });
        }
        let data_scale = 1.0 / (rows * NV) as f64;
        // the physics term's Grams for M_d = +1 (psi = phi_m - phi) and -1 (psi = phi_m + phi)
        let rc = self.colloc_rows;
        let phy = self.phy_weight > 0.0 && rc > 0;
        let (mut gp, mut gm, mut sp, mut sm) =
            (vec![0.0; k * k], vec![0.0; k * k], vec![0.0; k], vec![0.0; k]);
        if phy {
            let mut phim = Vec::new();
            forward(&self.shape, theta, &self.colloc_mirror, rc, &mut acts);
            features(&acts, rc, &mut phim);
            forward(&self.shape, theta, &self.colloc, rc, &mut acts);
            features(&acts, rc, &mut phi);
            let phic = &phi;
            let plus: Vec<f64> = phim.iter().zip(phic).map(|(a, b)| a - b).collect();
            let minus: Vec<f64> = phim.iter().zip(phic).map(|(a, b)| a + b).collect();
            gram(&plus, rc, &mut gp);
            gram(&minus, rc, &mut gm);
            for r in 0..rc {
                for i in 0..k {
                    sp[i] += plus[r * k + i];
                    sm[i] += minus[r * k + i];
                }
            }
        }
        let phy_scale = self.phy_weight / (rc.max(1) * NV) as f64;
        let trace: f64 = (0..k).map(|i| g[i * k + i]).sum::<f64>() * data_scale;
        let mut ridge = self.ridge * trace / k as f64;
        let mut a = vec![0.0; k * k];
        let mut w = vec![0.0; k];
        let mut penalty = 0.0;
        for d in 0..NV {
            let m = MIRROR_OUT[d];
            let c = (self.output.mean[d] - m * self.output.mean[d]) / self.output.std[d];
            let (gd, sd) = if m > 0.0 { (&gp, &sp) } else { (&gm, &sm) };
            loop {
                for i in 0..k * k {
                    a[i] = g[i] * data_scale + if phy { phy_scale * gd[i] } else { 0.0 };
                }
                for i in 0..k {
                    a[i * k + i] += ridge;
                    w[i] = rhs[i * NV + d] * data_scale - if phy { phy_scale * c * sd[i] } else { 0.0 };
                }
                if cholesky_solve(&mut a, k, &mut w) {
                    break;
                }
                ridge *= 100.0;
            }
            for i in 0..h {
                theta[off + d * h + i] = w[i];
            }
            theta[off + NV * h + d] = w[h];
            penalty += ridge * w.iter().map(|v| v * v).sum::<f64>();
        }
        penalty
    }

    /// [`Self::project_output`] then [`Self::loss_grad`] at the projected layer (bit for bit),
    /// reusing the hidden activations of the projection instead of a second forward pass.
    fn loss_grad_projected(
        &self,
        theta: &mut [f64],
        x: &[f64],
        t: &[f64],
        rows: usize,
        grad: &mut [f64],
        stash: &mut Vec<Vec<Vec<f64>>>,
    ) -> f64 {
        let penalty = self.project_output(theta, x, t, rows, stash);
        let n_layers = self.shape.sizes.len() - 1;
        grad.fill(0.0);
        let scale = 1.0 / (rows * NV) as f64;
        let mut loss = 0.0;
        let mut dy = Vec::new();
        for (b, r0) in (0..rows).step_by(ROW_BLOCK).enumerate() {
            let nr = ROW_BLOCK.min(rows - r0);
            let acts = &mut stash[b];
            crate::util::simd::with_avx2(|| {
                forward_impl(&self.shape, theta, &[], nr, acts, n_layers - 1..n_layers)
            });
            data_term(&acts[n_layers], &t[r0 * NV..(r0 + nr) * NV], scale, &mut loss, &mut dy);
            backward(&self.shape, theta, acts, nr, &dy, grad);
        }
        if self.phy_weight > 0.0 && self.colloc_rows > 0 {
            loss += self.phy_weight * self.physics(theta, grad);
        }
        loss + penalty
    }

    /// Data MSE on normalised outputs (no physics, no gradient).
    fn mse(&self, theta: &[f64], x: &[f64], t: &[f64], rows: usize) -> f64 {
        let mut acts = Vec::new();
        forward(&self.shape, theta, x, rows, &mut acts);
        let y = acts.last().expect("output");
        y.iter().zip(t).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / (rows * NV) as f64
    }
}

/// The data term of a block: adds `scale |y - t|^2` to `loss` and writes its derivative with
/// respect to `y` into `dy`.
fn data_term(y: &[f64], t: &[f64], scale: f64, loss: &mut f64, dy: &mut Vec<f64>) {
    dy.clear();
    dy.extend(y.iter().zip(t).map(|(a, b)| {
        *loss += (a - b) * (a - b) * scale;
        2.0 * (a - b) * scale
    }));
}

/// Solves `A x = b` in place for a symmetric positive definite `A` (`n x n`, row-major; its
/// lower triangle is overwritten by the Cholesky factor). `false` when a pivot is not positive.
fn cholesky_solve(a: &mut [f64], n: usize, b: &mut [f64]) -> bool {
    use crate::control::qp::riccati::{chol_solve, cholesky};
    cholesky(a, n) && {
        chol_solve(a, n, b);
        true
    }
}

/// The flat parameter vector `theta = [W_1, b_1, W_2, ...]` of a network (see [`to_mlp`]).
fn flat_params(mlp: &Mlp) -> Vec<f64> {
    mlp.layers.iter().flat_map(|l| l.w.iter().chain(&l.b).copied()).collect()
}

fn to_mlp(shape: &Shape, theta: &[f64], input: Normalization, output: Normalization) -> Mlp {
    let layers = shape
        .layers()
        .map(|(off, n_in, n_out)| Dense {
            n_in,
            n_out,
            w: theta[off..off + n_in * n_out].to_vec(),
            b: theta[off + n_in * n_out..off + n_in * n_out + n_out].to_vec(),
        })
        .collect();
    Mlp { layers, activations: Vec::new(), input, output }
}

/// Trains a specialist on `train`, early-stopping and reporting on `validation`.
pub fn train(
    train: &Dataset,
    validation: &Dataset,
    s: &TrainSettings,
    progress: impl FnMut(Progress),
) -> Result<(Mlp, TrainReport), crate::Error> {
    train_from(train, validation, s, None, progress)
}

/// [`train`], optionally from the result of an Adam phase already run (`start`: the network
/// and report of an Adam-only training with the same data and settings, e.g. of the `adam`
/// library): the Adam phase is then skipped, the rest is identical.
pub fn train_from(
    train: &Dataset,
    validation: &Dataset,
    s: &TrainSettings,
    start: Option<(&Mlp, &TrainReport)>,
    mut progress: impl FnMut(Progress),
) -> Result<(Mlp, TrainReport), crate::Error> {
    s.validate()?;
    if train.is_empty() || validation.is_empty() {
        return Err(crate::Error::Failed("train: the training and validation sets must not be empty".into()));
    }
    let input = Normalization::of(&train.z);
    let output = Normalization::of(&train.y);
    let mut sizes = vec![NZ];
    sizes.extend(&s.hidden);
    sizes.push(NV);
    let shape = Shape { sizes };
    let mut rng = Rng::new(s.seed);
    let init = Mlp::random(&shape.sizes, rng.next_u64());
    let mut theta = flat_params(&init);
    debug_assert_eq!(theta.len(), shape.n_params());
    let x = normalize_rows(&train.z, &input);
    let t = normalize_out(&train.y, &output);
    let xv = normalize_rows(&validation.z, &input);
    let tv = normalize_out(&validation.y, &output);
    let n = train.len();
    // collocation states: a fixed random subset of the training inputs
    let colloc_z: Vec<[f64; NZ]> =
        (0..s.collocation.min(n)).map(|_| train.z[(rng.next_u64() % n as u64) as usize]).collect();
    let mirrored: Vec<[f64; NZ]> = colloc_z.iter().map(|z| [z[0], -z[1], -z[2], z[3], -z[4]]).collect();
    let problem = Problem {
        shape: shape.clone(),
        output: &output,
        phy_weight: s.phy_weight,
        ridge: s.lbfgs_ridge,
        colloc: normalize_rows(&colloc_z, &input),
        colloc_mirror: normalize_rows(&mirrored, &input),
        colloc_rows: colloc_z.len(),
    };
    let np = theta.len();
    // Adam
    let (b1, b2, eps): (f64, f64, f64) = (0.9, 0.999, 1e-8);
    let (mut m, mut v) = (vec![0.0; np], vec![0.0; np]);
    let mut grad = vec![0.0; np];
    let mut order: Vec<usize> = (0..n).collect();
    let (mut best, mut best_val, mut since, mut step) = (theta.clone(), f64::INFINITY, 0, 0usize);
    let mut epochs = 0;
    let (mut xb, mut tb) = (Vec::with_capacity(s.batch * NZ), Vec::with_capacity(s.batch * NV));
    if let Some((mlp, report)) = start {
        let sizes = mlp.sizes();
        if sizes != shape.sizes || mlp.input != input || mlp.output != output {
            return Err(crate::Error::Failed(format!(
                "train: the starting network ({sizes:?}) does not match this data and architecture ({:?}) \
                 or its normalisation differs",
                shape.sizes
            )));
        }
        theta = flat_params(mlp);
        (best, best_val, epochs) = (theta.clone(), report.adam_best_val_loss, report.adam_epochs);
    }
    let adam_epochs = if start.is_some() { 0 } else { s.max_epochs };
    let (mut lr, mut drops) = (s.lr, 0);
    for epoch in 0..adam_epochs {
        epochs = epoch + 1;
        for i in (1..n).rev() {
            order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        for chunk in order.chunks(s.batch) {
            xb.clear();
            tb.clear();
            for &i in chunk {
                xb.extend_from_slice(&x[i * NZ..(i + 1) * NZ]);
                tb.extend_from_slice(&t[i * NV..(i + 1) * NV]);
            }
            problem.loss_grad(&theta, &xb, &tb, chunk.len(), &mut grad);
            step += 1;
            let (c1, c2) = (1.0 - b1.powi(step as i32), 1.0 - b2.powi(step as i32));
            for k in 0..np {
                m[k] = b1 * m[k] + (1.0 - b1) * grad[k];
                v[k] = b2 * v[k] + (1.0 - b2) * grad[k] * grad[k];
                theta[k] -= lr * (m[k] / c1) / ((v[k] / c2).sqrt() + eps);
            }
        }
        let val = problem.mse(&theta, &xv, &tv, validation.len());
        progress(Progress::Adam { epoch: epochs, max_epochs: s.max_epochs, val_loss: val });
        if !val.is_finite() {
            return Err(crate::Error::Failed(format!("train: validation loss is {val} at epoch {epochs}")));
        }
        if val < best_val {
            (best_val, best, since) = (val, theta.clone(), 0);
        } else {
            since += 1;
            if since >= s.patience {
                if drops == s.lr_drops {
                    break;
                }
                // a plateau: a tenth of the rate, from the best weights
                (lr, drops, since) = (lr * 0.1, drops + 1, 0);
                theta.copy_from_slice(&best);
            }
        }
    }
    theta = best;
    let (mut lbfgs_iterations, mut lbfgs_best_iteration) = (0, 0);
    if s.protocol == Protocol::Hybrid {
        // the output layer's entries of theta: L-BFGS with projection runs over the rest only
        let (off, _, _) = shape.layers().last().expect("output layer");
        let free = if s.lbfgs_projection { off } else { np };
        if s.lbfgs_projection {
            problem.project_output(&mut theta, &x, &t, n, &mut Vec::new());
        }
        // the full parameters of the last evaluation (the accepted point when progress is called)
        let full = std::cell::RefCell::new(theta.clone());
        let mut best = (problem.mse(&theta, &xv, &tv, validation.len()), theta.clone(), 0usize);
        let (mut gfull, mut stash) = (vec![0.0; np], Vec::new());
        let f = |th: &[f64], g: &mut [f64]| {
            let mut fl = full.borrow_mut();
            fl[..free].copy_from_slice(th);
            let loss = if s.lbfgs_projection {
                problem.loss_grad_projected(&mut fl, &x, &t, n, &mut gfull, &mut stash)
            } else {
                problem.loss_grad(&fl, &x, &t, n, &mut gfull)
            };
            g.copy_from_slice(&gfull[..free]);
            loss
        };
        let report = |it: usize, loss: f64, th: &[f64]| {
            let fl = full.borrow();
            // (`lbfgs` reports right after evaluating at `th`)
            debug_assert!(fl[..free].iter().zip(th).all(|(a, b)| a.to_bits() == b.to_bits()));
            let val = problem.mse(&fl, &xv, &tv, validation.len());
            progress(Progress::Lbfgs {
                iteration: it,
                max_iterations: s.lbfgs_iterations,
                loss,
                val_loss: val,
            });
            if val < best.0 {
                best = (val, fl.clone(), it);
            }
            s.lbfgs_patience.is_none_or(|p| it - best.2 < p)
        };
        let mut free_params = theta[..free].to_vec();
        lbfgs_iterations = lbfgs(f, &mut free_params, s.lbfgs_iterations, s.lbfgs_memory, report);
        if s.lbfgs_patience.is_some() {
            (theta, lbfgs_best_iteration) = (best.1, best.2);
        } else {
            theta = full.into_inner();
            theta[..free].copy_from_slice(&free_params);
            if s.lbfgs_projection {
                problem.project_output(&mut theta, &x, &t, n, &mut Vec::new());
            }
            lbfgs_best_iteration = lbfgs_iterations;
        }
    }
    let final_train_loss = problem.loss_grad(&theta, &x, &t, n, &mut grad);
    let mlp = to_mlp(&shape, &theta, input.clone(), output.clone());
    let val_rmse_normalized = problem.mse(&theta, &xv, &tv, validation.len()).sqrt();
    let mut phys = [0.0; NV];
    for (z, y) in validation.z.iter().zip(&validation.y) {
        let p = mlp.forward(z);
        for d in 0..NV {
            phys[d] += (p[d] - y[d]).powi(2);
        }
    }
    let val_rmse_physical = phys.map(|e| (e / validation.len() as f64).sqrt());
    Ok((
        mlp,
        TrainReport {
            protocol: s.protocol,
            adam_epochs: epochs,
            adam_best_val_loss: best_val,
            lbfgs_iterations,
            lbfgs_best_iteration,
            final_train_loss,
            val_rmse_normalized,
            val_rmse_physical,
        },
    ))
}

/// Limited-memory BFGS (two-loop recursion) with a strong-Wolfe line search (bracketing and
/// bisection-safeguarded cubic zoom). Minimises `f` from `x` in place; returns the iterations.
/// `progress(iteration, f, x)` is called after every step (`f` was last evaluated at that `x`)
/// and stops the iteration by returning `false`.
pub fn lbfgs(
    mut f: impl FnMut(&[f64], &mut [f64]) -> f64,
    x: &mut [f64],
    max_iter: usize,
    memory: usize,
    mut progress: impl FnMut(usize, f64, &[f64]) -> bool,
) -> usize {
    let n = x.len();
    let mut g = vec![0.0; n];
    let mut fx = f(x, &mut g);
    let (mut s_hist, mut y_hist, mut rho): (Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<f64>) =
        (vec![], vec![], vec![]);
    let mut d = vec![0.0; n];
    let (mut xt, mut gt) = (vec![0.0; n], vec![0.0; n]);
    let mut alpha_hist = vec![0.0; memory];
    for it in 0..max_iter {
        // two-loop recursion: d = -H g
        d.copy_from_slice(&g);
        let k = s_hist.len();
        for i in (0..k).rev() {
            alpha_hist[i] = rho[i] * dot(&s_hist[i], &d);
            for (dj, yj) in d.iter_mut().zip(&y_hist[i]) {
                *dj -= alpha_hist[i] * yj;
            }
        }
        if k > 0 {
            let gamma = dot(&s_hist[k - 1], &y_hist[k - 1]) / dot(&y_hist[k - 1], &y_hist[k - 1]);
            d.iter_mut().for_each(|v| *v *= gamma);
        } else {
            let gn = dot(&g, &g).sqrt().max(1e-300);
            d.iter_mut().for_each(|v| *v /= gn);
        }
        for i in 0..k {
            let beta = rho[i] * dot(&y_hist[i], &d);
            for (dj, sj) in d.iter_mut().zip(&s_hist[i]) {
                *dj += (alpha_hist[i] - beta) * sj;
            }
        }
        d.iter_mut().for_each(|v| *v = -*v);
        let mut dg0 = dot(&g, &d);
        if dg0 >= 0.0 {
            // not a descent direction: restart with steepest descent
            s_hist.clear();
            y_hist.clear();
            rho.clear();
            d.iter_mut().zip(&g).for_each(|(di, gi)| *di = -gi);
            dg0 = dot(&g, &d);
        }
        if dg0.abs() < 1e-30 {
            return it;
        }
        let Some(fa) = strong_wolfe(&mut f, x, fx, dg0, &d, &mut xt, &mut gt) else {
            return it;
        };
        update(x, &mut g, &xt, &gt, &mut s_hist, &mut y_hist, &mut rho, memory);
        fx = fa;
        if !progress(it + 1, fx, x) {
            return it + 1;
        }
    }
    max_iter
}

/// Strong-Wolfe line search along `d` from `x` (`f(x) = fx`, slope `dg0 < 0`): bracketing by
/// doubling, then bisection nudged by the slope at the low end. Leaves the accepted point and its
/// gradient in `xt`, `gt` and returns its value; without a Wolfe point, the best decreasing point
/// found; `None` when no trial decreased `f`.
fn strong_wolfe(
    f: &mut impl FnMut(&[f64], &mut [f64]) -> f64,
    x: &[f64],
    fx: f64,
    dg0: f64,
    d: &[f64],
    xt: &mut [f64],
    gt: &mut [f64],
) -> Option<f64> {
    let (c1, c2) = (1e-4, 0.9);
    let mut eval = |a: f64, xt: &mut [f64], gt: &mut [f64]| {
        for ((t, xj), dj) in xt.iter_mut().zip(x).zip(d) {
            *t = xj + a * dj;
        }
        let fv = f(xt, gt);
        (fv, dot(gt, d))
    };
    let (mut a_lo, mut f_lo, mut dg_lo) = (0.0, fx, dg0);
    let mut a = 1.0;
    let mut a_hi = f64::INFINITY;
    for _ in 0..30 {
        let (fa, dga) = eval(a, xt, gt);
        if !fa.is_finite() || fa > fx + c1 * a * dg0 || fa >= f_lo && a_hi.is_finite() {
            a_hi = a;
        } else if dga.abs() <= -c2 * dg0 {
            return Some(fa);
        } else if dga * (a_hi - a_lo) >= 0.0 && a_hi.is_finite() {
            a_hi = a_lo;
            (a_lo, f_lo, dg_lo) = (a, fa, dga);
        } else {
            (a_lo, f_lo, dg_lo) = (a, fa, dga);
        }
        a = if a_hi.is_finite() {
            let mid = 0.5 * (a_lo + a_hi);
            if dg_lo < 0.0 {
                mid
            } else {
                0.5 * (a_lo + mid)
            }
        } else {
            2.0 * a
        };
    }
    // no Wolfe point: the best low point if it decreased
    (a_lo > 0.0 && f_lo < fx).then(|| {
        eval(a_lo, xt, gt);
        f_lo
    })
}

/// Moves to the accepted point and records the curvature pair (skipped when `s'y <= 0`).
#[allow(clippy::too_many_arguments)]
fn update(
    x: &mut [f64],
    g: &mut [f64],
    xt: &[f64],
    gt: &[f64],
    s_hist: &mut Vec<Vec<f64>>,
    y_hist: &mut Vec<Vec<f64>>,
    rho: &mut Vec<f64>,
    memory: usize,
) {
    let s: Vec<f64> = xt.iter().zip(x.iter()).map(|(a, b)| a - b).collect();
    let y: Vec<f64> = gt.iter().zip(g.iter()).map(|(a, b)| a - b).collect();
    let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
    if sy > 1e-16 * s.iter().map(|v| v * v).sum::<f64>().sqrt() * y.iter().map(|v| v * v).sum::<f64>().sqrt()
    {
        if s_hist.len() == memory {
            s_hist.remove(0);
            y_hist.remove(0);
            rho.remove(0);
        }
        s_hist.push(s);
        y_hist.push(y);
        rho.push(1.0 / sy);
    }
    x.copy_from_slice(xt);
    g.copy_from_slice(gt);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::training::data::{generate, DataSettings, OperatingBox};
    use crate::vehicle::{CarParams, Regime};

    fn problem_for<'a>(
        input: &'a Normalization,
        output: &'a Normalization,
        sizes: Vec<usize>,
    ) -> Problem<'a> {
        let z = [[1.0, 0.1, -1.0, 0.5, 0.1], [1.5, -0.2, 2.0, 0.3, -0.2], [0.8, 0.05, 0.5, 0.9, 0.3]];
        let mirrored: Vec<[f64; NZ]> = z.iter().map(|z| [z[0], -z[1], -z[2], z[3], -z[4]]).collect();
        Problem {
            shape: Shape { sizes },
            output,
            phy_weight: 0.1,
            ridge: 1e-14,
            colloc: normalize_rows(&z, input),
            colloc_mirror: normalize_rows(&mirrored, input),
            colloc_rows: 3,
        }
    }

    /// The analytic gradient of the full loss (data + physics) against central differences, for
    /// several network sizes.
    #[test]
    fn gradient_matches_finite_differences() {
        let mut rng = Rng::new(9);
        for sizes in [vec![5, 3, 3], vec![5, 8, 6, 3], vec![5, 4, 4, 4, 3]] {
            let input =
                Normalization { mean: vec![1.0, 0.0, 0.0, 0.4, 0.0], std: vec![0.5, 0.2, 3.0, 0.3, 0.2] };
            let output = Normalization { mean: vec![0.3, -0.1, 2.0], std: vec![1.5, 4.0, 60.0] };
            let p = problem_for(&input, &output, sizes.clone());
            let np = p.shape.n_params();
            let theta: Vec<f64> = (0..np).map(|_| 0.5 * rng.normal()).collect();
            let rows = 4;
            let x: Vec<f64> = (0..rows * NZ).map(|_| rng.normal()).collect();
            let t: Vec<f64> = (0..rows * NV).map(|_| rng.normal()).collect();
            let mut g = vec![0.0; np];
            p.loss_grad(&theta, &x, &t, rows, &mut g);
            let mut scratch = vec![0.0; np];
            let h = 1e-6;
            for k in 0..np {
                let (mut tp, mut tm) = (theta.clone(), theta.clone());
                tp[k] += h;
                tm[k] -= h;
                let fd = (p.loss_grad(&tp, &x, &t, rows, &mut scratch)
                    - p.loss_grad(&tm, &x, &t, rows, &mut scratch))
                    / (2.0 * h);
                let tol = 1e-6 * (1.0 + fd.abs()) * (np as f64).sqrt();
                assert!((g[k] - fd).abs() <= tol, "{sizes:?} param {k}: {} vs {fd}", g[k]);
            }
        }
    }

    /// Variable projection: the projected output layer is optimal (the loss's gradient in it
    /// is `-2 rho W`, i.e. the normal equations hold), and the reduced objective's gradient in
    /// the hidden layers (the full gradient at the projected layer) matches central differences
    /// of the reduced objective, for several sizes.
    #[test]
    fn projected_output_layer_is_optimal_and_the_reduced_gradient_is_exact() {
        let mut rng = Rng::new(21);
        for sizes in [vec![5, 3, 3], vec![5, 8, 6, 3], vec![5, 6, 5, 4, 3]] {
            let input =
                Normalization { mean: vec![1.0, 0.0, 0.0, 0.4, 0.0], std: vec![0.5, 0.2, 3.0, 0.3, 0.2] };
            let output = Normalization { mean: vec![0.3, -0.1, 2.0], std: vec![1.5, 4.0, 60.0] };
            let p = problem_for(&input, &output, sizes.clone());
            let np = p.shape.n_params();
            let (off, _, _) = p.shape.layers().last().unwrap();
            let mut theta: Vec<f64> = (0..np).map(|_| 0.5 * rng.normal()).collect();
            let rows = 40;
            let x: Vec<f64> = (0..rows * NZ).map(|_| rng.normal()).collect();
            let t: Vec<f64> = (0..rows * NV).map(|_| rng.normal()).collect();
            let mut g = vec![0.0; np];
            let before = p.loss_grad(&theta, &x, &t, rows, &mut g);
            let before_norm = g[off..].iter().map(|v| v * v).sum::<f64>().sqrt();
            let mut stash = Vec::new();
            let penalty = p.project_output(&mut theta, &x, &t, rows, &mut stash);
            let after = p.loss_grad(&theta, &x, &t, rows, &mut g);
            // the fused evaluation is the same computation, bit for bit
            let mut g2 = vec![0.0; np];
            let mut theta2 = theta.clone();
            let fused = p.loss_grad_projected(&mut theta2, &x, &t, rows, &mut g2, &mut stash);
            assert_eq!(fused.to_bits(), (after + penalty).to_bits(), "{sizes:?}");
            assert!(g2.iter().zip(&g).all(|(a, b)| a.to_bits() == b.to_bits()), "{sizes:?}");
            // also over several row blocks
            let big = 2 * ROW_BLOCK + 77;
            let xl: Vec<f64> = (0..big * NZ).map(|_| rng.normal()).collect();
            let tl: Vec<f64> = (0..big * NV).map(|_| rng.normal()).collect();
            let (mut t1, mut t2) = (theta.clone(), theta.clone());
            let (mut g1, mut g3) = (vec![0.0; np], vec![0.0; np]);
            let pen = p.project_output(&mut t1, &xl, &tl, big, &mut Vec::new());
            let composed = p.loss_grad(&t1, &xl, &tl, big, &mut g1) + pen;
            let fused = p.loss_grad_projected(&mut t2, &xl, &tl, big, &mut g3, &mut stash);
            assert_eq!(fused.to_bits(), composed.to_bits(), "{sizes:?}");
            assert!(g1.iter().zip(&g3).all(|(a, b)| a.to_bits() == b.to_bits()), "{sizes:?}");
            assert!(after + penalty < before, "{sizes:?}: {after} + {penalty} vs {before}");
            let after_norm = g[off..].iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(
                after_norm <= 1e-9 * before_norm,
                "{sizes:?}: output-layer gradient {after_norm} vs {before_norm}"
            );
            // the reduced objective F(hidden) = min_W L(hidden, W) + rho |W|^2
            let reduced = |hidden: &[f64], grad: Option<&mut [f64]>| {
                let mut full = theta.clone();
                full[..off].copy_from_slice(hidden);
                let pen = p.project_output(&mut full, &x, &t, rows, &mut Vec::new());
                let mut gf = vec![0.0; np];
                let l = p.loss_grad(&full, &x, &t, rows, &mut gf) + pen;
                if let Some(gr) = grad {
                    gr.copy_from_slice(&gf[..off]);
                }
                l
            };
            let hidden = theta[..off].to_vec();
            let mut gr = vec![0.0; off];
            reduced(&hidden, Some(&mut gr));
            let h = 1e-6;
            for k in 0..off {
                let (mut hp, mut hm) = (hidden.clone(), hidden.clone());
                hp[k] += h;
                hm[k] -= h;
                let fd = (reduced(&hp, None) - reduced(&hm, None)) / (2.0 * h);
                let tol = 1e-6 * (1.0 + fd.abs()) * (np as f64).sqrt();
                assert!((gr[k] - fd).abs() <= tol, "{sizes:?} param {k}: {} vs {fd}", gr[k]);
            }
        }
    }

    #[test]
    fn lbfgs_stops_when_progress_says_so() {
        let f = |x: &[f64], g: &mut [f64]| {
            g[0] = 2.0 * (x[0] - 3.0) + 0.4 * x[1];
            g[1] = 20.0 * x[1] + 0.4 * (x[0] - 3.0);
            (x[0] - 3.0).powi(2) + 10.0 * x[1] * x[1] + 0.4 * (x[0] - 3.0) * x[1]
        };
        let mut x = vec![0.0, 1.0];
        let mut seen = 0;
        let its = lbfgs(f, &mut x, 100, 5, |it, _, _| {
            seen = it;
            it < 2
        });
        assert_eq!((its, seen), (2, 2));
    }

    #[test]
    fn lbfgs_minimises_the_rosenbrock_function() {
        let f = |x: &[f64], g: &mut [f64]| {
            let (a, b) = (x[0], x[1]);
            g[0] = -2.0 * (1.0 - a) - 400.0 * a * (b - a * a);
            g[1] = 200.0 * (b - a * a);
            (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2)
        };
        let mut x = vec![-1.2, 1.0];
        lbfgs(f, &mut x, 200, 5, |_, _, _| true);
        assert!((x[0] - 1.0).abs() < 1e-6 && (x[1] - 1.0).abs() < 1e-6, "{x:?}");
    }

    #[test]
    fn a_learning_rate_drop_goes_on_from_the_plateau_and_never_ends_worse() {
        let car = CarParams::orca();
        let data = generate(
            &car,
            &Regime::NOMINAL,
            &OperatingBox::for_car(&car),
            &DataSettings { uniform: 600, chirps: 2, ..DataSettings::quick() },
        )
        .unwrap();
        // a large rate, small batches and a short patience: the paper's Adam stops at a plateau
        // well before its epoch limit
        let plain = TrainSettings {
            protocol: Protocol::Adam,
            lr: 1e-2,
            batch: 8,
            patience: 2,
            max_epochs: 200,
            ..TrainSettings::quick()
        };
        let run = |s: &TrainSettings| {
            let mut vals = Vec::new();
            let (_, r) = train(&data.train, &data.validation, s, |p| {
                if let Progress::Adam { val_loss, .. } = p {
                    vals.push(val_loss)
                }
            })
            .unwrap();
            (r, vals)
        };
        let (r0, v0) = run(&plain);
        assert!(r0.adam_epochs < plain.max_epochs, "no plateau: {} epochs", r0.adam_epochs);
        for drops in [1, 2] {
            let (r, v) = run(&TrainSettings { lr_drops: drops, ..plain.clone() });
            // the same epochs up to the first plateau, bit for bit, then more
            assert_eq!(v[..v0.len()], v0[..], "{drops} drops: the first phase differs");
            assert!(r.adam_epochs > r0.adam_epochs, "{drops} drops: {} epochs", r.adam_epochs);
            assert!(r.adam_best_val_loss <= r0.adam_best_val_loss);
        }
        // settings: a drop changes the Adam phase; more than 10 are refused by name
        assert!(!plain.same_adam_phase(&TrainSettings { lr_drops: 1, ..plain.clone() }));
        let err = TrainSettings { lr_drops: 11, ..plain }.validate().unwrap_err().to_string();
        assert!(err.contains("train.lr_drops"), "{err}");
    }

    #[test]
    fn quick_hybrid_training_beats_adam_and_the_mlp_runs_on_the_graph() {
        let car = CarParams::orca();
        let bx = OperatingBox::for_car(&car);
        let data = generate(
            &car,
            &Regime::NOMINAL,
            &bx,
            &DataSettings { uniform: 600, chirps: 2, ..DataSettings::quick() },
        )
        .unwrap();
        let adam = TrainSettings { protocol: Protocol::Adam, ..TrainSettings::quick() };
        let (adam_mlp, ra) = train(&data.train, &data.validation, &adam, |_| {}).unwrap();
        let mut vals = Vec::new();
        let (mlp, rh) = train(&data.train, &data.validation, &TrainSettings::quick(), |p| {
            if let Progress::Lbfgs { val_loss, .. } = p {
                vals.push(val_loss)
            }
        })
        .unwrap();
        // early stopping on validation keeps the best iterate seen
        assert_eq!(vals.len(), rh.lbfgs_iterations);
        if rh.lbfgs_best_iteration > 0 {
            let best = vals[rh.lbfgs_best_iteration - 1];
            assert!(vals.iter().all(|v| *v >= best), "{vals:?}");
            assert_eq!(rh.val_rmse_normalized, best.sqrt());
        }
        assert!(
            rh.val_rmse_normalized < ra.val_rmse_normalized,
            "hybrid {} vs adam {}",
            rh.val_rmse_normalized,
            ra.val_rmse_normalized
        );
        assert!(rh.lbfgs_iterations > 0);
        // f64 and graph evaluations of the trained network agree
        let g = sx::Graph::new();
        let zs = g.symbols("z", NZ);
        let y = mlp.forward_sx(&g, &zs);
        let f = sx::Function::compile("mlp", &g, &zs, &y).unwrap();
        let z = data.validation.z[0];
        let mut out = [0.0; NV];
        f.eval(&z, &mut out, &mut f.workspace()).unwrap();
        let want = mlp.forward(&z);
        for d in 0..NV {
            assert!((out[d] - want[d]).abs() <= 1e-12 * (1.0 + want[d].abs()), "{} vs {}", out[d], want[d]);
        }
        // same seed, same network; and the same when starting from the Adam-only result
        let (mlp2, _) = train(&data.train, &data.validation, &TrainSettings::quick(), |_| {}).unwrap();
        assert_eq!(mlp, mlp2);
        let (mlp3, r3) = train_from(
            &data.train,
            &data.validation,
            &TrainSettings::quick(),
            Some((&adam_mlp, &ra)),
            |_| {},
        )
        .unwrap();
        assert_eq!(mlp, mlp3);
        assert_eq!(r3.adam_epochs, rh.adam_epochs);
    }
}
