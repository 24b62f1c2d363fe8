//! Compilation of a graph to a flat instruction tape, and its evaluation.
//!
//! [`Function::compile`] takes chosen outputs of chosen input symbols and produces a tape:
//!
//! 1. the reachable subgraph becomes virtual instructions; a product used once by a sum is fused
//!    into a multiply-add; a constant operand becomes an immediate (`x * k`, `x * k + y`, ...); a
//!    linear combination becomes one dot product (`DotK`) after its first term;
//! 2. *gates* (a scope and the weight symbol that multiplies it, e.g. a specialist and its ensemble
//!    weight) are analysed: assuming the weight is exactly 0, zeros are propagated forward through
//!    products, and liveness backward; what is zero or dead when the weight is 0 can be skipped;
//! 3. the instructions are scheduled (topologically, keeping each gate's instructions contiguous),
//!    and registers are assigned by linear scan so that registers are reused after a value's last
//!    use.
//!
//! Evaluation is allocation-free into a [`Workspace`]; [`Function::eval_lanes`] runs the same tape
//! over [`LANES`] independent points at once (structure of arrays), which amortises the
//! interpretation and lets the inner loops vectorise. On x86-64 with AVX2+FMA (detected at run
//! time) multiply-adds are fused; elsewhere they are `a * b + c`. Scalar and lane evaluation use the
//! same arithmetic, so they agree bit for bit.
//!
//! Skipping: when every lane of a gate's weight input is exactly `0.0`, the gate's segments are not
//! executed and the registers through which they feed the rest are set to `0` (the true value of a
//! product with the zero weight, or a stand-in for a factor that only meets the zero weight). The result equals a
//! full evaluation with that weight 0 (`w * x` becomes `0` even where `x` would have been non-finite).

use crate::graph::{FxBuild, Graph, NodeId};
use crate::ops::Op;
use crate::{Sx, SxError};
use std::collections::HashMap;

/// Number of lanes of a lane-batched evaluation (the NMPC's 15 shooting stages fit in one call).
pub const LANES: usize = 16;

/// Tape operation codes. `K` variants take an immediate from the constant pool in `b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Code {
    Add,
    Sub,
    Mul,
    Div,
    Neg,
    Sin,
    Cos,
    Tan,
    Atan,
    Atan2,
    Tanh,
    Exp,
    Ln,
    Sqrt,
    Abs,
    Sign,
    /// `a^n`, `n = b as i32`.
    Powi,
    /// `a + k`.
    AddK,
    /// `k - a`.
    KSub,
    /// `a * k`.
    MulK,
    /// `a / k`.
    DivK,
    /// `k / a`.
    KDiv,
    /// `a * b + c`.
    Fma,
    /// `a * k + c`.
    FmaK,
    /// `c - a * b`.
    Fnma,
    /// `c - a * k`.
    FnmaK,
    /// A dot product `c + a_1 k_1 + ... + a_n k_n`, accumulated left to right with multiply-adds
    /// (exactly the chain of `FmaK` it replaces): registers `dot_regs[a..a+n]`, immediates
    /// `pool[b..b+n]`.
    DotK,
}

/// One tape instruction: `regs[dst] = code(regs[a], regs[b] or pool[b], regs[c])`.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct Instr {
    pub code: Code,
    /// Number of terms of a `DotK`.
    pub n: u16,
    pub dst: u32,
    pub a: u32,
    pub b: u32,
    pub c: u32,
}

/// A gate: instructions that only serve terms multiplied by `weight` may be skipped when the
/// weight is exactly zero. `scope` names it in audits (e.g. `specialist[3]`).
#[derive(Clone, Debug)]
pub struct Gate {
    pub scope: String,
    pub weight: Sx,
}

/// A run of instructions with the same set of gates that can skip them.
#[derive(Clone, Debug)]
struct Segment {
    start: u32,
    end: u32,
    /// Bit `g` set: the segment is skipped when gate `g` is off.
    mask: u64,
    /// Registers to zero when the segment is skipped because gate `g` is off: `(g, reg)`.
    exports: Vec<(u8, u32)>,
}

/// Where an output comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
enum OutSrc {
    Reg(u32),
    Const(f64),
}

/// Size figures of a compiled function.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FunctionStats {
    pub inputs: usize,
    pub outputs: usize,
    pub instructions: usize,
    /// Registers: inputs, constants and work registers together.
    pub registers: usize,
    /// Registers that hold constants (operands that could not be immediates).
    pub constant_registers: usize,
    /// Immediates in the constant pool.
    pub immediates: usize,
    pub segments: usize,
    /// Per gate: its scope and how many instructions it can skip.
    pub gates: Vec<(String, usize)>,
}

/// A compiled tape. Owns its data (no reference to the graph), so it is `Send` and can be used on
/// any thread.
#[derive(Clone, Debug)]
pub struct Function {
    name: String,
    n_in: usize,
    n_out: usize,
    instrs: Vec<Instr>,
    pool: Vec<f64>,
    /// Operand registers of `DotK` instructions.
    dot_regs: Vec<u32>,
    /// Constant registers and their values (filled when a workspace is created).
    const_regs: Vec<(u32, f64)>,
    n_regs: usize,
    outputs: Vec<OutSrc>,
    segments: Vec<Segment>,
    gates: Vec<(String, usize)>,
    gate_sizes: Vec<usize>,
    /// Input index of each gate's weight.
    gate_inputs: Vec<u32>,
}

/// Registers of one evaluation; create once with [`Function::workspace`] and reuse.
#[derive(Clone, Debug)]
pub struct Workspace {
    regs: Vec<f64>,
    lanes: usize,
}

/// What an evaluation did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct EvalInfo {
    /// Bit `g` set: gate `g`'s weight was exactly zero and its instructions were skipped.
    pub skipped_gates: u64,
}

// ---- compilation -------------------------------------------------------------------------------

/// A virtual instruction operand.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Opnd {
    Instr(u32),
    Input(u32),
    /// Index into the constants collected while lowering (keeps operands 8 bytes).
    Const(u32),
    None,
}

#[derive(Clone, Copy, Debug)]
struct VInstr {
    code: Code,
    a: Opnd,
    b: Opnd,
    c: Opnd,
    /// Immediate of `K` variants and the exponent of `Powi`.
    k: f64,
    /// `DotK` lowered from a linear combination: its terms `c + sum a_m k_m` are
    /// `terms[t[0]..t[1]]` of the lowering (`c` is the accumulator it starts from).
    t: [u32; 2],
}

