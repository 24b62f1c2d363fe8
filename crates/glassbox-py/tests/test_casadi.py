"""The ensemble handed to CasADi: the exported stage graph as a casadi.Function equals glassbox's
stage tape, values and Jacobians, at 100 random points and blends."""

import subprocess

import glassbox
import numpy as np
import pytest
from test_glassbox import LIBRARY, cli

casadi = pytest.importorskip("casadi")


def test_to_casadi_equals_the_stage_tape_at_100_points(tmp_path):
    export = tmp_path / "stage.json"
    subprocess.run(
        [str(cli()), "audit", "--graph", "--library", str(LIBRARY), "--export", str(export), "--json"],
        check=True,
        capture_output=True,
    )
    f = glassbox.to_casadi(export)
    assert f.name_in() == ["x", "u", "w"] and f.size1_out(0) == 6
    X, U, W = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2), casadi.SX.sym("w", 8)
    F = f(X, U, W)
    jac = casadi.Function("stage_jacobians", [X, U, W], [F, casadi.jacobian(F, X), casadi.jacobian(F, U)])
    nmpc = glassbox.Nmpc(model="ensemble", library=glassbox.Library.load(LIBRARY), solver="rti")
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(100):
        x = np.r_[
            rng.uniform(-2, 2, 2), rng.uniform(-3, 3), rng.uniform(0.5, 2.5), rng.uniform(-0.3, 0.3), rng.uniform(-4, 4)
        ]
        u = np.r_[rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35)]
        w = rng.dirichlet(np.full(8, 0.5))
        want = nmpc.stage(x, u, w)
        got = [np.asarray(v) for v in jac(x, u, w)]
        for g, ref in zip(got, want, strict=True):
            g = g.reshape(ref.shape)
            err = np.max(np.abs(g - ref) / (1.0 + np.abs(ref)))
            worst = max(worst, err)
    assert worst <= 1e-12, worst


def test_a_graph_that_is_not_an_export_is_refused(tmp_path):
    with pytest.raises(ValueError, match="sx-graph"):
        glassbox.to_casadi({"format": "onnx"})
    with pytest.raises(ValueError, match="version"):
        glassbox.to_casadi({"format": "sx-graph", "version": 9, "nodes": [], "outputs": []})
