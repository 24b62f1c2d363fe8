//! Automatic differentiation as graph -> graph transformations.
//!
//! * forward mode (JVP): `t(r) = sum_k dr/da_k t(a_k)` in topological order;
//! * reverse mode (VJP): `abar(a_k) += rbar dr/da_k` in reverse topological order;
//!
//! with the partials taken from the operator table ([`crate::ops`]). Derivative nodes are created in
//! the scope of the primal node they differentiate, so a Jacobian entry of a blended model is a sum
//! of terms that live in the scopes of the specialists that produce them. Jacobians choose the mode
//! with fewer sweeps; Hessians are forward-over-reverse.

use crate::graph::{Arena, Graph, Node, NodeId, NONE};
use crate::ops::Op;
use crate::sparsity::Sparsity;
use crate::Sx;

/// A dense Jacobian (row-major, structural zeros are the constant 0) with its structural pattern.
#[derive(Clone, Debug)]
pub struct Jacobian {
    pub nrow: usize,
    pub ncol: usize,
    /// `entries[i * ncol + j] = d out_i / d in_j`.
    pub entries: Vec<Sx>,
    pub sparsity: Sparsity,
}

impl Jacobian {
    pub fn get(&self, i: usize, j: usize) -> Sx {
        self.entries[i * self.ncol + j]
    }

    /// The structurally non-zero entries in row-major order.
    pub fn nonzeros(&self) -> Vec<Sx> {
        self.sparsity.triplets().into_iter().map(|(i, j)| self.get(i, j)).collect()
    }
}

/// Which AD mode a Jacobian uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// One forward sweep per input.
    Forward,
    /// One reverse sweep per output.
    Reverse,
    /// Forward if there are no more inputs than outputs, else reverse.
    Auto,
}

/// The part of a graph reachable from some outputs, in topological order, restricted to nodes
/// that depend on at least one of the chosen inputs.
struct Active {
    ids: Vec<NodeId>,
    nodes: Vec<Node>,
    /// Position of a node in `ids`, or `u32::MAX`.
    pos: Vec<u32>,
    /// `input_of[k]`: which input node `ids[k]` is, or `u32::MAX`.
    input_of: Vec<u32>,
}

impl Active {
    fn new(a: &Arena, outputs: &[NodeId], inputs: &[NodeId]) -> Self {
        let n = a.nodes.len();
        let (seen, _) = crate::graph::reachable(a, outputs.iter().copied());
        // inputs are symbols: only symbol nodes are looked up
        let mut input_index: std::collections::HashMap<u32, u32, crate::graph::FxBuild> = Default::default();
        for (k, id) in inputs.iter().enumerate() {
            input_index.insert(id.0, k as u32);
        }
        let mut t = Active {
            ids: crate::mem::with_capacity(n),
            nodes: crate::mem::with_capacity(n),
            pos: crate::mem::filled(n, u32::MAX),
            input_of: crate::mem::with_capacity(n),
        };
        for i in 0..n {
            if !seen[i] {
                continue;
            }
            let nd = *a.node(NodeId(i as u32));
            let input = if nd.op == Op::Symbol {
                input_index.get(&(i as u32)).copied().unwrap_or(u32::MAX)
            } else {
                u32::MAX
            };
            let active = input != u32::MAX || a.operands(&nd).iter().any(|x| t.pos[x.0 as usize] != u32::MAX);
            if active {
                t.pos[i] = t.ids.len() as u32;
                t.ids.push(NodeId(i as u32));
                t.nodes.push(nd);
                t.input_of.push(input);
            }
        }
        t
    }

    /// Which input active node `k` is, if any.
    #[inline]
    fn input(&self, k: usize) -> Option<usize> {
        let j = self.input_of[k];
        (j != u32::MAX).then_some(j as usize)
    }

    #[inline]
    fn position(&self, id: NodeId) -> Option<usize> {
        match self.pos.get(id.0 as usize) {
            Some(&p) if p != u32::MAX => Some(p as usize),
            _ => None,
        }
    }

    /// The partials of every active node, each built in its node's scope.
    fn partials(&self, a: &mut Arena) -> Vec<[NodeId; 2]> {
        let mut out = crate::mem::with_capacity(self.ids.len());
        out.extend(self.ids.iter().zip(&self.nodes).map(|(&id, nd)| {
            if nd.op.info().arity == 0 {
                return [NONE, NONE];
            }
            a.scope_stack_push(nd.scope);
            let p = (nd.op.info().partials)(a, nd.args[0], nd.args[1], id);
            a.scope_stack_pop();
            p
        }));
        out
    }