/// No terms (every instruction but a lowered `DotK`).
const NO_TERMS: [u32; 2] = [0, 0];

impl VInstr {
    fn operands(&self) -> [Opnd; 3] {
        [self.a, self.b, self.c]
    }

    /// The terms of a lowered `DotK` (empty otherwise).
    #[inline]
    fn terms<'a>(&self, terms: &'a [(Opnd, f64)]) -> &'a [(Opnd, f64)] {
        &terms[self.t[0] as usize..self.t[1] as usize]
    }
}

fn code_of(op: Op) -> Code {
    match op {
        Op::Add => Code::Add,
        Op::Sub => Code::Sub,
        Op::Mul => Code::Mul,
        Op::Div => Code::Div,
        Op::Neg => Code::Neg,
        Op::Sin => Code::Sin,
        Op::Cos => Code::Cos,
        Op::Tan => Code::Tan,
        Op::Atan => Code::Atan,
        Op::Atan2 => Code::Atan2,
        Op::Tanh => Code::Tanh,
        Op::Exp => Code::Exp,
        Op::Ln => Code::Ln,
        Op::Sqrt => Code::Sqrt,
        Op::Abs => Code::Abs,
        Op::Sign => Code::Sign,
        Op::Powi => Code::Powi,
        Op::Const | Op::Symbol => unreachable!("leaves are not instructions"),
        Op::Lin => unreachable!("linear combinations are lowered to `DotK`"),
    }
}

impl Function {
    /// Compiles `outputs` as functions of the symbols `inputs`.
    pub fn compile(name: &str, graph: &Graph, inputs: &[Sx], outputs: &[Sx]) -> Result<Self, SxError> {
        Self::compile_gated(name, graph, inputs, outputs, &[])
    }

    /// Compiles with gates (at most 64); each gate's weight must be one of the inputs.
    pub fn compile_gated(
        name: &str,
        graph: &Graph,
        inputs: &[Sx],
        outputs: &[Sx],
        gates: &[Gate],
    ) -> Result<Self, SxError> {
        if gates.len() > 64 {
            return Err(SxError::TooManyGates(gates.len()));
        }
        // inputs: distinct symbols
        let mut input_of: HashMap<u32, u32, FxBuild> = HashMap::default();
        for (j, x) in inputs.iter().enumerate() {
            let id = match x.node_id() {
                Some(id) if x.graph_id() == Some(graph.id()) && graph.node(id).op == Op::Symbol => id,
                _ => return Err(SxError::NotASymbol { index: j }),
            };
            if input_of.insert(id.0, j as u32).is_some() {
                return Err(SxError::DuplicateInput {
                    name: graph.symbol_name(*x).unwrap_or_default(),
                    index: j,
                });
            }
        }
        for o in outputs {
            if let Some(g) = o.graph_id() {
                if g != graph.id() {
                    return Err(SxError::ForeignExpression);
                }
            }
        }
        let gate_inputs: Vec<u32> = gates
            .iter()
            .map(|g| {
                g.weight
                    .node_id()
                    .and_then(|id| input_of.get(&id.0).copied())
                    .ok_or_else(|| SxError::GateNotAnInput { scope: g.scope.clone() })
            })
            .collect::<Result<_, _>>()?;

        let (vis, terms, out_opnds, consts) = graph.with(|arena| lower(arena, &input_of, outputs));
        let vis = vis.map_err(|id| SxError::FreeSymbol {
            name: graph.symbol_name(graph.handle(id)).unwrap_or_default(),
        })?;
        let (mask, exports) = gate_masks(&vis, &terms, &out_opnds, &gate_inputs);
        let (dag, exports, out_opnds) = fuse_dots(vis, &terms, mask, exports, out_opnds);
        let order = schedule(&dag, &out_opnds);
        let mut f = assign_registers(name, inputs.len(), &dag, &out_opnds, &order, &exports, &consts);
        f.gates = gates.iter().zip(&f.gate_sizes).map(|(g, n)| (g.scope.clone(), *n)).collect();
        f.gate_inputs = gate_inputs;
        Ok(f)
    }
}

/// The virtual instructions (or the free symbol met), the terms of their `DotK`s, the outputs'
/// operands and the constants.
type Lowered = (Result<Vec<VInstr>, NodeId>, Vec<(Opnd, f64)>, Vec<Opnd>, Vec<f64>);

