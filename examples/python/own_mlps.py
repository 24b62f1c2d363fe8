"""Bring your own specialists: 8 MLPs fitted in numpy in seconds (a random tanh layer, the output
layer by least squares on the exact model at each of the shipped library's regimes), saved as a
glassbox library, and driven by the adaptive ensemble NMPC through a wet shift.

    python examples/python/own_mlps.py        # writes out/python/own_library/ and own_mlps.png

Swap the fit for your own training: any `glassbox.specialists.Network` (numpy arrays) or a
PyTorch `nn.Sequential` of Linear and Tanh / ReLU / Softplus / GELU(approximate="tanh") layers.
"""

import pathlib

import glassbox
import numpy as np
from glassbox.specialists import Network, forward, save

out = pathlib.Path("out/python")
out.mkdir(parents=True, exist_ok=True)
rng = np.random.default_rng(0)

# training data: the exact single-track model (Tier 1) at the shipped library's 8 regimes
exact = glassbox.Library.load(glassbox.default_library_path(), tier="1")
lo, hi = np.array([0.3, -0.6, -6.0, -0.1, -0.35]), np.array([3.0, 0.6, 6.0, 1.0, 0.35])
z = lo + (hi - lo) * rng.random((6000, 5))  # (vx, vy, omega, D, delta) over the operating box
y, _ = exact.evaluate(z)  # (6000, 8, 3): (vx', vy', omega') per regime

mean, std = z.mean(0), z.std(0)
w1, b1 = rng.normal(0, 1.5 / np.sqrt(5), (200, 5)), rng.normal(0, 0.5, 200)
phi = np.column_stack([np.tanh(((z - mean) / std) @ w1.T + b1), np.ones(len(z))])
networks = []
for i, regime in enumerate(exact.regimes):
    om, os_ = y[:, i].mean(0), y[:, i].std(0)
    coef, *_ = np.linalg.lstsq(phi, (y[:, i] - om) / os_, rcond=None)
    net = Network([w1, coef[:-1].T], [b1, coef[-1]], ["tanh"], mean, std, om, os_)
    rmse = np.sqrt(np.mean(((forward(net, z) - y[:, i]) / os_) ** 2))
    print(f"specialist {i} {tuple(regime.values())}: normalised RMSE {rmse:.3f}")
    networks.append(net)

library = out / "own_library"
save(library, networks, [tuple(r.values()) for r in exact.regimes], overwrite=True)
print(f"wrote {library}/library.json and 8 specialists")

summary, samples = glassbox.simulate(
    library=library, tier="3b", controller="adaptive", solver="rti", scenario="nominal", timings=False
)
print(
    f"nominal: {summary['verdict']}, {summary['laps']:.2f} laps, off-track steps {summary['off_track_steps']}, "
    f"position RMSE {summary['post_shift']['rmse']['position']:.4f} m"
)
summary, samples = glassbox.simulate(
    library=library, tier="3b", controller="adaptive", solver="rti", scenario="wet", timings=False
)
print(
    f"wet: {summary['verdict']}, off-track steps {summary['off_track_steps']}, post-shift position RMSE "
    f"{summary['post_shift']['rmse']['position']:.4f} m, implied mu after the shift "
    f"{summary['belief_post'][0]:.2f} (mean; the plant's 0.5)"
)

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    print("matplotlib is not installed: no figure")
else:
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t = samples["t"]
    a.plot(t, samples["belief_mu"], label="implied mu (the blend)")
    a.plot(t, samples["true_mu"], "k--", label="plant's mu")
    a.set_ylabel("friction")
    a.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, frameon=False)
    b.plot(t, 100 * samples["cross_track"])
    b.set_ylabel("cross-track [cm]")
    b.set_xlabel("t [s]")
    for ax in (a, b):
        ax.axvline(summary["shift_at_s"], color="grey", ls=":")
    fig.suptitle("Your own 8 MLP specialists driving the adaptive NMPC, wet from the dotted line")
    fig.tight_layout()
    fig.savefig(out / "own_mlps.png", dpi=120)
    print(f"wrote {out / 'own_mlps.png'}")
