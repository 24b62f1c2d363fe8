"""Quickstart: the shipped specialist library, the ensemble NMPC, one lap of the built-in circuit
with the track turning wet halfway, and a figure.

    pip install ./crates/glassbox-py          # from the repository root (numpy comes with it)
    python examples/python/quickstart.py      # writes out/python/quickstart.png with matplotlib

The loop is the one a CasADi/acados user writes: measure, solve, apply. The blend weights are
fixed here (the nominal specialist); `glassbox.simulate(...)` runs the full adaptive loop, the
Governor included, exactly as the CLI does.
"""

import pathlib

import glassbox
import numpy as np

track = glassbox.Track.builtin()
library = glassbox.Library.load(glassbox.default_library_path())  # models/orca/hybrid, 8 MLPs
print(library, "regimes (mu, mass, drag):", [tuple(r.values()) for r in library.regimes])

nmpc = glassbox.Nmpc(model="ensemble", library=library, solver="rti")
weights = np.zeros(len(library))
weights[0] = 1.0  # the nominal specialist
dry, wet = glassbox.Plant(regime=(1.0, 1.0, 1.0)), glassbox.Plant(regime=(0.5, 1.0, 1.0))

p0, p1 = track.points[0], track.points[1]
x = np.array([p0[0], p0[1], np.arctan2(p1[1] - p0[1], p1[0] - p0[0]), 1.0, 0.0, 0.0])
u = np.zeros(2)
v_ref, steps = 1.0, int(track.length / 1.0 / 0.02)
path, errors, times = [], [], []
for k in range(steps):
    s = track.project(x[0], x[1])
    reference = track.reference(s, v_ref)  # r_1..r_H along the centre line
    result = nmpc.solve(x, u, reference, weights)
    u = result.u if result.usable else u  # keep the last input on a failed solve
    times.append(result.time_s)
    errors.append(float(np.hypot(*(x[:2] - track.position(s)))))
    path.append(x[:2].copy())
    plant = dry if k < steps // 2 else wet
    x = plant.step(x, u)

errors = np.asarray(errors)
half = steps // 2
print(
    f"{steps} samples; position error RMSE dry {np.sqrt(np.mean(errors[:half] ** 2)):.4f} m, "
    f"wet {np.sqrt(np.mean(errors[half:] ** 2)):.4f} m (the blend stays nominal: no Governor here)"
)
print("the adaptive loop re-blends the specialists in the wet: glassbox.simulate(controller='adaptive')")
print(f"solve time median {1e3 * np.median(times):.3f} ms, max {1e3 * np.max(times):.2f} ms")

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    print("matplotlib is not installed: no figure")
else:
    path = np.asarray(path)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    c = track.points
    a.plot(c[:, 0], c[:, 1], "k--", lw=0.8, label="centre line")
    a.plot(path[:half, 0], path[:half, 1], label="dry")
    a.plot(path[half:, 0], path[half:, 1], label="wet (mu 0.5)")
    a.set_aspect("equal")
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    a.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, frameon=False)
    t = 0.02 * np.arange(steps)
    b.plot(t, 100 * errors)
    b.axvline(t[half], color="grey", ls=":", label="track turns wet")
    b.set_xlabel("t [s]")
    b.set_ylabel("distance to the centre line [cm]")
    b.legend()
    fig.suptitle("glassbox from Python: the 8-specialist ensemble NMPC (RTI) on the built-in circuit")
    fig.tight_layout()
    out = pathlib.Path("out/python")
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "quickstart.png", dpi=120)
    print(f"wrote {out / 'quickstart.png'}")