/// Turns the reachable subgraph into virtual instructions (with multiply-add fusion).
fn lower(arena: &crate::graph::Arena, input_of: &HashMap<u32, u32, FxBuild>, outputs: &[Sx]) -> Lowered {
    let n = arena.nodes.len();
    let (seen, uses) = crate::graph::reachable(arena, outputs.iter().filter_map(|o| o.node_id()));
    let mut uses = uses;
    for o in outputs.iter().filter_map(|o| o.node_id()) {
        uses[o.0 as usize] += 2; // outputs are never fused away
    }
    // products absorbed into a multiply-add
    let mut absorbed = crate::mem::filled(n, false);
    let single_mul = |id: NodeId, absorbed: &Vec<bool>| {
        let i = id.0 as usize;
        arena.node(id).op == Op::Mul && uses[i] == 1 && !absorbed[i]
    };
    for i in 0..n {
        if !seen[i] {
            continue;
        }
        let nd = arena.node(NodeId(i as u32));
        match nd.op {
            Op::Add => {
                if single_mul(nd.args[1], &absorbed) {
                    absorbed[nd.args[1].0 as usize] = true;
                } else if single_mul(nd.args[0], &absorbed) {
                    absorbed[nd.args[0].0 as usize] = true;
                }
            }
            Op::Sub if single_mul(nd.args[1], &absorbed) => absorbed[nd.args[1].0 as usize] = true,
            _ => {}
        }
    }
    let mut vindex = crate::mem::filled(n, u32::MAX);
    let mut vis: Vec<VInstr> = crate::mem::with_capacity(n);
    let mut terms: Vec<(Opnd, f64)> = crate::mem::with_capacity(arena.lin_len());
    let consts = std::cell::RefCell::new(crate::mem::with_capacity::<f64>(n));
    let push_const = |v: f64| {
        let mut c = consts.borrow_mut();
        c.push(v);
        Opnd::Const(c.len() as u32 - 1)
    };
    let opnd = |id: NodeId, vindex: &Vec<u32>| -> Result<Opnd, NodeId> {
        // instructions are found in the (smaller, cache-friendlier) index without touching the node
        let v = vindex[id.0 as usize];
        if v != u32::MAX {
            return Ok(Opnd::Instr(v));
        }
        let nd = arena.node(id);
        Ok(match nd.op {
            Op::Const => push_const(nd.value),
            Op::Symbol => Opnd::Input(*input_of.get(&id.0).ok_or(id)?),
            _ => Opnd::Instr(vindex[id.0 as usize]),
        })
    };
    let mut build = || -> Result<(), NodeId> {
        for i in 0..n {
            if !seen[i] || absorbed[i] {
                continue;
            }
            let nd = *arena.node(NodeId(i as u32));
            if matches!(nd.op, Op::Const | Op::Symbol) {
                opnd(NodeId(i as u32), &vindex)?; // checks that symbols are inputs
                continue;
            }
            if nd.op == Op::Lin {
                // `a_1 k_1 + ... + a_n k_n` as `a_1 k_1` (`MulK`, or `a_1` itself when `k_1 = 1`)
                // followed by one `DotK` over the other terms: the same arithmetic as the chain of
                // multiply-adds it stands for
                let (args, coefs) = arena.lin_terms(&nd);
                let x0 = opnd(args[0], &vindex)?;
                let mut acc = if coefs[0] == 1.0 && args.len() > 1 {
                    x0
                } else {
                    vis.push(VInstr {
                        code: Code::MulK,
                        a: x0,
                        b: Opnd::None,
                        c: Opnd::None,
                        k: coefs[0],
                        t: NO_TERMS,
                    });
                    Opnd::Instr(vis.len() as u32 - 1)
                };
                let mut m = 1;
                while m < args.len() {
                    let (start, end) = (terms.len() as u32, (m + MAX_DOT).min(args.len()));
                    for (&x, &k) in args[m..end].iter().zip(&coefs[m..end]) {
                        terms.push((opnd(x, &vindex)?, k));
                    }
                    let t = [start, terms.len() as u32];
                    vis.push(VInstr { code: Code::DotK, a: Opnd::None, b: Opnd::None, c: acc, k: 0.0, t });
                    acc = Opnd::Instr(vis.len() as u32 - 1);
                    m = end;
                }
                let Opnd::Instr(v) = acc else { unreachable!("a linear combination has terms") };
                vindex[i] = v;
                continue;
            }
            let a = opnd(nd.args[0], &vindex)?;
            let b = if nd.op.info().arity == 2 { opnd(nd.args[1], &vindex)? } else { Opnd::None };
            let mul_of = |id: NodeId| -> Option<(NodeId, NodeId)> {
                (absorbed[id.0 as usize]).then(|| {
                    let m = arena.node(id);
                    (m.args[0], m.args[1])
                })
            };
            let vi = match nd.op {
                Op::Add | Op::Sub => {
                    let (mul, other, sub) = if nd.op == Op::Add {
                        if let Some(m) = mul_of(nd.args[1]) {
                            (Some(m), a, false)
                        } else if let Some(m) = mul_of(nd.args[0]) {
                            (Some(m), b, false)
                        } else {
                            (None, Opnd::None, false)
                        }
                    } else {
                        (mul_of(nd.args[1]), a, true)
                    };
                    match mul {
                        Some((x, y)) => {
                            let (x, y) = (opnd(x, &vindex)?, opnd(y, &vindex)?);
                            fused(x, y, other, sub, &consts.borrow())
                        }
                        None => binary(nd.op, a, b, &consts.borrow()),
                    }
                }
                Op::Powi => {
                    let Opnd::Const(i) = b else { unreachable!("powi exponent is a constant") };
                    let k = consts.borrow()[i as usize];
                    VInstr { code: Code::Powi, a, b: Opnd::None, c: Opnd::None, k, t: NO_TERMS }
                }
                op if op.info().arity == 2 => binary(op, a, b, &consts.borrow()),
                op => VInstr { code: code_of(op), a, b: Opnd::None, c: Opnd::None, k: 0.0, t: NO_TERMS },
            };
            vindex[i] = vis.len() as u32;
            vis.push(vi);
        }
        Ok(())
    };
    let built = build();
    let outs: Vec<Opnd> = outputs
        .iter()
        .map(|o| match o.node_id() {
            None => push_const(o.constant_value().unwrap_or(f64::NAN)),
            Some(id) => opnd(id, &vindex).unwrap_or(Opnd::None),
        })
        .collect();
    (built.map(|_| vis), terms, outs, consts.into_inner())
}

/// A binary operation with at most one constant operand (two constants are folded in the graph).
fn binary(op: Op, a: Opnd, b: Opnd, consts: &[f64]) -> VInstr {
    let v = |code, a, b, k| VInstr { code, a, b, c: Opnd::None, k, t: NO_TERMS };
    let k = |i: u32| consts[i as usize];
    match (op, a, b) {
        (Op::Add, Opnd::Const(i), x) | (Op::Add, x, Opnd::Const(i)) => v(Code::AddK, x, Opnd::None, k(i)),
        (Op::Sub, x, Opnd::Const(i)) => v(Code::AddK, x, Opnd::None, -k(i)),
        (Op::Sub, Opnd::Const(i), x) => v(Code::KSub, x, Opnd::None, k(i)),
        (Op::Mul, Opnd::Const(i), x) | (Op::Mul, x, Opnd::Const(i)) => v(Code::MulK, x, Opnd::None, k(i)),
        (Op::Div, x, Opnd::Const(i)) => v(Code::DivK, x, Opnd::None, k(i)),
        (Op::Div, Opnd::Const(i), x) => v(Code::KDiv, x, Opnd::None, k(i)),
        (op, a, b) => v(code_of(op), a, b, 0.0),
    }
}

/// `x * y + c` (or `c - x * y` when `sub`).
fn fused(x: Opnd, y: Opnd, c: Opnd, sub: bool, consts: &[f64]) -> VInstr {
    let (code, codek) = if sub { (Code::Fnma, Code::FnmaK) } else { (Code::Fma, Code::FmaK) };
    match (x, y) {
        (Opnd::Const(i), z) | (z, Opnd::Const(i)) => {
            VInstr { code: codek, a: z, b: Opnd::None, c, k: consts[i as usize], t: NO_TERMS }
        }
        _ => VInstr { code, a: x, b: y, c, k: 0.0, t: NO_TERMS },
    }
}