    /// Tangents of all active nodes for input seeds `seed(j)`.
    fn forward(
        &self,
        a: &mut Arena,
        partials: &[[NodeId; 2]],
        seed: impl Fn(usize) -> NodeId,
    ) -> Vec<NodeId> {
        let zero = a.c(0.0);
        let mut tan = crate::mem::filled(self.ids.len(), zero);
        let (mut xs, mut ks) = (Vec::new(), Vec::new());
        for k in 0..self.ids.len() {
            if let Some(j) = self.input(k) {
                tan[k] = seed(j);
                continue;
            }
            let nd = &self.nodes[k];
            a.scope_stack_push(nd.scope);
            if nd.op == Op::Lin {
                // t(r) = sum_m k_m t(a_m): one linear combination of the terms' tangents
                xs.clear();
                ks.clear();
                let (args, coefs) = a.lin_terms(nd);
                for (arg, &c) in args.iter().zip(coefs) {
                    if let Some(pa) = self.position(*arg) {
                        if !a.is_zero(tan[pa]) {
                            xs.push(tan[pa]);
                            ks.push(c);
                        }
                    }
                }
                tan[k] = a.lin(&xs, &ks);
                a.scope_stack_pop();
                continue;
            }
            let mut acc = zero;
            for (arg, p) in nd.args.iter().zip(&partials[k]).take(nd.op.info().arity) {
                if let Some(pa) = self.position(*arg) {
                    if !a.is_zero(tan[pa]) {
                        acc = add_scaled(a, acc, *p, tan[pa]);
                    }
                }
            }
            a.scope_stack_pop();
            tan[k] = acc;
        }
        tan
    }

    /// Input adjoints for output seeds.
    ///
    /// The contributions `rbar dr/da` to a node's adjoint are collected (a linked list per node
    /// in one flat array) and summed when the node is reached, as one linear combination
    /// ([`Op::Lin`]) built in the node's scope: a constant partial (the weights of a dense layer)
    /// becomes a coefficient, any other partial one product. So `W^T ybar` is one node per
    /// component instead of a chain of products and sums.
    fn reverse(
        &self,
        a: &mut Arena,
        partials: &[[NodeId; 2]],
        outputs: &[NodeId],
        seeds: &[NodeId],
        nin: usize,
    ) -> Vec<NodeId> {
        let zero = a.c(0.0);
        let n = self.ids.len();
        let mut adj = Adjoints {
            head: crate::mem::filled(n, u32::MAX),
            contrib: Vec::new(),
            xs: Vec::new(),
            ks: Vec::new(),
        };
        for (o, s) in outputs.iter().zip(seeds) {
            if let Some(p) = self.position(*o) {
                if !a.is_zero(*s) {
                    adj.push(p, *s, 1.0);
                }
            }
        }
        // Contributions to the inputs' adjoints are collected and summed at the end in creation
        // order of their sources: in an ensemble, specialist 0's share comes first, as in the blend
        // itself, so that each specialist's share can be consumed as soon as it is computed.
        // (value, coefficient, scope of the source)
        let mut to_input: Vec<Vec<(NodeId, f64, crate::graph::ScopeId)>> = vec![Vec::new(); nin];
        for k in (0..n).rev() {
            if self.input(k).is_some() {
                continue;
            }
            let ak = adj.sum(a, k, self.nodes[k].scope);
            if a.is_zero(ak) {
                continue;
            }
            let nd = &self.nodes[k];
            a.scope_stack_push(nd.scope);
            if nd.op == Op::Lin {
                let (args, coefs) = a.lin_terms(nd);
                for (&arg, &c) in args.iter().zip(coefs) {
                    if let Some(pa) = self.position(arg) {
                        match self.input(pa) {
                            Some(j) => to_input[j].push((ak, c, nd.scope)),
                            None => adj.push(pa, ak, c),
                        }
                    }
                }
            } else {
                for (arg, p) in nd.args.iter().zip(&partials[k]).take(nd.op.info().arity) {
                    if let Some(pa) = self.position(*arg) {
                        // a constant partial is a coefficient, any other one a product
                        let (x, c) = match a.const_value(*p) {
                            Some(c) => (ak, c),
                            None => (a.mul(*p, ak), 1.0),
                        };
                        match self.input(pa) {
                            Some(j) => to_input[j].push((x, c, nd.scope)),
                            None => adj.push(pa, x, c),
                        }
                    }
                }
            }
            a.scope_stack_pop();
        }
        // per input, one linear combination per run of contributions from the same scope (one
        // specialist's layer), each continuing the previous: a gate's terms are consumed as soon
        // as its region has run
        let mut grad = vec![zero; nin];
        let (mut xs, mut ks) = (Vec::new(), Vec::new());
        for k in 0..n {
            if let Some(j) = self.input(k) {
                let mut acc = adj.sum(a, k, self.nodes[k].scope); // seeded (an output that is an input)
                let terms = &to_input[j];
                let mut end = terms.len();
                while end > 0 {
                    let scope = terms[end - 1].2;
                    let mut start = end - 1;
                    while start > 0 && terms[start - 1].2 == scope {
                        start -= 1;
                    }
                    a.scope_stack_push(scope);
                    xs.clear();
                    ks.clear();
                    xs.push(acc);
                    ks.push(1.0);
                    for &(x, c, _) in terms[start..end].iter().rev() {
                        xs.push(x);
                        ks.push(c);
                    }
                    acc = a.lin(&xs, &ks);
                    a.scope_stack_pop();
                    end = start;
                }
                grad[j] = acc;
            }
        }
        grad
    }

