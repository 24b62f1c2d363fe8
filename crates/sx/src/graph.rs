//! The expression graph: an arena of hash-consed scalar nodes, and the [`Sx`] handle.
//!
//! A [`Graph`] owns an arena registered in thread-local storage; [`Sx`] is a `Copy` handle (graph
//! id and node id, or a free constant) with operator overloading, so model code written against
//! [`crate::Scalar`] builds graphs. Nodes are created in topological order (arguments before their
//! users), hash-consed (the same operation on the same operands is one node) and simplified at
//! construction: constant folding, `x + 0`, `x * 1`, `x * 0`, `-(-x)`, `x - x`, canonical operand
//! order of commutative operations. Every node records the scope it was created in. A linear
//! combination with constant coefficients (a dense layer's `W x`, a reverse-mode adjoint) is one
//! node of any number of terms ([`Sx::dot`], [`Arena::lin`]).

use crate::ops::Op;
use std::cell::RefCell;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::marker::PhantomData;

/// Index of a node in its graph's arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(pub u32);

/// Index of an interned scope path (`0` is the root scope `""`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ScopeId(pub u32);

/// One scalar node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Node {
    pub op: Op,
    /// Arguments (unused ones are `NodeId(u32::MAX)`). For [`Op::Lin`]: the position of its first
    /// term in the arena's term list and the number of terms (read them with
    /// [`Arena::lin_terms`] or [`Graph::operands`]).
    pub args: [NodeId; 2],
    /// The constant's value (`Const`), the symbol's index among the graph's symbols (`Symbol`),
    /// the hash of the terms (`Lin`).
    pub value: f64,
    pub scope: ScopeId,
}

pub(crate) const NONE: NodeId = NodeId(u32::MAX);

/// FxHash-style hasher: the hash-consing table sees millions of small integer keys.
#[derive(Default)]
pub(crate) struct FxHasher(u64);
impl Hasher for FxHasher {
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    #[inline]
    fn write_u8(&mut self, i: u8) {
        self.write_u64(i as u64)
    }
    #[inline]
    fn write_u32(&mut self, i: u32) {
        self.write_u64(i as u64)
    }
    #[inline]
    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    #[inline]
    fn write_u128(&mut self, i: u128) {
        self.write_u64(i as u64);
        self.write_u64((i >> 64) as u64);
    }
    #[inline]
    fn finish(&self) -> u64 {
        self.0
    }
}
pub(crate) type FxBuild = BuildHasherDefault<FxHasher>;

/// The hash-consing table: open addressing with linear probing over 4-byte slots `node id + 1`
/// (0 is empty). The key of a slot is its node, so the table stays small (4 bytes per slot, half
/// empty); a probe compares the operation first, which rejects most other nodes.
/// Its slots live in the [`Slab`] at `off..off + cap`.
#[derive(Default, Clone, Copy)]
struct ConsTable {
    chunk: u32,
    off: usize,
    cap: usize,
    len: usize,
}