/// Bitmask of the gates under which the instruction's value is exactly 0, given the masks of its
/// operands (`z`; a lowered `DotK`'s terms are in `terms`).
#[inline]
fn zero_mask(vi: &VInstr, terms: &[(Opnd, f64)], z: impl Fn(Opnd) -> u64) -> u64 {
    use Code::*;
    match vi.code {
        DotK => vi.terms(terms).iter().fold(z(vi.c), |m, (o, _)| m & z(*o)),
        Mul => z(vi.a) | z(vi.b),
        MulK | DivK | Div | Neg | Sin | Tan | Atan | Tanh | Sqrt | Abs | Sign => z(vi.a),
        Add | Sub => z(vi.a) & z(vi.b),
        Fma | Fnma => (z(vi.a) | z(vi.b)) & z(vi.c),
        FmaK | FnmaK => z(vi.a) & z(vi.c),
        _ => 0,
    }
}

/// Per instruction: the gates that can skip it; per gate: the skippable instructions whose
/// registers are read by instructions that still run (set to 0 when skipping).
type Masks = (Vec<u64>, Vec<Vec<u32>>);

/// All gates at once, one bit each: zeros forward (a gate's weight is 0), then liveness backward
/// (an instruction that is zero needs none of its operands; a multiply-add whose product has a zero
/// factor does not need the other factor).
fn gate_masks(vis: &[VInstr], terms: &[(Opnd, f64)], outs: &[Opnd], gate_inputs: &[u32]) -> Masks {
    let n = vis.len();
    let mut input_zero: HashMap<u32, u64, FxBuild> = HashMap::default();
    for (g, &w) in gate_inputs.iter().enumerate() {
        *input_zero.entry(w).or_default() |= 1 << g;
    }
    let mut zero = crate::mem::filled(n, 0u64);
    for i in 0..n {
        let zf = |o: Opnd| match o {
            Opnd::Instr(j) => zero[j as usize],
            Opnd::Input(j) => input_zero.get(&j).copied().unwrap_or(0),
            _ => 0,
        };
        zero[i] = zero_mask(&vis[i], terms, zf);
    }
    let all: u64 = if gate_inputs.len() == 64 { u64::MAX } else { (1u64 << gate_inputs.len()) - 1 };
    let mut live = crate::mem::filled(n, 0u64);
    let mut read = crate::mem::filled(n, 0u64);
    for o in outs {
        if let Opnd::Instr(j) = o {
            live[*j as usize] = all;
            read[*j as usize] = all;
        }
    }
    for i in (0..n).rev() {
        let kept = live[i] & !zero[i];
        if kept == 0 {
            continue;
        }
        let vi = &vis[i];
        let zf = |o: Opnd| match o {
            Opnd::Instr(j) => zero[j as usize],
            Opnd::Input(j) => input_zero.get(&j).copied().unwrap_or(0),
            _ => 0,
        };
        let fused = matches!(vi.code, Code::Fma | Code::Fnma);
        for (o, _) in vi.terms(terms) {
            if let Opnd::Instr(j) = *o {
                read[j as usize] |= kept;
                live[j as usize] |= kept;
            }
        }
        for (k, o) in vi.operands().into_iter().enumerate() {
            if let Opnd::Instr(j) = o {
                let j = j as usize;
                read[j] |= kept;
                let not_needed = match (fused, k) {
                    (true, 0) => zf(vi.b),
                    (true, 1) => zf(vi.a),
                    _ => 0,
                };
                live[j] |= kept & !not_needed;
            }
        }
    }
    let mut mask = crate::mem::filled(n, 0u64);
    let mut exports = vec![Vec::new(); gate_inputs.len()];
    for i in 0..n {
        mask[i] = (zero[i] | !live[i]) & all;
        let mut ex = mask[i] & read[i];
        while ex != 0 {
            let g = ex.trailing_zeros() as usize;
            exports[g].push(i as u32);
            ex &= ex - 1;
        }
    }
    (mask, exports)
}

/// The instruction DAG after dot-product fusion, operands in CSR form.
struct Dag {
    vis: Vec<VInstr>,
    start: Vec<u32>,
    /// Per instruction: `[a, b, c]`, or for `DotK` `[c, a_1, ..., a_n]`.
    ops: Vec<Opnd>,
    /// Immediates of the `DotK` terms, aligned with their operands `ops[start + 1..]`.
    dot_k: Vec<f64>,
    dot_k_start: Vec<u32>,
    mask: Vec<u64>,
}

impl Dag {
    #[inline]
    fn ops(&self, i: usize) -> &[Opnd] {
        &self.ops[self.start[i] as usize..self.start[i + 1] as usize]
    }
    fn len(&self) -> usize {
        self.vis.len()
    }
}

/// Longest dot product fused into one instruction.
const MAX_DOT: usize = u16::MAX as usize;