    fn lookup(&self, vals: &[NodeId], x: NodeId, zero: NodeId) -> NodeId {
        self.position(x).map_or(zero, |p| vals[p])
    }
}

/// The adjoint contributions of a reverse sweep: `rbar dr/da` as (value, coefficient) pairs, a
/// linked list per node (`head[k]` is the newest of node `k`) in one flat array.
struct Adjoints {
    head: Vec<u32>,
    contrib: Vec<(NodeId, f64, u32)>,
    xs: Vec<NodeId>,
    ks: Vec<f64>,
}

impl Adjoints {
    #[inline]
    fn push(&mut self, k: usize, x: NodeId, c: f64) {
        self.contrib.push((x, c, self.head[k]));
        self.head[k] = self.contrib.len() as u32 - 1;
    }

    /// The adjoint of node `k`: its contributions summed in the order they were made, built in
    /// `scope`.
    fn sum(&mut self, a: &mut Arena, k: usize, scope: crate::graph::ScopeId) -> NodeId {
        self.xs.clear();
        self.ks.clear();
        let mut e = self.head[k];
        while e != u32::MAX {
            let (x, c, next) = self.contrib[e as usize];
            self.xs.push(x);
            self.ks.push(c);
            e = next;
        }
        self.xs.reverse();
        self.ks.reverse();
        a.scope_stack_push(scope);
        let r = a.lin(&self.xs, &self.ks);
        a.scope_stack_pop();
        r
    }
}

impl Graph {
    fn ids(&self, xs: &[Sx]) -> Vec<NodeId> {
        xs.iter().map(|x| self.lift(*x)).collect()
    }

    fn symbol_ids(&self, xs: &[Sx]) -> Vec<NodeId> {
        xs.iter()
            .map(|x| {
                let id = self.lift(*x);
                assert_eq!(
                    self.node(id).op,
                    Op::Symbol,
                    "sx: differentiation variable {x:?} is not a symbol"
                );
                id
            })
            .collect()
    }

    /// Node ids back to handles (constants become free constants).
    fn handles(&self, a: &Arena, ids: &[NodeId]) -> Vec<Sx> {
        ids.iter()
            .map(|&id| match a.const_value(id) {
                Some(v) => Sx::from(v),
                None => self.handle(id),
            })
            .collect()
    }

    /// Forward mode: the directional derivatives `sum_j d out_i / d in_j seed_j`.
    pub fn jvp(&self, outputs: &[Sx], inputs: &[Sx], seeds: &[Sx]) -> Vec<Sx> {
        assert_eq!(inputs.len(), seeds.len(), "jvp: one seed per input");
        let (o, i, s) = (self.ids(outputs), self.symbol_ids(inputs), self.ids(seeds));
        self.with(|a| {
            let t = Active::new(a, &o, &i);
            let p = t.partials(a);
            let tan = t.forward(a, &p, |j| s[j]);
            let zero = a.c(0.0);
            let r: Vec<NodeId> = o.iter().map(|x| t.lookup(&tan, *x, zero)).collect();
            self.handles(a, &r)
        })
    }

    /// Reverse mode: `sum_i seed_i d out_i / d in_j` for every input `j`.
    pub fn vjp(&self, outputs: &[Sx], seeds: &[Sx], inputs: &[Sx]) -> Vec<Sx> {
        assert_eq!(outputs.len(), seeds.len(), "vjp: one seed per output");
        let (o, i, s) = (self.ids(outputs), self.symbol_ids(inputs), self.ids(seeds));
        self.with(|a| {
            let t = Active::new(a, &o, &i);
            let p = t.partials(a);
            let g = t.reverse(a, &p, &o, &s, i.len());
            self.handles(a, &g)
        })
    }

    /// The structural Jacobian pattern of `outputs` with respect to the symbols `inputs`.
    pub fn jacobian_sparsity(&self, outputs: &[Sx], inputs: &[Sx]) -> Sparsity {
        let (o, i) = (self.ids(outputs), self.symbol_ids(inputs));
        self.with(|a| sparsity(a, &Active::new(a, &o, &i), &o, i.len()))
    }

