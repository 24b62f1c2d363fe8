"""Quickstart: the shipped specialist library, the adaptive controller that `glassbox simulate`
measures, two laps of the built-in circuit with the track turning wet after one, and a figure.

    pip install ./crates/glassbox-py          # from the repository root (numpy comes with it)
    python examples/python/quickstart.py      # writes out/python/quickstart.png with matplotlib

The loop is the one a car's stack writes: measure, step (the critical path), send the command,
prepare (while the car moves). The plant here is the simulator's; on a car, the measurement comes
from its sensors. `glassbox.simulate(...)` runs the same loop inside Rust.
"""

import pathlib

import glassbox
import numpy as np

library = glassbox.Library.load(glassbox.default_library_path())  # models/orca/hybrid, 8 MLPs
print(library, "regimes (mu, mass, drag):", [tuple(r.values()) for r in library.regimes])
track = glassbox.Track.builtin()

runs = {}
for name in ("adaptive", "frozen"):
    controller = glassbox.Controller(controller=name, scenario="wet", solver="rti")
    plant = glassbox.Plant(controller)
    path, errors, times, mu = [], [], [], []
    steps = int(2 * track.length / 1.0 / 0.02)  # two laps at 1 m/s; the track turns wet after one
    for _ in range(steps):
        m = plant.measure()
        r = controller.step(plant.time, m.controller)  # estimator, Governor, solve
        plant.actuate(r.u, r.latency_s)  # the command goes to the wheels
        controller.prepare()  # while the car moves
        x = plant.advance()
        path.append(x[:2])
        errors.append(abs(r.cross_track))
        times.append(r.solve_s)
        mu.append(r.belief["mu"])
    runs[name] = (np.asarray(path), np.asarray(errors), np.asarray(mu))
    half = steps // 2
    print(
        f"{name}: position error RMSE dry {np.sqrt(np.mean(runs[name][1][:half] ** 2)):.4f} m, "
        f"wet {np.sqrt(np.mean(runs[name][1][half:] ** 2)):.4f} m; implied friction at the end "
        f"{mu[-1]:.2f} (the plant's: 0.5); solve median {1e3 * np.median(times):.3f} ms"
    )

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    print("matplotlib is not installed: no figure")
else:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    c = track.points
    a.plot(c[:, 0], c[:, 1], "k--", lw=0.8, label="centre line")
    for name, (path, _, _) in runs.items():
        a.plot(path[:, 0], path[:, 1], label=name)
    a.set_aspect("equal")
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    a.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, frameon=False)
    for name, (_, errors, _) in runs.items():
        t = 0.02 * np.arange(len(errors))
        b.plot(t, 100 * errors, label=name)
    b.axvline(t[len(t) // 2], color="grey", ls=":", label="track turns wet")
    b.set_xlabel("t [s]")
    b.set_ylabel("distance to the centre line [cm]")
    b.legend()
    fig.suptitle("glassbox from Python: the adaptive and the frozen 8-specialist controller (RTI)")
    fig.tight_layout()
    out = pathlib.Path("out/python")
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "quickstart.png", dpi=120)
    print(f"wrote {out / 'quickstart.png'}")
