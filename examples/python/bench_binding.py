"""Binding overhead: `Nmpc.solve` (RTI, physics and the 8-specialist ensemble) from Python against
the same solve timed inside Rust, in one process, alternating blocks; and `Controller.step` (the
adaptive controller, tier 3b, RTI, two laps of the built-in track against the simulator's plant)
against the same step timed inside the binding (`Controller.last_step_s`), paired sample by
sample. Prints JSON.

    python examples/python/bench_binding.py [--calls 1000]
"""

import argparse
import json
import time

import glassbox
import numpy as np


def stats(seconds):
    us = np.asarray(seconds) * 1e6
    return {"median_us": float(np.median(us)), "min_us": float(us.min()), "max_us": float(us.max())}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--blocks", type=int, default=5)
    args = ap.parse_args()
    track = glassbox.Track.builtin()
    p0, p1 = track.points[0], track.points[1]
    x0 = np.array([p0[0], p0[1], float(np.arctan2(p1[1] - p0[1], p1[0] - p0[0])), 1.0, 0.0, 0.0])
    u_prev = np.zeros(2)
    ref = track.reference(0.0, 1.0)
    lib = glassbox.Library.load(glassbox.default_library_path())
    out = {"calls": args.calls, "blocks": args.blocks, "solver": "rti", "models": {}}
    for model in ("physics", "ensemble"):
        nmpc = glassbox.Nmpc(model=model, library=lib if model == "ensemble" else None, solver="rti")
        params = np.ones(3) if model == "physics" else np.full(8, 1.0 / 8)
        per = max(1, args.calls // args.blocks)
        py_t, rust_t = [], []
        nmpc.solve(x0, u_prev, ref, params)  # warm up
        for _ in range(args.blocks):
            for _ in range(per):
                t = time.perf_counter()
                nmpc.solve(x0, u_prev, ref, params)
                py_t.append(time.perf_counter() - t)
            rust_t.extend(nmpc._nmpc._time_solves(x0, u_prev, ref, params, per))
        py_s, rust_s = stats(py_t), stats(rust_t)
        out["models"][model] = {
            "python": py_s,
            "rust": rust_s,
            "overhead_us": py_s["median_us"] - rust_s["median_us"],
            "ratio": py_s["median_us"] / rust_s["median_us"],
        }
    out["controller"] = controller_overhead()
    print(json.dumps(out, indent=2))


def controller_overhead():
    """`Controller.step` from Python against the same call's time inside Rust, per sample."""
    c = glassbox.Controller(tier="3b", scenario="wet", solver="rti")
    plant = glassbox.Plant(c)
    py_t, rust_t = [], []
    for _ in range(1790):
        m = plant.measure()
        t = time.perf_counter()
        r = c.step(plant.time, m.controller)
        py_t.append(time.perf_counter() - t)
        rust_t.append(c.last_step_s)
        plant.actuate(r.u, r.latency_s)
        c.prepare()
        plant.advance()
    paired = np.asarray(py_t) - np.asarray(rust_t)
    py_s, rust_s = stats(py_t), stats(rust_t)
    return {
        "python": py_s,
        "rust": rust_s,
        "overhead_us": stats(paired),
        "ratio": py_s["median_us"] / rust_s["median_us"],
    }


if __name__ == "__main__":
    main()