#[inline]
fn key_hash(op: Op, a: NodeId, b: NodeId, bits: u64) -> u32 {
    let mut x = (op as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ bits;
    x ^= ((a.0 as u64) << 32 | b.0 as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93);
    x = (x ^ (x >> 32)).wrapping_mul(0xD6E8_FEB8_6659_FD93);
    (x ^ (x >> 32)) as u32
}

/// The table hash of a stored node (a linear combination is keyed by the hash of its terms).
#[inline]
fn node_hash(nd: &Node) -> u32 {
    if nd.op == Op::Lin {
        key_hash(Op::Lin, NONE, NONE, nd.value.to_bits())
    } else {
        key_hash(nd.op, nd.args[0], nd.args[1], nd.value.to_bits())
    }
}

/// Hash of the terms of a linear combination (arguments and coefficient bits, in order).
fn lin_hash(args: &[NodeId], coefs: &[f64]) -> u32 {
    let mut h = FxHasher::default();
    for (a, k) in args.iter().zip(coefs) {
        h.write_u32(a.0);
        h.write_u64(k.to_bits());
    }
    let x = h.finish();
    (x ^ (x >> 32)) as u32
}

/// Home slot of a key.
#[inline]
fn home(h: u32, mask: usize) -> usize {
    h as usize & mask
}

/// Slots per chunk of the slab (16 MiB of address space; only what the tables use is touched).
const CHUNK_SLOTS: usize = 1 << 22;

/// Bump storage for the slots of all hash-consing tables: large zeroed chunks with huge pages
/// advised, so that the hundreds of region tables of a big graph cost a few huge-page faults
/// instead of one fault per 4 KiB each. A table that grows moves to fresh slots; its old ones are
/// left unused until the graph is dropped.
#[derive(Default)]
struct Slab {
    chunks: Vec<Vec<u32>>,
    used: usize,
}

impl Slab {
    /// `n` zeroed slots: (chunk, offset).
    fn alloc(&mut self, n: usize) -> (u32, usize) {
        let room = self.chunks.last().map_or(0, |c| c.len() - self.used);
        if n > room {
            // zeroed by the allocator (fresh pages, first touched by the table that uses them)
            let c = vec![0u32; n.max(CHUNK_SLOTS)];
            crate::mem::advise_huge(&c);
            self.chunks.push(c);
            self.used = 0;
        }
        let at = (self.chunks.len() as u32 - 1, self.used);
        self.used += n;
        at
    }

    #[inline]
    fn slots(&self, t: &ConsTable) -> &[u32] {
        &self.chunks[t.chunk as usize][t.off..t.off + t.cap]
    }

    #[inline]
    fn slots_mut(&mut self, t: &ConsTable) -> &mut [u32] {
        &mut self.chunks[t.chunk as usize][t.off..t.off + t.cap]
    }
}

impl ConsTable {
    /// Room for `n` keys at load <= 1/2 (rehashes into fresh slots when it grows).
    fn reserve(&mut self, slab: &mut Slab, nodes: &[Node], n: usize) {
        let want = (2 * n).next_power_of_two().max(64);
        if want > self.cap {
            let (chunk, off) = slab.alloc(want);
            let old = *self;
            *self = ConsTable { chunk, off, cap: want, len: old.len };
            let mask = want - 1;
            for k in 0..old.cap {
                let s = slab.slots(&old)[k];
                if s == 0 {
                    continue;
                }
                let nd = &nodes[s as usize - 1];
                let slots = slab.slots_mut(self);
                let mut i = home(node_hash(nd), mask);
                while slots[i] != 0 {
                    i = (i + 1) & mask;
                }
                slots[i] = s;
            }
        }
    }

    /// Appends `nd` to `nodes` as a new node in the empty `slot` that [`Self::find`] returned,
    /// growing the table when it is half full; its id.
    fn place(&mut self, slab: &mut Slab, nodes: &mut Vec<Node>, slot: usize, nd: Node) -> NodeId {
        let id = nodes.len() as u32;
        assert!(id < u32::MAX - 1, "expression graph exceeds 2^32 nodes");
        slab.slots_mut(self)[slot] = id + 1;
        self.len += 1;
        // (the node is in place before a rehash reads it)
        nodes.push(nd);
        if 2 * self.len > self.cap {
            self.reserve(slab, nodes, self.len);
        }
        NodeId(id)
    }

    /// The node with hash `h` that satisfies `same`, or `None` and the slot where it goes.
    #[inline]
    fn find(
        &self,
        slab: &Slab,
        nodes: &[Node],
        h: u32,
        same: impl Fn(&Node) -> bool,
    ) -> Result<NodeId, usize> {
        let slots = slab.slots(self);
        let mask = self.cap - 1;
        let mut i = home(h, mask);
        loop {
            let s = slots[i];
            if s == 0 {
                return Err(i);
            }
            if same(&nodes[s as usize - 1]) {
                return Ok(NodeId(s - 1));
            }
            i = (i + 1) & mask;
        }
    }
}

/// Node ids per region of the hash-consing table.
const REGION_BITS: u32 = 12;

/// The hash-consing tables: one for leaves, and one per region of 4096 node ids for operations,
/// keyed by the operation's newest argument. A node is usually built right after its newest
/// argument, so lookups go to the few regions of recent nodes, which stay in cache, instead of
/// to random places of one large table. Each region's table grows on its own.
#[derive(Default)]
struct ConsTables {
    leaves: ConsTable,
    regions: Vec<ConsTable>,
    slab: Slab,
}

impl ConsTables {
    /// The table of a key (created on first use) and the slab.
    #[inline]
    fn table_for(&mut self, op: Op, a: NodeId, b: NodeId) -> (&mut ConsTable, &mut Slab) {
        if matches!(op, Op::Const | Op::Symbol) {
            return (&mut self.leaves, &mut self.slab);
        }
        let newest = if b == NONE { a.0 } else { a.0.max(b.0) };
        let r = (newest >> REGION_BITS) as usize;
        while r >= self.regions.len() {
            let mut t = ConsTable::default();
            t.reserve(&mut self.slab, &[], 1 << REGION_BITS);
            self.regions.push(t);
        }
        (&mut self.regions[r], &mut self.slab)
    }
}

/// The arena behind a [`Graph`].
#[derive(Default)]
pub struct Arena {
    pub(crate) nodes: Vec<Node>,
    /// Terms of the linear combinations: arguments and coefficients.
    lin_args: Vec<NodeId>,
    lin_coefs: Vec<f64>,
    /// Scratch of [`Arena::lin`] (kept to avoid an allocation per node).
    lin_scratch: (Vec<NodeId>, Vec<f64>),
    lin_scratch_ids: Vec<NodeId>,
    table: ConsTables,
    pub(crate) symbol_names: Vec<String>,
    pub(crate) scope_names: Vec<String>,
    scope_index: HashMap<String, ScopeId>,
    scope_stack: Vec<ScopeId>,
}

impl Arena {
    fn new() -> Self {
        let mut a = Arena::default();
        a.table.leaves.reserve(&mut a.table.slab, &[], 0);
        a.scope_names.push(String::new());
        a.scope_index.insert(String::new(), ScopeId(0));
        a
    }

    pub(crate) fn scope_stack_push(&mut self, s: ScopeId) {
        self.scope_stack.push(s);
    }

    pub(crate) fn scope_stack_pop(&mut self) {
        self.scope_stack.pop();
    }

    #[inline]
    fn current_scope(&self) -> ScopeId {
        self.scope_stack.last().copied().unwrap_or(ScopeId(0))
    }

    pub(crate) fn intern_scope(&mut self, path: &str) -> ScopeId {
        if let Some(&id) = self.scope_index.get(path) {
            return id;
        }
        let id = ScopeId(self.scope_names.len() as u32);
        self.scope_names.push(path.to_string());
        self.scope_index.insert(path.to_string(), id);
        id
    }

    /// Inserts a node (hash-consed), in the current scope if new.
    pub(crate) fn insert(&mut self, op: Op, a: NodeId, b: NodeId, value: f64) -> NodeId {
        let bits = value.to_bits();
        let h = key_hash(op, a, b, bits);
        let scope = self.current_scope();
        let (table, slab) = self.table.table_for(op, a, b);
        match table
            .find(slab, &self.nodes, h, |n| n.op == op && n.args == [a, b] && n.value.to_bits() == bits)
        {
            Ok(id) => id,
            Err(slot) => table.place(slab, &mut self.nodes, slot, Node { op, args: [a, b], value, scope }),
        }
    }

    /// Inserts the linear combination `sum_m coefs[m] args[m]` as it is (hash-consed, no
    /// simplification; [`Arena::lin`] simplifies).
    pub(crate) fn insert_lin(&mut self, args: &[NodeId], coefs: &[f64]) -> NodeId {
        debug_assert_eq!(args.len(), coefs.len());
        let content = lin_hash(args, coefs) as f64;
        let h = key_hash(Op::Lin, NONE, NONE, content.to_bits());
        let scope = self.current_scope();
        let newest = args.iter().copied().max().unwrap_or(NodeId(0));
        let (table, slab) = self.table.table_for(Op::Lin, newest, NONE);
        let (la, lc) = (&self.lin_args, &self.lin_coefs);
        let same = |n: &Node| {
            let (s, l) = (n.args[0].0 as usize, n.args[1].0 as usize);
            n.op == Op::Lin
                && n.value == content
                && l == args.len()
                && la[s..s + l] == *args
                && lc[s..s + l].iter().zip(coefs).all(|(x, y)| x.to_bits() == y.to_bits())
        };
        match table.find(slab, &self.nodes, h, same) {
            Ok(id) => id,
            Err(slot) => {
                assert!(self.lin_args.len() + args.len() < u32::MAX as usize, "too many linear terms");
                let start = NodeId(self.lin_args.len() as u32);
                self.lin_args.extend_from_slice(args);
                self.lin_coefs.extend_from_slice(coefs);
                let nd =
                    Node { op: Op::Lin, args: [start, NodeId(args.len() as u32)], value: content, scope };
                table.place(slab, &mut self.nodes, slot, nd)
            }
        }
    }

    /// The linear combination `coefs[0] args[0] + ... + coefs[n-1] args[n-1]`, simplified: terms
    /// with a zero coefficient or the constant 0 are dropped; no term left is the constant 0, a
    /// single term `k a` is `a`, `-a` or `a * k`; if every argument is a constant the sum is
    /// folded. Terms keep their order (it is the order of summation) and equal arguments are not
    /// merged.
    pub fn lin(&mut self, args: &[NodeId], coefs: &[f64]) -> NodeId {
        assert_eq!(args.len(), coefs.len(), "sx: one coefficient per term");
        let (mut xs, mut ks) = std::mem::take(&mut self.lin_scratch);
        xs.clear();
        ks.clear();
        let mut all_const = true;
        for (&x, &k) in args.iter().zip(coefs) {
            if k == 0.0 || self.is_zero(x) {
                continue;
            }
            all_const &= self.node(x).op == Op::Const;
            xs.push(x);
            ks.push(k);
        }
        let r = match xs.len() {
            0 => self.constant(0.0),
            1 if ks[0] == 1.0 => xs[0],
            1 if ks[0] == -1.0 => self.neg(xs[0]),
            1 => {
                let k = self.constant(ks[0]);
                self.mul(xs[0], k)
            }
            _ if all_const => {
                let mut acc = self.nodes[xs[0].0 as usize].value * ks[0];
                for (x, k) in xs.iter().zip(&ks).skip(1) {
                    acc += self.nodes[x.0 as usize].value * k;
                }
                self.constant(acc)
            }
            _ => self.insert_lin(&xs, &ks),
        };
        self.lin_scratch = (xs, ks);
        r
    }

    /// The argument nodes of `nd` (its terms' arguments for a linear combination).
    #[inline]
    pub fn operands<'a>(&'a self, nd: &'a Node) -> &'a [NodeId] {
        match nd.op {
            Op::Lin => {
                let s = nd.args[0].0 as usize;
                &self.lin_args[s..s + nd.args[1].0 as usize]
            }
            op => &nd.args[..op.info().arity],
        }
    }

    /// Number of terms of all linear combinations.
    pub(crate) fn lin_len(&self) -> usize {
        self.lin_args.len()
    }

    /// The arguments and coefficients of a linear combination (empty for other nodes).
    #[inline]
    pub fn lin_terms(&self, nd: &Node) -> (&[NodeId], &[f64]) {
        if nd.op != Op::Lin {
            return (&[], &[]);
        }
        let (s, l) = (nd.args[0].0 as usize, nd.args[1].0 as usize);
        (&self.lin_args[s..s + l], &self.lin_coefs[s..s + l])
    }

    pub fn constant(&mut self, v: f64) -> NodeId {
        // one node for +0 and -0 would change signs of results; keep the bits
        self.insert(Op::Const, NONE, NONE, v)
    }

    #[inline]
    pub fn node(&self, id: NodeId) -> &Node {
        &self.nodes[id.0 as usize]
    }

    fn const_of(&self, id: NodeId) -> Option<f64> {
        let n = self.node(id);
        (n.op == Op::Const).then_some(n.value)
    }

    /// The value of a constant node.
    pub fn const_value(&self, id: NodeId) -> Option<f64> {
        self.const_of(id)
    }

    /// Whether node `id` is the constant 0.
    #[inline]
    pub fn is_zero(&self, id: NodeId) -> bool {
        self.const_of(id) == Some(0.0)
    }

    /// A constant node.
    #[inline]
    pub fn c(&mut self, v: f64) -> NodeId {
        self.constant(v)
    }
    #[inline]
    pub fn add(&mut self, a: NodeId, b: NodeId) -> NodeId {
        self.apply(Op::Add, a, b)
    }
    #[inline]
    pub fn sub(&mut self, a: NodeId, b: NodeId) -> NodeId {
        self.apply(Op::Sub, a, b)
    }
    #[inline]
    pub fn mul(&mut self, a: NodeId, b: NodeId) -> NodeId {
        self.apply(Op::Mul, a, b)
    }
    #[inline]
    pub fn div(&mut self, a: NodeId, b: NodeId) -> NodeId {
        self.apply(Op::Div, a, b)
    }
    #[inline]
    pub fn neg(&mut self, a: NodeId) -> NodeId {
        self.apply(Op::Neg, a, NONE)
    }
    /// A unary operation.
    #[inline]
    pub fn un(&mut self, op: Op, a: NodeId) -> NodeId {
        self.apply(op, a, NONE)
    }

    /// Builds `op(a, b)` with simplification.
    pub fn apply(&mut self, op: Op, a: NodeId, b: NodeId) -> NodeId {
        let info = op.info();
        let ca = self.const_of(a);
        let cb = if info.arity == 2 { self.const_of(b) } else { Some(0.0) };
        if let (Some(x), Some(y)) = (ca, cb) {
            return self.constant((info.eval)(x, y));
        }
        let is = |c: Option<f64>, v: f64| c == Some(v);
        match op {
            Op::Add => {
                if is(ca, 0.0) {
                    return b;
                }
                if is(cb, 0.0) {
                    return a;
                }
            }
            Op::Sub => {
                if is(cb, 0.0) {
                    return a;
                }
                if is(ca, 0.0) {
                    return self.apply(Op::Neg, b, NONE);
                }
                if a == b {
                    return self.constant(0.0);
                }
            }
            Op::Mul => {
                if is(ca, 0.0) || is(cb, 0.0) {
                    return self.constant(0.0);
                }
                if is(ca, 1.0) {
                    return b;
                }
                if is(cb, 1.0) {
                    return a;
                }
                if is(ca, -1.0) {
                    return self.apply(Op::Neg, b, NONE);
                }
                if is(cb, -1.0) {
                    return self.apply(Op::Neg, a, NONE);
                }
            }
            Op::Div => {
                if is(cb, 1.0) {
                    return a;
                }
                if is(ca, 0.0) {
                    return self.constant(0.0);
                }
            }
            Op::Neg => {
                let n = *self.node(a);
                if n.op == Op::Neg {
                    return n.args[0];
                }
            }
            Op::Powi => match cb {
                Some(0.0) => return self.constant(1.0),
                Some(1.0) => return a,
                _ => {}
            },
            _ => {}
        }
        let (a, b) = if info.commutative && b < a { (b, a) } else { (a, b) };
        self.insert(op, a, if info.arity == 2 { b } else { NONE }, 0.0)
    }
}

/// Nodes reachable from `roots` and, for each node, how many times reachable nodes use it as an
/// argument. A backward linear scan: node ids are topological, so this reads the arena in order
/// instead of chasing pointers.
pub(crate) fn reachable(a: &Arena, roots: impl Iterator<Item = NodeId>) -> (Vec<bool>, Vec<u32>) {
    let n = a.nodes.len();
    let mut seen = crate::mem::filled(n, false);
    let mut uses = crate::mem::filled(n, 0u32);
    let mut top = 0;
    for r in roots {
        seen[r.0 as usize] = true;
        top = top.max(r.0 as usize + 1);
    }
    for i in (0..top).rev() {
        if !seen[i] {
            continue;
        }
        for &arg in a.operands(&a.nodes[i]) {
            let j = arg.0 as usize;
            seen[j] = true;
            uses[j] += 1;
        }
    }
    (seen, uses)
}

thread_local! {
    static ARENAS: RefCell<Vec<Option<Arena>>> = const { RefCell::new(Vec::new()) };
}

/// Runs `f` on the arena of graph `g`. Panics if the graph was dropped or lives on another thread.
#[inline]
pub(crate) fn with_arena<R>(g: u32, f: impl FnOnce(&mut Arena) -> R) -> R {
    ARENAS.with(|a| {
        let mut a = a.borrow_mut();
        let arena = a
            .get_mut(g as usize)
            .and_then(Option::as_mut)
            .expect("sx: expression used after its Graph was dropped, or on another thread");
        f(arena)
    })
}

/// An expression graph. Owns its arena; the [`Sx`] handles built from it are valid while it lives,
/// on the thread that created it.
pub struct Graph {
    id: u32,
    _not_send: PhantomData<*const ()>,
}

impl Default for Graph {
    fn default() -> Self {
        Self::new()
    }
}

impl Graph {
    /// A new, empty graph.
    pub fn new() -> Self {
        Self::with_capacity(0)
    }

    /// A new graph with room for `nodes` nodes before its arena grows (growing a large arena
    /// rehashes the hash-consing table).
    pub fn with_capacity(nodes: usize) -> Self {
        let mut arena = Arena::new();
        arena.nodes.reserve(nodes);
        crate::mem::advise_huge(&arena.nodes);
        arena.table.leaves.reserve(&mut arena.table.slab, &[], nodes / 4);
        let id = ARENAS.with(|a| {
            let mut a = a.borrow_mut();
            if let Some(free) = a.iter().position(Option::is_none) {
                a[free] = Some(arena);
                free
            } else {
                a.push(Some(arena));
                a.len() - 1
            }
        });
        Graph { id: id as u32, _not_send: PhantomData }
    }

    pub(crate) fn id(&self) -> u32 {
        self.id
    }

    /// Runs `f` on this graph's arena.
    pub(crate) fn with<R>(&self, f: impl FnOnce(&mut Arena) -> R) -> R {
        with_arena(self.id, f)
    }

    /// A new free symbol (an input or parameter of a later [`crate::Function`]).
    pub fn symbol(&self, name: &str) -> Sx {
        self.with(|a| {
            let idx = a.symbol_names.len();
            a.symbol_names.push(name.to_string());
            let id = a.insert(Op::Symbol, NONE, NONE, idx as f64);
            Sx::node(self.id, id)
        })
    }

    /// `n` symbols named `name[0]`, `name[1]`, ...
    pub fn symbols(&self, name: &str, n: usize) -> Vec<Sx> {
        (0..n).map(|i| self.symbol(&format!("{name}[{i}]"))).collect()
    }

    /// A constant in this graph (as a node, e.g. to become a function output).
    pub fn constant(&self, v: f64) -> Sx {
        Sx::node(self.id, self.with(|a| a.constant(v)))
    }

    /// Runs `f` with `name` pushed onto the scope path: nodes created inside record
    /// `outer/name` as their scope.
    pub fn scope<R>(&self, name: &str, f: impl FnOnce() -> R) -> R {
        self.with(|a| {
            let parent = a.current_scope();
            let path = if parent.0 == 0 {
                name.to_string()
            } else {
                format!("{}/{name}", a.scope_names[parent.0 as usize])
            };
            let id = a.intern_scope(&path);
            a.scope_stack.push(id);
        });
        let r = f();
        self.with(|a| a.scope_stack.pop());
        r
    }

    /// Total number of nodes in the arena.
    pub fn len(&self) -> usize {
        self.with(|a| a.nodes.len())
    }

    /// Whether the arena holds no nodes.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A copy of node `id`.
    pub fn node(&self, id: NodeId) -> Node {
        self.with(|a| *a.node(id))
    }

    /// The argument nodes of node `id` (for a linear combination, its terms' arguments).
    pub fn operands(&self, id: NodeId) -> Vec<NodeId> {
        self.with(|a| a.operands(a.node(id)).to_vec())
    }

    /// The coefficients of a linear combination node (empty for other nodes).
    pub fn lin_coefficients(&self, id: NodeId) -> Vec<f64> {
        self.with(|a| a.lin_terms(a.node(id)).1.to_vec())
    }

    /// The full path of a scope.
    pub fn scope_name(&self, id: ScopeId) -> String {
        self.with(|a| a.scope_names[id.0 as usize].clone())
    }

    /// The name of a symbol node.
    pub fn symbol_name(&self, x: Sx) -> Option<String> {
        let id = x.node_id()?;
        self.with(|a| {
            let n = a.node(id);
            (n.op == Op::Symbol).then(|| a.symbol_names[n.value as usize].clone())
        })
    }

    /// The scope path a node was created in.
    pub fn scope_of(&self, x: Sx) -> String {
        match x.node_id() {
            Some(id) => self.with(|a| a.scope_names[a.node(id).scope.0 as usize].clone()),
            None => String::new(),
        }
    }

    /// Handle of node `id` of this graph.
    pub fn handle(&self, id: NodeId) -> Sx {
        Sx::node(self.id, id)
    }

    /// Brings a free constant into this graph (leaves graph nodes alone).
    pub(crate) fn lift(&self, x: Sx) -> NodeId {
        match x.0 {
            Repr::Node { graph, id } => {
                assert_eq!(graph, self.id, "sx: expression belongs to another graph");
                NodeId(id)
            }
            Repr::Const(v) => self.with(|a| a.constant(v)),
        }
    }
}

impl Drop for Graph {
    fn drop(&mut self) {
        let _ = ARENAS.try_with(|a| {
            if let Some(slot) = a.borrow_mut().get_mut(self.id as usize) {
                *slot = None;
            }
        });
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Repr {
    /// A constant not yet placed in a graph.
    Const(f64),
    Node {
        graph: u32,
        id: u32,
    },
}

/// A symbolic scalar: a node of a [`Graph`] or a free constant. `Copy`, with operator overloading.
#[derive(Clone, Copy, PartialEq)]
pub struct Sx(pub(crate) Repr);

impl std::fmt::Debug for Sx {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            Repr::Const(v) => write!(f, "Sx({v})"),
            Repr::Node { graph, id } => write!(f, "Sx(g{graph}#{id})"),
        }
    }
}

impl From<f64> for Sx {
    fn from(v: f64) -> Self {
        Sx(Repr::Const(v))
    }
}

impl Sx {
    /// The constant 0.
    pub const ZERO: Sx = Sx(Repr::Const(0.0));

    pub(crate) fn node(graph: u32, id: NodeId) -> Self {
        Sx(Repr::Node { graph, id: id.0 })
    }

    /// The node id, if this is a graph node.
    pub fn node_id(self) -> Option<NodeId> {
        match self.0 {
            Repr::Node { id, .. } => Some(NodeId(id)),
            Repr::Const(_) => None,
        }
    }

    /// The graph id, if this is a graph node.
    pub(crate) fn graph_id(self) -> Option<u32> {
        match self.0 {
            Repr::Node { graph, .. } => Some(graph),
            Repr::Const(_) => None,
        }
    }

    /// The value if the expression is a constant (free or a constant node).
    pub fn constant_value(self) -> Option<f64> {
        match self.0 {
            Repr::Const(v) => Some(v),
            Repr::Node { graph, id } => with_arena(graph, |a| {
                let n = a.node(NodeId(id));
                (n.op == Op::Const).then_some(n.value)
            }),
        }
    }

    /// Whether this is exactly the constant 0.
    pub fn is_zero(self) -> bool {
        self.constant_value() == Some(0.0)
    }

    /// The handle of node `r` just built in graph `g`: constants stay free, so that they fold
    /// further without graph lookups.
    fn built(ar: &Arena, g: u32, r: NodeId) -> Sx {
        let n = ar.node(r);
        if n.op == Op::Const {
            Sx::from(n.value)
        } else {
            Sx::node(g, r)
        }
    }

    /// Builds `op(a, b)`; `b` is ignored for unary operations.
    pub(crate) fn apply(op: Op, a: Sx, b: Sx) -> Sx {
        let unary = op.info().arity == 1;
        match (a.0, b.0) {
            (Repr::Const(x), Repr::Const(y)) => Sx::from((op.info().eval)(x, y)),
            (Repr::Const(x), _) if unary => Sx::from((op.info().eval)(x, 0.0)),
            _ => {
                let g = a.graph_id().or(b.graph_id()).expect("checked above");
                if let (Some(ga), Some(gb)) = (a.graph_id(), b.graph_id()) {
                    assert!(unary || ga == gb, "sx: operands belong to different graphs");
                }
                with_arena(g, |ar| {
                    let lift = |ar: &mut Arena, x: Sx| match x.0 {
                        Repr::Const(v) => ar.constant(v),
                        Repr::Node { id, .. } => NodeId(id),
                    };
                    let na = lift(ar, a);
                    let nb = if unary { NONE } else { lift(ar, b) };
                    let r = ar.apply(op, na, nb);
                    Sx::built(ar, g, r)
                })
            }
        }
    }

    /// The linear combination `coefs[0] xs[0] + ... + coefs[n-1] xs[n-1]` as one node
    /// ([`Op::Lin`], simplified as [`Arena::lin`] says), or the folded constant when every `xs[m]`
    /// is one. Summed left to right, as [`Scalar::dot`](crate::Scalar::dot) does for `f64`.
    pub fn dot(xs: &[Sx], coefs: &[f64]) -> Sx {
        assert_eq!(xs.len(), coefs.len(), "sx: one coefficient per term");
        let Some(g) = xs.iter().find_map(|x| x.graph_id()) else {
            return <f64 as crate::Scalar>::dot(
                &xs.iter().map(|x| x.constant_value().unwrap_or(f64::NAN)).collect::<Vec<_>>(),
                coefs,
            )
            .into();
        };
        with_arena(g, |ar| {
            let mut ids = std::mem::take(&mut ar.lin_scratch_ids);
            ids.clear();
            for x in xs {
                ids.push(match x.0 {
                    Repr::Const(v) => ar.constant(v),
                    Repr::Node { graph, id } => {
                        assert_eq!(graph, g, "sx: operands belong to different graphs");
                        NodeId(id)
                    }
                });
            }
            let r = ar.lin(&ids, coefs);
            ar.lin_scratch_ids = ids;
            Sx::built(ar, g, r)
        })
    }

    /// `sign(self)`.
    pub fn sign(self) -> Sx {
        Sx::apply(Op::Sign, self, Sx::ZERO)
    }
}