/// Fuses chains `acc_m = a_m k_m + acc_{m-1}` (each link used once, by the next, within one gate
/// mask) into one `DotK`: the accumulator stays in machine registers instead of going through the
/// register file at every term. Renumbers instructions, exports and outputs.
fn fuse_dots(
    vis: Vec<VInstr>,
    terms: &[(Opnd, f64)],
    mask: Vec<u64>,
    exports: Vec<Vec<u32>>,
    outs: Vec<Opnd>,
) -> (Dag, Vec<Vec<u32>>, Vec<Opnd>) {
    let n = vis.len();
    let mut uses = crate::mem::filled(n, 0u32);
    for vi in &vis {
        for o in vi.operands().into_iter().chain(vi.terms(terms).iter().map(|t| t.0)) {
            if let Opnd::Instr(j) = o {
                uses[j as usize] += 1;
            }
        }
    }
    for o in &outs {
        if let Opnd::Instr(j) = o {
            uses[*j as usize] += 2;
        }
    }
    // the gate mask of the value a term multiplies: a chain is cut where it changes, so that a
    // shared accumulation (e.g. of input adjoints over specialists) consumes each gate's terms as
    // soon as that gate's region has run
    let term_mask = |i: usize| match vis[i].a {
        Opnd::Instr(j) => mask[j as usize],
        _ => 0,
    };
    // prev[i]: the chain link that FmaK i absorbs
    let mut prev = crate::mem::filled(n, u32::MAX);
    let mut absorbed = crate::mem::filled(n, false);
    let mut len = crate::mem::filled(n, 1u32);
    for i in 0..n {
        if vis[i].code != Code::FmaK {
            continue;
        }
        if let Opnd::Instr(j) = vis[i].c {
            let j = j as usize;
            if vis[j].code == Code::FmaK
                && uses[j] == 1
                && mask[j] == mask[i]
                && term_mask(j) == term_mask(i)
                && (len[j] as usize) < MAX_DOT
            {
                prev[i] = j as u32;
                absorbed[j] = true;
                len[i] = len[j] + 1;
            }
        }
    }
    let mut new_index = crate::mem::filled(n, u32::MAX);
    let mut count = 0u32;
    for i in 0..n {
        if !absorbed[i] {
            new_index[i] = count;
            count += 1;
        }
    }
    let remap = |o: Opnd| match o {
        Opnd::Instr(j) => Opnd::Instr(new_index[j as usize]),
        o => o,
    };
    let mut dag = Dag {
        vis: crate::mem::with_capacity(count as usize),
        start: vec![0],
        // three per instruction, one more per link absorbed into a dot product, and the terms
        ops: crate::mem::with_capacity(3 * count as usize + (n - count as usize) + terms.len()),
        dot_k: crate::mem::with_capacity(count as usize + terms.len()),
        dot_k_start: crate::mem::with_capacity(count as usize),
        mask: crate::mem::with_capacity(count as usize),
    };
    let mut chain: Vec<usize> = Vec::new();
    for i in 0..n {
        if absorbed[i] {
            continue;
        }
        let vi = vis[i];
        dag.dot_k_start.push(dag.dot_k.len() as u32);
        if prev[i] != u32::MAX {
            chain.clear();
            let mut j = i;
            loop {
                chain.push(j);
                if prev[j] == u32::MAX {
                    break;
                }
                j = prev[j] as usize;
            }
            chain.reverse();
            dag.ops.push(remap(vis[chain[0]].c));
            for &m in &chain {
                dag.ops.push(remap(vis[m].a));
                dag.dot_k.push(vis[m].k);
            }
            dag.vis.push(VInstr {
                code: Code::DotK,
                a: Opnd::None,
                b: Opnd::None,
                c: Opnd::None,
                k: 0.0,
                t: NO_TERMS,
            });
        } else if vi.code == Code::DotK {
            dag.ops.push(remap(vi.c));
            for &(o, k) in vi.terms(terms) {
                dag.ops.push(remap(o));
                dag.dot_k.push(k);
            }
            dag.vis.push(VInstr { t: NO_TERMS, ..vi });
        } else {
            dag.ops.extend([remap(vi.a), remap(vi.b), remap(vi.c)]);
            dag.vis.push(vi);
        }
        dag.start.push(dag.ops.len() as u32);
        dag.mask.push(mask[i]);
    }
    let exports = exports
        .into_iter()
        .map(|ex| ex.into_iter().map(|i| new_index[i as usize]).filter(|&i| i != u32::MAX).collect())
        .collect();
    let outs = outs.into_iter().map(remap).collect();
    (dag, exports, outs)
}

/// Execution order. Gate by gate, a depth-first post-order from the values that leave the gate's
/// region (operands before users, one operand subtree at a time, which keeps few values live);
/// after each region, every common instruction that has become ready runs at once, so that what a
/// gate hands to shared accumulations (the blend, the input adjoints) dies early. Gates are taken in
/// the order in which the shared accumulations consume them. Each gate's instructions are
/// contiguous, up to work it shares.
fn schedule(dag: &Dag, outs: &[Opnd]) -> Vec<u32> {
    let n = dag.len();
    let mask = &dag.mask[..];
    let instr_ops = |i: usize| {
        dag.ops(i).iter().filter_map(|o| if let Opnd::Instr(j) = o { Some(*j as usize) } else { None })
    };
    // users (CSR, one entry per operand occurrence) and pending operand counts
    let mut start = vec![0u32; n + 1];
    for i in 0..n {
        for j in instr_ops(i) {
            start[j + 1] += 1;
        }
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut users = vec![0u32; start[n] as usize];
    let mut pending = crate::mem::filled(n, 0u32);
    for i in 0..n {
        for j in instr_ops(i) {
            users[fill[j] as usize] = i as u32;
            fill[j] += 1;
            pending[i] += 1;
        }
    }
    // roots of each gate's region: its instructions read by an instruction with another mask
    let n_gates = mask
        .iter()
        .fold(0u64, |a, m| a | m)
        .count_ones()
        .max(64 - mask.iter().fold(0u64, |a, m| a | m).leading_zeros()) as usize;
    let mut roots: Vec<Vec<u32>> = vec![Vec::new(); n_gates];
    let mut key = vec![u32::MAX; n_gates];
    for i in 0..n {
        if mask[i] == 0 {
            continue;
        }
        let g = mask[i].trailing_zeros() as usize;
        let mut is_root = false;
        for &u in &users[start[i] as usize..start[i + 1] as usize] {
            if mask[u as usize] != mask[i] {
                is_root = true;
                if mask[u as usize] == 0 {
                    key[g] = key[g].min(u);
                }
            }
        }
        if is_root {
            roots[g].push(i as u32);
        }
    }
    let mut gate_order: Vec<usize> = (0..n_gates).collect();
    gate_order.sort_by_key(|&g| (key[g], g));

    struct State<'a> {
        done: Vec<bool>,
        order: Vec<u32>,
        pending: Vec<u32>,
        ready: Vec<u32>,
        users: &'a [u32],
        start: &'a [u32],
        mask: &'a [u64],
    }
    impl State<'_> {
        fn emit(&mut self, i: u32) {
            self.done[i as usize] = true;
            self.order.push(i);
            for k in self.start[i as usize]..self.start[i as usize + 1] {
                let u = self.users[k as usize] as usize;
                self.pending[u] -= 1;
                if self.pending[u] == 0 && self.mask[u] == 0 {
                    self.ready.push(u as u32);
                }
            }
        }
        fn dfs(&mut self, root: u32, dag: &Dag) {
            if self.done[root as usize] {
                return;
            }
            // (the operand index is a u32: a `DotK` can have up to `MAX_DOT` operands)
            let mut stack: Vec<(u32, u32)> = vec![(root, 0)];
            while let Some(top) = stack.last_mut() {
                let (i, k) = (top.0, top.1);
                let ops = dag.ops(i as usize);
                if (k as usize) < ops.len() {
                    top.1 += 1;
                    if let Opnd::Instr(j) = ops[k as usize] {
                        if !self.done[j as usize] {
                            stack.push((j, 0));
                        }
                    }
                } else {
                    stack.pop();
                    if !self.done[i as usize] {
                        self.emit(i);
                        // shared work that just became ready runs now, so its operands die early
                        self.drain();
                    }
                }
            }
        }
        fn drain(&mut self) {
            while let Some(u) = self.ready.pop() {
                if !self.done[u as usize] {
                    self.emit(u);
                }
            }
        }
    }
    let mut st = State {
        done: crate::mem::filled(n, false),
        order: crate::mem::with_capacity(n),
        ready: (0..n as u32).rev().filter(|&i| pending[i as usize] == 0 && mask[i as usize] == 0).collect(),
        pending,
        users: &users,
        start: &start,
        mask,
    };
    st.drain();
    for g in gate_order {
        for &r in &roots[g] {
            st.dfs(r, dag);
        }
        st.drain();
    }
    for o in outs {
        if let Opnd::Instr(j) = o {
            st.dfs(*j, dag);
        }
    }
    st.drain();
    debug_assert_eq!(st.order.len(), n, "every instruction is reachable from the outputs");
    interleave(dag, &st.order, &users, &start)
}

