//! Inspection of graphs: DOT and versioned JSON export (and JSON import), statistics, a stable
//! content hash, and derivatives decomposed into per-scope contributions (the audit view).

use crate::graph::{Graph, Node, NodeId, NONE};
use crate::ops::Op;
use crate::{Sx, SxError};
use serde::Serialize;
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;

/// The JSON format's name and version. Readers reject other versions. Version 2 added linear
/// combinations (`{"op": "lin", "args": [...], "coefs": [...]}`); version 1 files are read too.
pub const FORMAT: &str = "sx-graph";
pub const VERSION: u64 = 2;
/// Versions this build reads.
pub const READS: [u64; 2] = [1, 2];
/// Salt of the content hash's scheme (independent of the file format's version, so graphs that
/// version 1 could express keep their hash).
const HASH_SCHEME: u64 = 1;

/// A node of the canonical order with its operands (the terms' arguments and coefficients for a
/// linear combination).
struct CNode {
    id: NodeId,
    nd: Node,
    args: Vec<NodeId>,
    coefs: Vec<f64>,
}

/// The reachable subgraph of some outputs in canonical order: a post-order depth-first walk from
/// the outputs, arguments in stored order. Independent of arena numbering.
fn canonical(graph: &Graph, outputs: &[Sx]) -> (Vec<CNode>, HashMap<u32, u32>) {
    graph.with(|a| {
        let mut order = Vec::new();
        let mut index: HashMap<u32, u32> = HashMap::new();
        let mut stack: Vec<(NodeId, bool)> =
            outputs.iter().rev().filter_map(|o| o.node_id()).map(|i| (i, false)).collect();
        while let Some((id, expanded)) = stack.pop() {
            if index.contains_key(&id.0) {
                continue;
            }
            let nd = *a.node(id);
            if expanded {
                index.insert(id.0, order.len() as u32);
                let (args, coefs) = (a.operands(&nd).to_vec(), a.lin_terms(&nd).1.to_vec());
                order.push(CNode { id, nd, args, coefs });
            } else {
                stack.push((id, true));
                for &x in a.operands(&nd).iter().rev() {
                    if !index.contains_key(&x.0) {
                        stack.push((x, false));
                    }
                }
            }
        }
        (order, index)
    })
}

/// Output reference in exports: a node index or an inline constant.
fn output_ref(o: &Sx, index: &HashMap<u32, u32>) -> Value {
    match o.node_id() {
        Some(id) => json!(index[&id.0]),
        None => json!({ "const": num(o.constant_value().unwrap_or(f64::NAN)) }),
    }
}

fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        json!(v.to_string()) // "NaN", "inf", "-inf"
    }
}

/// Serialises the subgraph of `outputs` as versioned JSON.
pub fn to_json(graph: &Graph, outputs: &[Sx]) -> String {
    let (order, index) = canonical(graph, outputs);
    let mut scopes: Vec<String> = Vec::new();
    let mut scope_ix: HashMap<u32, usize> = HashMap::new();
    let nodes: Vec<Value> = order
        .iter()
        .map(|CNode { id, nd, args, coefs }| {
            let s = *scope_ix.entry(nd.scope.0).or_insert_with(|| {
                scopes.push(graph.scope_name(nd.scope));
                scopes.len() - 1
            });
            let info = nd.op.info();
            match nd.op {
                Op::Const => json!({ "op": "const", "value": num(nd.value), "scope": s }),
                Op::Symbol => {
                    json!({ "op": "symbol", "name": graph.symbol_name(graph.handle(*id)), "scope": s })
                }
                _ => {
                    let args: Vec<u32> = args.iter().map(|x| index[&x.0]).collect();
                    if nd.op == Op::Lin {
                        let coefs: Vec<Value> = coefs.iter().map(|&k| num(k)).collect();
                        json!({ "op": info.name, "args": args, "coefs": coefs, "scope": s })
                    } else {
                        json!({ "op": info.name, "args": args, "scope": s })
                    }
                }
            }
        })
        .collect();
    let outs: Vec<Value> = outputs.iter().map(|o| output_ref(o, &index)).collect();
    let doc =
        json!({ "format": FORMAT, "version": VERSION, "scopes": scopes, "nodes": nodes, "outputs": outs });
    serde_json::to_string(&doc).unwrap_or_default()
}

