"""The ensemble handed to CasADi: a ``casadi.Function`` built from a graph that
``glassbox audit --graph --export FILE.json`` wrote (format ``sx-graph``, versions 1 and 2).

    glassbox audit --graph --library models/orca/hybrid --export stage.json
    f = glassbox.to_casadi("stage.json")      # f(x, u, w) -> F, the discretised stage
    J = casadi.jacobian(f(x, u, w), x)        # CasADi's derivatives, to cross-check glassbox's

Each node becomes one CasADi SX operation (a linear combination ``lin`` a sum of products), so
the CasADi graph computes what glassbox's does, in the same order up to CasADi's own
simplifications. casadi is not a dependency of glassbox: this imports it.
"""

from __future__ import annotations

import json
import os
import re
from typing import Any

__all__ = ["to_casadi"]

_SYMBOL = re.compile(r"^(.*)\[(\d+)\]$")
_ORDER = ("x", "u", "w")


def _num(v: Any) -> float:
    return float(v)  # numbers, or "NaN" / "inf" / "-inf" as strings


def to_casadi(graph: Any, name: str = "glassbox_stage"):
    """A ``casadi.Function`` of an exported graph: ``graph`` is a path, the JSON text, or the
    parsed dict. Inputs: one vector per symbol family (``x[0..6]``, ``u[0..2]``, ``w[0..N]``:
    ``x, u, w`` first, others after in name order); output: the graph's outputs as one vector."""
    import casadi

    if isinstance(graph, (str, os.PathLike)) and os.path.exists(graph):
        with open(graph) as f:
            doc = json.load(f)
    elif isinstance(graph, str):
        doc = json.loads(graph)
    else:
        doc = graph
    if doc.get("format") != "sx-graph":
        raise ValueError(f"graph: format {doc.get('format')!r}, expected 'sx-graph' (glassbox audit --graph --export)")
    if doc.get("version") not in (1, 2):
        raise ValueError(f"graph: version {doc.get('version')!r}; this reader knows 1 and 2")
    nodes = doc["nodes"]
    families: dict[str, int] = {}
    for n in nodes:
        if n["op"] == "symbol":
            m = _SYMBOL.match(n["name"])
            base, i = (m.group(1), int(m.group(2))) if m else (n["name"], 0)
            families[base] = max(families.get(base, 0), i + 1)
    order = [b for b in _ORDER if b in families] + sorted(b for b in families if b not in _ORDER)
    syms = {b: casadi.SX.sym(b, families[b]) for b in order}
    un = {
        "neg": lambda a: -a,
        "sin": casadi.sin,
        "cos": casadi.cos,
        "tan": casadi.tan,
        "atan": casadi.atan,
        "tanh": casadi.tanh,
        "exp": casadi.exp,
        "ln": casadi.log,
        "sqrt": casadi.sqrt,
        "abs": casadi.fabs,
        "sign": casadi.sign,
    }
    bi = {
        "add": lambda a, b: a + b,
        "sub": lambda a, b: a - b,
        "mul": lambda a, b: a * b,
        "div": lambda a, b: a / b,
        "atan2": casadi.atan2,
    }
    vals: list[Any] = []
    for k, n in enumerate(nodes):
        op = n["op"]
        if op == "const":
            v = casadi.SX(_num(n["value"]))
        elif op == "symbol":
            m = _SYMBOL.match(n["name"])
            base, i = (m.group(1), int(m.group(2))) if m else (n["name"], 0)
            v = syms[base][i]
        elif op == "lin":
            v = casadi.SX(0.0)
            for a, c in zip(n["args"], n["coefs"], strict=True):
                v = v + _num(c) * vals[a]
        elif op == "powi":
            a, e = n["args"]
            v = vals[a] ** int(float(casadi.evalf(vals[e])))
        elif op in un:
            v = un[op](vals[n["args"][0]])
        elif op in bi:
            a, b = n["args"]
            v = bi[op](vals[a], vals[b])
        else:
            raise ValueError(f"graph: nodes[{k}]: unknown operation `{op}`")
        vals.append(v)
    outs = []
    for o in doc["outputs"]:
        outs.append(casadi.SX(_num(o["const"])) if isinstance(o, dict) else vals[o])
    return casadi.Function(name, [syms[b] for b in order], [casadi.vertcat(*outs)], order, ["F"])