/// Latency, in instructions, that a result should have before it is read (a multiply-add takes
/// about 4 cycles; the interpreter's loads and stores add to it).
const LATENCY: u32 = 4;
/// How far ahead of the depth-first order the list scheduler may look.
const WINDOW: usize = 8;

/// List scheduling for instruction-level parallelism: walks the depth-first `order` and, at every
/// step, runs the first ready instruction (in that order, within a window) whose operands were
/// computed at least [`LATENCY`] steps earlier, so that independent chains (the neurons of a layer)
/// interleave instead of each waiting on its own previous result. Values are unchanged: only
/// independent instructions are reordered.
fn interleave(dag: &Dag, order: &[u32], users: &[u32], start: &[u32]) -> Vec<u32> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    let n = order.len();
    let mut rank = crate::mem::filled(n, 0u32);
    for (r, &i) in order.iter().enumerate() {
        rank[i as usize] = r as u32;
    }
    let mut pending = crate::mem::filled(n, 0u32);
    let mut heap: BinaryHeap<Reverse<u32>> = BinaryHeap::new();
    for i in 0..n {
        pending[i] = dag.ops(i).iter().filter(|o| matches!(o, Opnd::Instr(_))).count() as u32;
        if pending[i] == 0 {
            heap.push(Reverse(rank[i]));
        }
    }
    let mut at = crate::mem::filled(n, 0u32);
    let mut out = crate::mem::with_capacity(n);
    let mut held: Vec<u32> = Vec::with_capacity(WINDOW);
    while out.len() < n {
        let t = out.len() as u32;
        held.clear();
        let mut pick = None;
        while let Some(Reverse(r)) = heap.pop() {
            let i = order[r as usize] as usize;
            let ok = dag.ops(i).iter().all(|o| match o {
                Opnd::Instr(j) => at[*j as usize] + LATENCY <= t,
                _ => true,
            });
            if ok {
                pick = Some(r);
                break;
            }
            held.push(r);
            if held.len() == WINDOW {
                break;
            }
        }
        let r = match pick {
            Some(r) => r,
            None => {
                // nothing has its operands ready long enough: take the earliest in the order
                let first = held.iter().copied().min().expect("the heap holds ready instructions");
                held.retain(|&h| h != first);
                first
            }
        };
        for &h in &held {
            heap.push(Reverse(h));
        }
        let i = order[r as usize];
        at[i as usize] = t;
        out.push(i);
        for &u in &users[start[i as usize] as usize..start[i as usize + 1] as usize] {
            pending[u as usize] -= 1;
            if pending[u as usize] == 0 {
                heap.push(Reverse(rank[u as usize]));
            }
        }
    }
    out
}

fn assign_registers(
    name: &str,
    n_in: usize,
    dag: &Dag,
    outs: &[Opnd],
    order: &[u32],
    exports: &[Vec<u32>],
    consts: &[f64],
) -> Function {
    let n = dag.len();
    let mask = &dag.mask;
    // constant registers and the immediate pool
    let mut const_reg: HashMap<u64, u32, FxBuild> = HashMap::default();
    let mut const_regs = Vec::new();
    let mut pool_index: HashMap<u64, u32, FxBuild> = HashMap::default();
    let mut pool = crate::mem::with_capacity(dag.dot_k.len() + n);
    let mut next = n_in as u32;
    for i in 0..n {
        for &o in dag.ops(i) {
            if let Opnd::Const(i) = o {
                let v = consts[i as usize];
                const_reg.entry(v.to_bits()).or_insert_with(|| {
                    const_regs.push((next, v));
                    next += 1;
                    next - 1
                });
            }
        }
    }
    // last use of every instruction's value, in schedule positions
    let mut pos = crate::mem::filled(n, 0u32);
    for (p, &i) in order.iter().enumerate() {
        pos[i as usize] = p as u32;
    }
    let mut last = crate::mem::filled(n, 0u32);
    for (p, &i) in order.iter().enumerate() {
        for &o in dag.ops(i as usize) {
            if let Opnd::Instr(j) = o {
                last[j as usize] = last[j as usize].max(p as u32);
            }
        }
    }
    for o in outs {
        if let Opnd::Instr(j) = o {
            last[*j as usize] = u32::MAX;
        }
    }
    let mut reg = crate::mem::filled(n, u32::MAX);
    let mut free: Vec<u32> = Vec::new();
    let mut n_regs = next;
    let mut instrs = crate::mem::with_capacity(n);
    let reg_of = |o: Opnd, reg: &Vec<u32>| match o {
        Opnd::Instr(j) => reg[j as usize],
        Opnd::Input(j) => j,
        Opnd::Const(i) => const_reg[&consts[i as usize].to_bits()],
        Opnd::None => 0,
    };
    let mut dot_regs = crate::mem::with_capacity(dag.dot_k.len());
    for (p, &i) in order.iter().enumerate() {
        let vi = &dag.vis[i as usize];
        let ops = dag.ops(i as usize);
        let (a, b, c, nterms) = if vi.code == Code::DotK {
            let (a, b) = (dot_regs.len() as u32, pool.len() as u32);
            let k0 = dag.dot_k_start[i as usize] as usize;
            for (m, o) in ops[1..].iter().enumerate() {
                dot_regs.push(reg_of(*o, &reg));
                pool.push(dag.dot_k[k0 + m]);
            }
            (a, b, reg_of(ops[0], &reg), (ops.len() - 1) as u16)
        } else {
            let uses_k = matches!(
                vi.code,
                Code::AddK | Code::KSub | Code::MulK | Code::DivK | Code::KDiv | Code::FmaK | Code::FnmaK
            );
            let b = if uses_k {
                *pool_index.entry(vi.k.to_bits()).or_insert_with(|| {
                    pool.push(vi.k);
                    pool.len() as u32 - 1
                })
            } else if vi.code == Code::Powi {
                vi.k as i32 as u32
            } else {
                reg_of(ops[1], &reg)
            };
            (reg_of(ops[0], &reg), b, reg_of(ops[2], &reg), 0)
        };
        // operands whose last use is here are freed before the result is placed: dst may alias them
        for (k, o) in ops.iter().enumerate() {
            if let Opnd::Instr(j) = *o {
                if last[j as usize] == p as u32 && !ops[..k].contains(o) {
                    free.push(reg[j as usize]);
                }
            }
        }
        let dst = free.pop().unwrap_or_else(|| {
            n_regs += 1;
            n_regs - 1
        });
        reg[i as usize] = dst;
        instrs.push(Instr { code: vi.code, n: nterms, dst, a, b, c });
    }
    // segments: runs of equal masks, with their exports
    let mut segments: Vec<Segment> = Vec::new();
    for (p, &i) in order.iter().enumerate() {
        let m = mask[i as usize];
        match segments.last_mut() {
            Some(s) if s.mask == m => s.end = p as u32 + 1,
            _ => segments.push(Segment { start: p as u32, end: p as u32 + 1, mask: m, exports: Vec::new() }),
        }
    }
    let seg_of = |p: u32| segments.partition_point(|s| s.end <= p);
    let mut seg_exports: Vec<Vec<(u8, u32)>> = vec![Vec::new(); segments.len()];
    for (g, ex) in exports.iter().enumerate() {
        for &i in ex {
            seg_exports[seg_of(pos[i as usize])].push((g as u8, reg[i as usize]));
        }
    }
    for (s, e) in segments.iter_mut().zip(seg_exports) {
        s.exports = e;
    }
    let gate_sizes = (0..exports.len()).map(|g| mask.iter().filter(|m| *m >> g & 1 == 1).count()).collect();
    let outputs = outs
        .iter()
        .map(|o| match *o {
            Opnd::Const(i) => OutSrc::Const(consts[i as usize]),
            o => OutSrc::Reg(reg_of(o, &reg)),
        })
        .collect();
    Function {
        name: name.to_string(),
        n_in,
        n_out: outs.len(),
        instrs,
        pool,
        dot_regs,
        const_regs,
        n_regs: n_regs as usize,
        outputs,
        segments,
        gates: Vec::new(),
        gate_sizes,
        gate_inputs: Vec::new(),
    }
}