/// A graph read back from JSON.
pub struct Imported {
    pub graph: Graph,
    pub outputs: Vec<Sx>,
    /// The symbols, in the order they appear in the file.
    pub symbols: Vec<Sx>,
}

fn jerr(position: impl Into<String>, message: impl Into<String>) -> SxError {
    SxError::Json { position: position.into(), message: message.into() }
}

fn parse_num(v: &Value, pos: &str) -> Result<f64, SxError> {
    match v {
        Value::Number(n) => n.as_f64().ok_or_else(|| jerr(pos, "not a number")),
        Value::String(s) => s.parse::<f64>().map_err(|_| jerr(pos, format!("`{s}` is not a number"))),
        _ => Err(jerr(pos, "expected a number")),
    }
}

/// Reads a graph written by [`to_json`]. Errors name the position (`nodes[17].args[1]`, or the
/// line and column of a syntax error).
pub fn from_json(text: &str) -> Result<Imported, SxError> {
    let doc: Value = serde_json::from_str(text)
        .map_err(|e| jerr(format!("line {} column {}", e.line(), e.column()), e.to_string()))?;
    let format = doc.get("format").and_then(Value::as_str);
    if format != Some(FORMAT) {
        return Err(jerr("format", format!("expected \"{FORMAT}\", found {:?}", doc.get("format"))));
    }
    let version = doc
        .get("version")
        .and_then(Value::as_u64)
        .ok_or_else(|| jerr("version", "missing or not an integer"))?;
    if !READS.contains(&version) {
        return Err(SxError::Version { found: version, supported: VERSION });
    }
    let scopes: Vec<String> = doc
        .get("scopes")
        .and_then(Value::as_array)
        .ok_or_else(|| jerr("scopes", "missing or not an array"))?
        .iter()
        .enumerate()
        .map(|(i, s)| {
            s.as_str().map(str::to_string).ok_or_else(|| jerr(format!("scopes[{i}]"), "not a string"))
        })
        .collect::<Result<_, _>>()?;
    let nodes =
        doc.get("nodes").and_then(Value::as_array).ok_or_else(|| jerr("nodes", "missing or not an array"))?;
    let graph = Graph::new();
    let mut ids: Vec<NodeId> = Vec::with_capacity(nodes.len());
    let mut symbols = Vec::new();
    for (i, n) in nodes.iter().enumerate() {
        let pos = format!("nodes[{i}]");
        let op_name = n.get("op").and_then(Value::as_str).ok_or_else(|| jerr(&pos, "missing \"op\""))?;
        let op = Op::from_name(op_name)
            .ok_or_else(|| jerr(format!("{pos}.op"), format!("unknown operation `{op_name}`")))?;
        let scope = n.get("scope").and_then(Value::as_u64).unwrap_or(0) as usize;
        let scope_name = scopes
            .get(scope)
            .ok_or_else(|| jerr(format!("{pos}.scope"), format!("scope {scope} is not defined")))?;
        let id = graph.with(|a| {
            let s = a.intern_scope(scope_name);
            a.scope_stack_push(s);
            // (popped on every path, errors included)
            let r = import_node(a, op, n, version, &ids, i, &pos);
            a.scope_stack_pop();
            r
        })?;
        if op == Op::Symbol {
            symbols.push(graph.handle(id));
        }
        ids.push(id);
    }
    let outs = doc
        .get("outputs")
        .and_then(Value::as_array)
        .ok_or_else(|| jerr("outputs", "missing or not an array"))?;
    let outputs = outs
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let pos = format!("outputs[{k}]");
            if let Some(c) = o.get("const") {
                return parse_num(c, &pos).map(Sx::from);
            }
            let j = o.as_u64().ok_or_else(|| jerr(&pos, "not a node index"))? as usize;
            ids.get(j)
                .map(|id| graph.handle(*id))
                .ok_or_else(|| jerr(&pos, format!("node {j} is not defined")))
        })
        .collect::<Result<_, _>>()?;
    Ok(Imported { graph, outputs, symbols })
}

