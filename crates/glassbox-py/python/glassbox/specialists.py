"""Bring your own specialists: MLPs from numpy arrays or a PyTorch ``nn.Sequential``, written into
a library folder that drives the NMPC and the Governor like the shipped ones.

A specialist maps ``z = (vx, vy, omega, D, delta)`` to the accelerations ``(vx', vy', omega')``:

    y = denorm(W_L s_{L-1}(... s_1(W_1 norm(z) + b_1) ...) + b_L)
    norm(z) = (z - input_mean) / input_std,   denorm(y) = y * output_std + output_mean

with one activation ``s_k`` per hidden layer: ``tanh``, ``relu``, ``softplus``
(``relu(x) + log(1 + exp(-|x|))``) or ``gelu`` (the tanh form, PyTorch's
``nn.GELU(approximate="tanh")``). Everything is float64. :func:`forward` is that formula in numpy.

The folder holds ``library.json`` (format ``glassbox-library``, protocol ``external``) and per
specialist ``specialist_<i>/manifest.json`` (its regime, architecture, activations, normalisation,
the weights' FNV-1a hash) and ``weights.safetensors`` (``layer{k}.weight`` ``(out, in)`` and
``layer{k}.bias``, F64), which the ``safetensors`` package reads. Load it with
``glassbox.Library.load(path, tier="3b")`` or pass it as ``library=`` to ``simulate``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _glassbox

__all__ = ["ACTIVATIONS", "Network", "forward", "from_torch", "save"]

#: The hidden activations a specialist may use (the Rust crate's list: ``forward`` below and
#: ``from_torch`` implement each, tested per activation).
ACTIVATIONS: tuple[str, ...] = _glassbox.ACTIVATIONS


@dataclass
class Network:
    """An MLP specialist: layer weights ``(out, in)`` and biases, input first, one activation per
    hidden layer, and the Z-score normalisation of inputs (5) and outputs (3)."""

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    activations: list[str]
    input_mean: np.ndarray = field(default_factory=lambda: np.zeros(5))
    input_std: np.ndarray = field(default_factory=lambda: np.ones(5))
    output_mean: np.ndarray = field(default_factory=lambda: np.zeros(3))
    output_std: np.ndarray = field(default_factory=lambda: np.ones(3))

    def check(self, name: str = "network") -> None:
        """Raises ``ValueError`` naming the field for a network glassbox cannot use."""
        if len(self.weights) == 0 or len(self.weights) != len(self.biases):
            raise ValueError(f"{name}: {len(self.weights)} weight matrices and {len(self.biases)} bias vectors")
        if len(self.activations) != len(self.weights) - 1:
            raise ValueError(
                f"{name}.activations: {len(self.activations)} given, {len(self.weights) - 1} hidden layer(s)"
            )
        for a in self.activations:
            if a not in ACTIVATIONS:
                raise ValueError(f"{name}.activations: unknown activation `{a}` (valid: {', '.join(ACTIVATIONS)})")
        n_in = 5
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            w, b = np.asarray(w), np.asarray(b)
            if w.ndim != 2 or w.shape[1] != n_in or b.shape != (w.shape[0],):
                raise ValueError(
                    f"{name}.weights[{i}]: shape {w.shape} with bias {b.shape}; expected ({'out'}, {n_in}) and (out,)"
                )
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ValueError(f"{name}.weights[{i}]: non-finite values")
            n_in = w.shape[0]
        if n_in != 3:
            raise ValueError(f"{name}: {n_in} outputs; a specialist gives 3 (vx', vy', omega')")
        for attr, n in (("input_mean", 5), ("input_std", 5), ("output_mean", 3), ("output_std", 3)):
            v = np.asarray(getattr(self, attr), dtype=np.float64)
            if v.shape != (n,) or not np.all(np.isfinite(v)) or (attr.endswith("std") and np.any(v <= 0)):
                raise ValueError(f"{name}.{attr}: {v.tolist()}; expected {n} finite values (std positive)")


def _act(name: str, x: np.ndarray) -> np.ndarray:
    if name == "tanh":
        return np.tanh(x)
    if name == "relu":
        return (x + np.abs(x)) * 0.5
    if name == "softplus":
        return (x + np.abs(x)) * 0.5 + np.log(1.0 + np.exp(-np.abs(x)))
    if name == "gelu":
        inner = (x + x * x * x * 0.044715) * math.sqrt(2.0 / math.pi)
        return x * (1.0 + np.tanh(inner)) * 0.5
    raise ValueError(f"unknown activation `{name}` (valid: {', '.join(ACTIVATIONS)})")


def forward(net: Network, z: Any) -> np.ndarray:
    """The network's accelerations at ``z`` (``(n, 5)`` or ``(5,)``), in numpy: the reference the
    Rust evaluation is tested against."""
    z = np.asarray(z, dtype=np.float64)
    h = (z - np.asarray(net.input_mean)) / np.asarray(net.input_std)
    last = len(net.weights) - 1
    for k, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        h = h @ np.asarray(w, dtype=np.float64).T + np.asarray(b, dtype=np.float64)
        if k < last:
            h = _act(net.activations[k], h)
    return h * np.asarray(net.output_std) + np.asarray(net.output_mean)


def from_torch(module: Any, input_mean=None, input_std=None, output_mean=None, output_std=None) -> Network:
    """A :class:`Network` from a PyTorch ``nn.Sequential`` of ``Linear`` layers and ``Tanh``,
    ``ReLU``, ``Softplus`` (``beta=1``) or ``GELU(approximate="tanh")`` activations (torch is not
    a dependency: this imports it). The weights are copied as float64."""
    import torch  # noqa: F401  (only to fail clearly when torch is missing)
    from torch import nn

    weights, biases, acts = [], [], []
    for i, m in enumerate(module):
        if isinstance(m, nn.Linear):
            weights.append(m.weight.detach().to(torch.float64).cpu().numpy().copy())
            b = (
                m.bias.detach().to(torch.float64).cpu().numpy().copy()
                if m.bias is not None
                else np.zeros(m.out_features)
            )
            biases.append(b)
        elif isinstance(m, nn.Tanh):
            acts.append("tanh")
        elif isinstance(m, nn.ReLU):
            acts.append("relu")
        elif isinstance(m, nn.Softplus):
            if m.beta != 1:
                raise ValueError(f"module[{i}]: Softplus(beta={m.beta}); glassbox's softplus has beta 1")
            acts.append("softplus")
        elif isinstance(m, nn.GELU):
            if m.approximate != "tanh":
                raise ValueError(f"module[{i}]: GELU(approximate='{m.approximate}'); use approximate='tanh'")
            acts.append("gelu")
        else:
            raise ValueError(f"module[{i}]: {type(m).__name__} (valid: Linear, Tanh, ReLU, Softplus, GELU)")
    net = Network(weights, biases, acts)
    for attr, v in (
        ("input_mean", input_mean),
        ("input_std", input_std),
        ("output_mean", output_mean),
        ("output_std", output_std),
    ):
        if v is not None:
            setattr(net, attr, np.asarray(v, dtype=np.float64))
    return net


def _is_torch_module(x: Any) -> bool:
    return type(x).__module__.startswith("torch.") and hasattr(x, "parameters")


def save(
    path: str | os.PathLike[str],
    networks: Sequence[Network | Any],
    regimes: Sequence[tuple[float, float, float] | dict[str, float]],
    car: str = "orca",
    overwrite: bool = False,
) -> str:
    """Writes ``networks`` (``Network``\\ s or torch ``nn.Sequential``\\ s), one per regime
    ``(mu, mass, drag)``, into the library folder ``path``; returns the path. Everything is checked
    before anything is written; an existing library is replaced only with ``overwrite``."""
    if len(networks) != len(regimes):
        raise ValueError(f"networks: {len(networks)} networks for {len(regimes)} regimes")
    if len(networks) == 0:
        raise ValueError("networks: at least one")
    specs, sources = [], set()
    for k, (net, reg) in enumerate(zip(networks, regimes, strict=True)):
        if _is_torch_module(net):
            net, src = from_torch(net), "torch"
        elif isinstance(net, Network):
            src = "numpy"
        else:
            raise ValueError(
                f"networks[{k}]: a glassbox.specialists.Network or a torch nn.Sequential, not {type(net).__name__}"
            )
        net.check(f"networks[{k}]")
        sources.add(src)
        r = (reg["mu"], reg["mass"], reg["drag"]) if isinstance(reg, dict) else tuple(reg)
        if len(r) != 3 or not all(math.isfinite(float(v)) and float(v) > 0 for v in r):
            raise ValueError(f"regimes[{k}]: {reg!r}; expected positive finite (mu, mass, drag)")
        specs.append(
            {
                "regime": [float(v) for v in r],
                "layers": [
                    {
                        "weight": np.asarray(w, dtype=np.float64).tolist(),
                        "bias": np.asarray(b, dtype=np.float64).tolist(),
                    }
                    for w, b in zip(net.weights, net.biases, strict=True)
                ],
                "activations": list(net.activations),
                "input_mean": np.asarray(net.input_mean, dtype=np.float64).tolist(),
                "input_std": np.asarray(net.input_std, dtype=np.float64).tolist(),
                "output_mean": np.asarray(net.output_mean, dtype=np.float64).tolist(),
                "output_std": np.asarray(net.output_std, dtype=np.float64).tolist(),
            }
        )
    source = "+".join(sorted(sources))
    _glassbox._save_library(str(path), car, json.dumps(specs), source, overwrite)
    return str(path)
