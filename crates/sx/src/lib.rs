//! sx: symbolic scalar expression graphs for white-box optimal control.
//!
//! In the spirit of CasADi's SX, in Rust, with no solver or domain knowledge:
//!
//! * [`Graph`]: an arena of hash-consed scalar nodes, simplified and constant-folded at
//!   construction, each recording the scope it was built in ([`Graph::scope`]); linear
//!   combinations with constant coefficients are single nodes ([`Sx::dot`]);
//! * [`Sx`]: a `Copy` expression handle with operator overloading that implements [`Scalar`], so
//!   model code is written once for `f64` and for graphs;
//! * [`ops`]: one table that defines each operation's value and partial derivatives;
//! * AD as graph -> graph transformations: [`Graph::jvp`], [`Graph::vjp`], [`Graph::jacobian`],
//!   [`Graph::hessian`], [`Graph::lagrangian_hessian`], with structural [`Sparsity`] on bitsets;
//! * [`Function`]: compilation to a flat tape with register reuse, allocation-free scalar and
//!   lane-batched evaluation, and skipping of gated scopes whose weight is exactly zero;
//! * [`export`]: DOT and versioned JSON (with import), statistics, a stable content hash, and
//!   derivatives decomposed into per-scope contributions.
//!
//! ```
//! use sx::{Graph, Function, Scalar};
//! let g = Graph::new();
//! let x = g.symbol("x");
//! let y = g.symbol("y");
//! let f = (x * y).sin() + x;
//! let j = g.jacobian(&[f], &[x, y]);
//! let fun = Function::compile("f", &g, &[x, y], &[f, j.get(0, 0), j.get(0, 1)]).unwrap();
//! let mut ws = fun.workspace();
//! let mut out = [0.0; 3];
//! fun.eval(&[0.5, 2.0], &mut out, &mut ws).unwrap();
//! assert!((out[1] - (1.0 + 2.0 * 1.0f64.cos())).abs() < 1e-15);
//! ```

pub mod ad;
pub mod export;
mod expr;
pub mod fastmath;
pub mod function;
pub mod graph;
mod mem;
pub mod ops;
pub mod scalar;
pub mod sparsity;

pub use ad::{Jacobian, Mode};
pub use function::{EvalInfo, Function, FunctionStats, Gate, Workspace, LANES};
pub use graph::{Graph, Node, NodeId, ScopeId, Sx};
pub use scalar::Scalar;
pub use sparsity::{BitSet, Sparsity};

/// Errors of graph compilation, evaluation and import.
#[derive(Debug, thiserror::Error)]
pub enum SxError {
    #[error("input {index} is not a symbol of this graph")]
    NotASymbol { index: usize },
    #[error("symbol `{name}` appears twice among the inputs (second time at {index})")]
    DuplicateInput { name: String, index: usize },
    #[error("the outputs depend on symbol `{name}`, which is not among the inputs")]
    FreeSymbol { name: String },
    #[error("an output belongs to another graph")]
    ForeignExpression,
    #[error("{0} gates; at most 64 are supported")]
    TooManyGates(usize),
    #[error("the weight of gate `{scope}` is not one of the inputs")]
    GateNotAnInput { scope: String },
    #[error("function `{function}`: {what} has size {found}, expected {expected}")]
    BufferSize { function: String, what: &'static str, expected: usize, found: usize },
    #[error("graph JSON at {position}: {message}")]
    Json { position: String, message: String },
    #[error("graph JSON version {found} is not supported (this build reads versions 1 to {supported})")]
    Version { found: u64, supported: u64 },
}