    /// The Jacobian `d outputs / d inputs` in the mode with fewer sweeps.
    pub fn jacobian(&self, outputs: &[Sx], inputs: &[Sx]) -> Jacobian {
        self.jacobian_with(outputs, inputs, Mode::Auto)
    }

    /// The Jacobian in a chosen mode.
    pub fn jacobian_with(&self, outputs: &[Sx], inputs: &[Sx], mode: Mode) -> Jacobian {
        let (m, n) = (outputs.len(), inputs.len());
        let (o, i) = (self.ids(outputs), self.symbol_ids(inputs));
        let forward = match mode {
            Mode::Forward => true,
            Mode::Reverse => false,
            Mode::Auto => n <= m,
        };
        self.with(|a| {
            let t = Active::new(a, &o, &i);
            let sp = sparsity(a, &t, &o, n);
            let p = t.partials(a);
            let (zero, one) = (a.c(0.0), a.c(1.0));
            let mut entries = vec![zero; m * n];
            if forward {
                for j in 0..n {
                    let tan = t.forward(a, &p, |k| if k == j { one } else { zero });
                    for (r, out) in o.iter().enumerate() {
                        entries[r * n + j] = t.lookup(&tan, *out, zero);
                    }
                }
            } else {
                for r in 0..m {
                    let seeds: Vec<NodeId> = (0..m).map(|k| if k == r { one } else { zero }).collect();
                    let g = t.reverse(a, &p, &o, &seeds, n);
                    entries[r * n..(r + 1) * n].copy_from_slice(&g);
                }
            }
            Jacobian { nrow: m, ncol: n, entries: self.handles(a, &entries), sparsity: sp }
        })
    }

    /// The gradient of a scalar (one reverse sweep).
    pub fn gradient(&self, f: Sx, inputs: &[Sx]) -> Vec<Sx> {
        self.vjp(&[f], &[Sx::from(1.0)], inputs)
    }

    /// The Hessian of a scalar, forward over reverse.
    pub fn hessian(&self, f: Sx, inputs: &[Sx]) -> Jacobian {
        let g = self.gradient(f, inputs);
        self.jacobian_with(&g, inputs, Mode::Forward)
    }

    /// The Hessian of the Lagrangian `sigma f + sum_i lambda_i g_i` with respect to `x`
    /// (IPOPT's exact-Hessian mode): one reverse sweep for its gradient, then forward sweeps.
    /// `sigma` and `lambda` are usually symbols, so the result is built once and evaluated with
    /// new multipliers every iteration.
    pub fn lagrangian_hessian(&self, f: Sx, sigma: Sx, g: &[Sx], lambda: &[Sx], x: &[Sx]) -> Jacobian {
        assert_eq!(g.len(), lambda.len(), "one multiplier per constraint");
        let mut outs = vec![f];
        outs.extend_from_slice(g);
        let mut seeds = vec![sigma];
        seeds.extend_from_slice(lambda);
        let grad = self.vjp(&outs, &seeds, x);
        self.jacobian_with(&grad, x, Mode::Forward)
    }
}

/// Structural dependence of the outputs on the inputs, by bitset propagation (one flat array of
/// words, `ceil(nin / 64)` per active node).
fn sparsity(a: &Arena, t: &Active, outputs: &[NodeId], nin: usize) -> Sparsity {
    let w = nin.div_ceil(64).max(1);
    let mut deps = vec![0u64; w * t.ids.len()];
    for k in 0..t.ids.len() {
        if let Some(j) = t.input(k) {
            deps[k * w + j / 64] |= 1 << (j % 64);
            continue;
        }
        for arg in a.operands(&t.nodes[k]) {
            if let Some(pa) = t.position(*arg) {
                let (head, tail) = deps.split_at_mut(k * w);
                for (d, s) in tail[..w].iter_mut().zip(&head[pa * w..pa * w + w]) {
                    *d |= s;
                }
            }
        }
    }
    let mut s = Sparsity::empty(outputs.len(), nin);
    for (r, o) in outputs.iter().enumerate() {
        if let Some(p) = t.position(*o) {
            for (k, &word) in deps[p * w..p * w + w].iter().enumerate() {
                let mut word = word;
                while word != 0 {
                    s.rows[r].insert(64 * k + word.trailing_zeros() as usize);
                    word &= word - 1;
                }
            }
        }
    }
    s
}

/// `acc + p t`, without building the trivial products.
fn add_scaled(a: &mut Arena, acc: NodeId, p: NodeId, t: NodeId) -> NodeId {
    match a.const_value(p) {
        Some(1.0) => a.add(acc, t),
        Some(-1.0) => a.sub(acc, t),
        _ => {
            let pt = a.mul(p, t);
            a.add(acc, pt)
        }
    }
}