/// Node `i` of an import, built in the arena's current scope.
fn import_node(
    a: &mut crate::graph::Arena,
    op: Op,
    n: &Value,
    version: u64,
    ids: &[NodeId],
    i: usize,
    pos: &str,
) -> Result<NodeId, SxError> {
    match op {
        Op::Const => {
            let v = parse_num(n.get("value").unwrap_or(&Value::Null), &format!("{pos}.value"))?;
            Ok(a.constant(v))
        }
        Op::Symbol => {
            let name = n.get("name").and_then(Value::as_str).unwrap_or("");
            let idx = a.symbol_names.len();
            a.symbol_names.push(name.to_string());
            Ok(a.insert(Op::Symbol, NONE, NONE, idx as f64))
        }
        Op::Lin if version < 2 => Err(jerr(format!("{pos}.op"), "`lin` needs format version 2")),
        Op::Lin => import_lin(a, n, ids, i, pos),
        _ => {
            let args = import_args(n, pos)?;
            let (name, arity) = (op.info().name, op.info().arity);
            if args.len() != arity {
                return Err(jerr(
                    format!("{pos}.args"),
                    format!("`{name}` takes {arity} arguments, found {}", args.len()),
                ));
            }
            let mut an = [NONE; 2];
            for (k, v) in args.iter().enumerate() {
                an[k] = import_arg(v, ids, i, &format!("{pos}.args[{k}]"))?;
            }
            if op == Op::Powi && a.node(an[1]).op != Op::Const {
                return Err(jerr(format!("{pos}.args[1]"), "the exponent of powi must be a constant"));
            }
            Ok(a.insert(op, an[0], an[1], 0.0))
        }
    }
}

/// The `args` array of an imported node.
fn import_args<'a>(n: &'a Value, pos: &str) -> Result<&'a Vec<Value>, SxError> {
    n.get("args").and_then(Value::as_array).ok_or_else(|| jerr(format!("{pos}.args"), "missing"))
}

/// An argument of node `i` of an import: the index of a node defined before it.
fn import_arg(v: &Value, ids: &[NodeId], i: usize, pos: &str) -> Result<NodeId, SxError> {
    let j = v.as_u64().ok_or_else(|| jerr(pos, "not a node index"))? as usize;
    if j >= i {
        return Err(jerr(pos, format!("refers to node {j}, which is not defined before node {i}")));
    }
    Ok(ids[j])
}

/// A linear combination node of an import: as many coefficients as arguments, at least two terms
/// (construction simplifies smaller ones away), arguments defined before.
fn import_lin(
    a: &mut crate::graph::Arena,
    n: &Value,
    ids: &[NodeId],
    i: usize,
    pos: &str,
) -> Result<NodeId, SxError> {
    let args = import_args(n, pos)?;
    let coefs = n
        .get("coefs")
        .and_then(Value::as_array)
        .ok_or_else(|| jerr(format!("{pos}.coefs"), "missing or not an array"))?;
    if coefs.len() != args.len() {
        return Err(jerr(
            format!("{pos}.coefs"),
            format!("{} coefficients for {} arguments", coefs.len(), args.len()),
        ));
    }
    if args.len() < 2 {
        return Err(jerr(format!("{pos}.args"), "`lin` takes at least 2 terms"));
    }
    let mut xs = Vec::with_capacity(args.len());
    let mut ks = Vec::with_capacity(args.len());
    for (k, (v, c)) in args.iter().zip(coefs).enumerate() {
        xs.push(import_arg(v, ids, i, &format!("{pos}.args[{k}]"))?);
        ks.push(parse_num(c, &format!("{pos}.coefs[{k}]"))?);
    }
    Ok(a.insert_lin(&xs, &ks))
}