// ---- evaluation --------------------------------------------------------------------------------

/// Multiply-add flavour: fused (hardware FMA) or separate multiply and add.
trait Arith {
    fn fma(a: f64, b: f64, c: f64) -> f64;
}
struct Fused;
struct Unfused;
impl Arith for Fused {
    #[inline(always)]
    fn fma(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}
impl Arith for Unfused {
    #[inline(always)]
    fn fma(a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }
}

/// Runs `instrs` over `L` lanes. Register indices were produced by the compiler and are in range.
#[inline(always)]
fn exec<const L: usize, A: Arith>(instrs: &[Instr], pool: &[f64], dot_regs: &[u32], regs: &mut [[f64; L]]) {
    debug_assert!(instrs.iter().all(|i| (i.dst as usize) < regs.len()));
    for ins in instrs {
        // SAFETY: `Function` only holds tapes built by `assign_registers`, whose register indices are
        // below `n_regs` (= regs.len(), checked by the callers) and whose pool and `dot_regs` ranges
        // are in bounds.
        if ins.code == Code::DotK {
            unsafe {
                let n = ins.n as usize;
                let rs = dot_regs.get_unchecked(ins.a as usize..ins.a as usize + n);
                let ks = pool.get_unchecked(ins.b as usize..ins.b as usize + n);
                let mut r = *regs.get_unchecked(ins.c as usize);
                for (&ri, &k) in rs.iter().zip(ks) {
                    let x = *regs.get_unchecked(ri as usize);
                    for l in 0..L {
                        r[l] = A::fma(x[l], k, r[l]);
                    }
                }
                *regs.get_unchecked_mut(ins.dst as usize) = r;
            }
            continue;
        }
        // SAFETY: as above.
        let r = unsafe {
            let a = *regs.get_unchecked(ins.a as usize);
            let reg = |k: u32| *regs.get_unchecked(k as usize);
            let k = || *pool.get_unchecked(ins.b as usize);
            let mut r = [0.0f64; L];
            macro_rules! lanes {
                (|$l:ident| $e:expr) => {
                    for $l in 0..L {
                        r[$l] = $e;
                    }
                };
            }
            match ins.code {
                Code::Add => {
                    let b = reg(ins.b);
                    lanes!(|l| a[l] + b[l])
                }
                Code::Sub => {
                    let b = reg(ins.b);
                    lanes!(|l| a[l] - b[l])
                }
                Code::Mul => {
                    let b = reg(ins.b);
                    lanes!(|l| a[l] * b[l])
                }
                Code::Div => {
                    let b = reg(ins.b);
                    lanes!(|l| a[l] / b[l])
                }
                Code::Neg => lanes!(|l| -a[l]),
                Code::Sin => lanes!(|l| a[l].sin()),
                Code::Cos => lanes!(|l| a[l].cos()),
                Code::Tan => lanes!(|l| a[l].tan()),
                Code::Atan => lanes!(|l| a[l].atan()),
                Code::Atan2 => {
                    let b = reg(ins.b);
                    lanes!(|l| a[l].atan2(b[l]))
                }
                Code::Tanh => lanes!(|l| crate::fastmath::tanh(a[l])),
                Code::Exp => lanes!(|l| a[l].exp()),
                Code::Ln => lanes!(|l| a[l].ln()),
                Code::Sqrt => lanes!(|l| a[l].sqrt()),
                Code::Abs => lanes!(|l| a[l].abs()),
                Code::Sign => lanes!(|l| crate::ops::sign(a[l], 0.0)),
                Code::Powi => {
                    let n = ins.b as i32;
                    lanes!(|l| a[l].powi(n))
                }
                Code::AddK => {
                    let k = k();
                    lanes!(|l| a[l] + k)
                }
                Code::KSub => {
                    let k = k();
                    lanes!(|l| k - a[l])
                }
                Code::MulK => {
                    let k = k();
                    lanes!(|l| a[l] * k)
                }
                Code::DivK => {
                    let k = k();
                    lanes!(|l| a[l] / k)
                }
                Code::KDiv => {
                    let k = k();
                    lanes!(|l| k / a[l])
                }
                Code::Fma => {
                    let (b, c) = (reg(ins.b), reg(ins.c));
                    lanes!(|l| A::fma(a[l], b[l], c[l]))
                }
                Code::FmaK => {
                    let (k, c) = (k(), reg(ins.c));
                    lanes!(|l| A::fma(a[l], k, c[l]))
                }
                Code::Fnma => {
                    let (b, c) = (reg(ins.b), reg(ins.c));
                    lanes!(|l| A::fma(-a[l], b[l], c[l]))
                }
                Code::FnmaK => {
                    let (k, c) = (k(), reg(ins.c));
                    lanes!(|l| A::fma(-a[l], k, c[l]))
                }
                Code::DotK => unreachable!("handled above"),
            }
            r
        };
        // SAFETY: as above.
        unsafe { *regs.get_unchecked_mut(ins.dst as usize) = r };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn exec_avx2<const L: usize>(instrs: &[Instr], pool: &[f64], dot_regs: &[u32], regs: &mut [[f64; L]]) {
    exec::<L, Fused>(instrs, pool, dot_regs, regs)
}

/// Whether this machine runs the fused (AVX2 + FMA) interpreter.
pub fn uses_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static DETECTED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *DETECTED.get_or_init(|| is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[inline]
fn dispatch<const L: usize>(instrs: &[Instr], pool: &[f64], dot_regs: &[u32], regs: &mut [[f64; L]]) {
    #[cfg(target_arch = "x86_64")]
    if uses_fma() {
        // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
        unsafe { exec_avx2::<L>(instrs, pool, dot_regs, regs) };
        return;
    }
    exec::<L, Unfused>(instrs, pool, dot_regs, regs)
}

impl Function {
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn n_inputs(&self) -> usize {
        self.n_in
    }
    pub fn n_outputs(&self) -> usize {
        self.n_out
    }
    /// The instructions, in execution order.
    pub fn instructions(&self) -> &[Instr] {
        &self.instrs
    }

    /// Size figures.
    pub fn stats(&self) -> FunctionStats {
        FunctionStats {
            inputs: self.n_in,
            outputs: self.n_out,
            instructions: self.instrs.len(),
            registers: self.n_regs,
            constant_registers: self.const_regs.len(),
            immediates: self.pool.len(),
            segments: self.segments.len(),
            gates: self.gates.clone(),
        }
    }

    /// A workspace for scalar evaluation.
    pub fn workspace(&self) -> Workspace {
        self.workspace_lanes(1)
    }

    /// A workspace for lane-batched evaluation ([`LANES`] lanes).
    pub fn lane_workspace(&self) -> Workspace {
        self.workspace_lanes(LANES)
    }

    fn workspace_lanes(&self, lanes: usize) -> Workspace {
        let mut regs = vec![0.0; self.n_regs.max(1) * lanes];
        for &(r, v) in &self.const_regs {
            regs[r as usize * lanes..(r as usize + 1) * lanes].fill(v);
        }
        Workspace { regs, lanes }
    }

    fn check(&self, ws: &Workspace, lanes: usize, ni: usize, no: usize) -> Result<(), SxError> {
        let size = |what: &'static str, expected: usize, found: usize| {
            if expected == found {
                Ok(())
            } else {
                Err(SxError::BufferSize { function: self.name.clone(), what, expected, found })
            }
        };
        size("workspace lanes", lanes, ws.lanes)?;
        size("workspace registers", self.n_regs.max(1) * lanes, ws.regs.len())?;
        size("inputs", self.n_in * lanes, ni)?;
        size("outputs", self.n_out * lanes, no)
    }

    /// Evaluates at one point: `outputs[i] = f_i(inputs)`. Skips gates whose weight is 0.
    pub fn eval(&self, inputs: &[f64], outputs: &mut [f64], ws: &mut Workspace) -> Result<EvalInfo, SxError> {
        self.check(ws, 1, inputs.len(), outputs.len())?;
        Ok(self.run::<1>(inputs, outputs, ws, true))
    }

    /// As [`Function::eval`], never skipping (the reference for the skipping logic).
    pub fn eval_full(&self, inputs: &[f64], outputs: &mut [f64], ws: &mut Workspace) -> Result<(), SxError> {
        self.check(ws, 1, inputs.len(), outputs.len())?;
        self.run::<1>(inputs, outputs, ws, false);
        Ok(())
    }

    /// Evaluates at [`LANES`] points at once. Layout is input-major structure of arrays:
    /// `inputs[j * LANES + l]` is input `j` at lane `l`, likewise `outputs[i * LANES + l]`.
    /// A gate is skipped when its weight is 0 in every lane.
    pub fn eval_lanes(
        &self,
        inputs: &[f64],
        outputs: &mut [f64],
        ws: &mut Workspace,
    ) -> Result<EvalInfo, SxError> {
        self.check(ws, LANES, inputs.len(), outputs.len())?;
        Ok(self.run::<LANES>(inputs, outputs, ws, true))
    }

    /// As [`Function::eval_lanes`], never skipping.
    pub fn eval_lanes_full(
        &self,
        inputs: &[f64],
        outputs: &mut [f64],
        ws: &mut Workspace,
    ) -> Result<(), SxError> {
        self.check(ws, LANES, inputs.len(), outputs.len())?;
        self.run::<LANES>(inputs, outputs, ws, false);
        Ok(())
    }

    fn run<const L: usize>(
        &self,
        inputs: &[f64],
        outputs: &mut [f64],
        ws: &mut Workspace,
        skip: bool,
    ) -> EvalInfo {
        let (regs, _) = ws.regs.as_chunks_mut::<L>();
        for j in 0..self.n_in {
            regs[j].copy_from_slice(&inputs[j * L..(j + 1) * L]);
        }
        let mut off = 0u64;
        if skip {
            for (g, &w) in self.gate_inputs.iter().enumerate() {
                if regs[w as usize].iter().all(|&v| v == 0.0) {
                    off |= 1 << g;
                }
            }
        }
        if off == 0 {
            dispatch::<L>(&self.instrs, &self.pool, &self.dot_regs, regs);
        } else {
            for s in &self.segments {
                if s.mask & off != 0 {
                    for &(g, r) in &s.exports {
                        if off >> g & 1 == 1 {
                            regs[r as usize] = [0.0; L];
                        }
                    }
                } else {
                    dispatch::<L>(
                        &self.instrs[s.start as usize..s.end as usize],
                        &self.pool,
                        &self.dot_regs,
                        regs,
                    );
                }
            }
        }
        for (i, o) in self.outputs.iter().enumerate() {
            let dst = &mut outputs[i * L..(i + 1) * L];
            match *o {
                OutSrc::Reg(r) => dst.copy_from_slice(&regs[r as usize]),
                OutSrc::Const(v) => dst.fill(v),
            }
        }
        EvalInfo { skipped_gates: off }
    }
}