/// A 64-bit content hash (FNV-1a) of the subgraph of `outputs`: operations, structure, constants
/// (bit patterns), symbol names and scopes. Independent of arena numbering, run and machine.
pub fn content_hash(graph: &Graph, outputs: &[Sx]) -> u64 {
    let (order, index) = canonical(graph, outputs);
    let mut h = Fnv::default();
    h.bytes(FORMAT.as_bytes());
    h.u64(HASH_SCHEME);
    for CNode { id, nd, args, coefs } in &order {
        h.bytes(nd.op.info().name.as_bytes());
        h.bytes(graph.scope_name(nd.scope).as_bytes());
        match nd.op {
            Op::Const => h.u64(nd.value.to_bits()),
            Op::Symbol => h.bytes(graph.symbol_name(graph.handle(*id)).unwrap_or_default().as_bytes()),
            _ => {
                let mut args: Vec<u32> = args.iter().map(|x| index[&x.0]).collect();
                if nd.op.info().commutative {
                    args.sort_unstable();
                }
                for a in args {
                    h.u64(a as u64);
                }
                for k in coefs {
                    h.u64(k.to_bits());
                }
            }
        }
    }
    for o in outputs {
        match o.node_id() {
            Some(id) => h.u64(index[&id.0] as u64),
            None => h.u64(o.constant_value().unwrap_or(f64::NAN).to_bits() ^ 0xC0),
        }
    }
    h.0
}

/// FNV-1a, 64 bit.
struct Fnv(u64);
impl Default for Fnv {
    fn default() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}
impl Fnv {
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
        self.u64(b.len() as u64 ^ 0xFF);
    }
    fn u64(&mut self, v: u64) {
        for x in v.to_le_bytes() {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
}

/// Size figures of a subgraph.
#[derive(Clone, Debug, Serialize)]
pub struct GraphStats {
    pub nodes: usize,
    pub symbols: usize,
    pub constants: usize,
    /// Longest path from a leaf to an output, in operations.
    pub depth: usize,
    pub ops: BTreeMap<String, usize>,
    /// Nodes per scope path.
    pub scopes: BTreeMap<String, usize>,
}

/// Statistics of the subgraph of `outputs`.
pub fn stats(graph: &Graph, outputs: &[Sx]) -> GraphStats {
    let (order, index) = canonical(graph, outputs);
    let mut depth = vec![0usize; order.len()];
    let mut s = GraphStats {
        nodes: order.len(),
        symbols: 0,
        constants: 0,
        depth: 0,
        ops: BTreeMap::new(),
        scopes: BTreeMap::new(),
    };
    let mut scope_names: HashMap<u32, String> = HashMap::new();
    for (k, CNode { nd, args, .. }) in order.iter().enumerate() {
        *s.ops.entry(nd.op.info().name.to_string()).or_default() += 1;
        let name = scope_names.entry(nd.scope.0).or_insert_with(|| graph.scope_name(nd.scope)).clone();
        *s.scopes.entry(name).or_default() += 1;
        match nd.op {
            Op::Const => s.constants += 1,
            Op::Symbol => s.symbols += 1,
            _ => {
                depth[k] = 1 + args.iter().map(|x| depth[index[&x.0] as usize]).max().unwrap_or(0);
                s.depth = s.depth.max(depth[k]);
            }
        }
    }
    s
}

/// Graphviz DOT of the subgraph of `outputs`, one cluster per scope.
pub fn to_dot(graph: &Graph, outputs: &[Sx]) -> String {
    let (order, index) = canonical(graph, outputs);
    let mut by_scope: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut edges = String::new();
    for (k, CNode { id, nd, args, .. }) in order.iter().enumerate() {
        let label = match nd.op {
            Op::Const => format!("{}", nd.value),
            Op::Symbol => graph.symbol_name(graph.handle(*id)).unwrap_or_default(),
            _ => nd.op.info().name.to_string(),
        };
        let shape = if matches!(nd.op, Op::Symbol) { "ellipse" } else { "box" };
        by_scope
            .entry(graph.scope_name(nd.scope))
            .or_default()
            .push(format!("n{k} [label=\"{}\", shape={shape}];", label.replace('"', "\\\"")));
        for x in args {
            let _ = writeln!(edges, "  n{} -> n{k};", index[&x.0]);
        }
    }
    let mut s = String::from("digraph sx {\n  rankdir=LR;\n");
    for (c, (scope, nodes)) in by_scope.iter().enumerate() {
        if scope.is_empty() {
            for n in nodes {
                let _ = writeln!(s, "  {n}");
            }
        } else {
            let _ = writeln!(s, "  subgraph cluster_{c} {{\n    label=\"{scope}\";");
            for n in nodes {
                let _ = writeln!(s, "    {n}");
            }
            s.push_str("  }\n");
        }
    }
    for (k, o) in outputs.iter().enumerate() {
        if let Some(id) = o.node_id() {
            let _ = writeln!(
                s,
                "  out{k} [label=\"out[{k}]\", shape=plaintext];\n  n{} -> out{k};",
                index[&id.0]
            );
        }
    }
    s.push_str(&edges);
    s.push_str("}\n");
    s
}

/// One scope's share of a derivative.
#[derive(Clone, Debug)]
pub struct Contribution {
    /// Scope path, truncated to the requested depth (`""` for terms built outside any scope).
    pub scope: String,
    /// The sum of this scope's terms.
    pub expr: Sx,
    /// Number of terms.
    pub terms: usize,
}

/// `d output / d input`, decomposed into contributions by scope: the derivative's top-level sum
/// (the additions, subtractions, negations and linear combinations built outside any scope, e.g.
/// the ensemble blend) is
/// split into terms, and each term is attributed to the first scoped node found below it, truncated
/// to `depth` path components (`1`: `specialist[3]`). The contributions sum to the derivative.
pub fn derivative_by_scope(graph: &Graph, output: Sx, input: Sx, depth: usize) -> Vec<Contribution> {
    let d = graph.jvp(&[output], &[input], &[Sx::from(1.0)])[0];
    let truncate = |s: String| s.split('/').take(depth).collect::<Vec<_>>().join("/");
    // flatten the unscoped sum into signed terms
    let mut terms: Vec<(Sx, bool)> = Vec::new();
    let mut stack = vec![(d, false)];
    while let Some((x, neg)) = stack.pop() {
        let Some(id) = x.node_id() else {
            terms.push((x, neg));
            continue;
        };
        let nd = graph.node(id);
        let unscoped = graph.scope_name(nd.scope).is_empty();
        match nd.op {
            Op::Add if unscoped => {
                stack.push((graph.handle(nd.args[1]), neg));
                stack.push((graph.handle(nd.args[0]), neg));
            }
            Op::Sub if unscoped => {
                stack.push((graph.handle(nd.args[1]), !neg));
                stack.push((graph.handle(nd.args[0]), neg));
            }
            Op::Neg if unscoped => stack.push((graph.handle(nd.args[0]), !neg)),
            Op::Lin if unscoped => {
                let (args, coefs) = (graph.operands(id), graph.lin_coefficients(id));
                for (x, k) in args.iter().zip(coefs).rev() {
                    stack.push((graph.handle(*x) * k, neg));
                }
            }
            _ => terms.push((x, neg)),
        }
    }
    let mut groups: Vec<Contribution> = Vec::new();
    for (t, neg) in terms {
        let scope = truncate(first_scope(graph, t));
        let term = if neg { -t } else { t };
        match groups.iter_mut().find(|c| c.scope == scope) {
            Some(c) => {
                c.expr += term;
                c.terms += 1;
            }
            None => groups.push(Contribution { scope, expr: term, terms: 1 }),
        }
    }
    groups
}

/// The scope of the first node with a non-empty scope in a depth-first walk from `x`.
fn first_scope(graph: &Graph, x: Sx) -> String {
    let Some(root) = x.node_id() else { return String::new() };
    let mut stack = vec![root];
    let mut seen = std::collections::HashSet::new();
    while let Some(id) = stack.pop() {
        if !seen.insert(id) {
            continue;
        }
        let nd = graph.node(id);
        let name = graph.scope_name(nd.scope);
        if !name.is_empty() {
            return name;
        }
        stack.extend(graph.operands(id).into_iter().rev());
    }
    String::new()
}
