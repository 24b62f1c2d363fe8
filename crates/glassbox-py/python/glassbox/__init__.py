"""glassbox from Python: the white-box adaptive NMPC's library, solver and experiments.

Every number comes from the Rust crate, computed as the ``glassbox`` CLI computes it; this module
shapes the results into numpy arrays and dicts. Solves and simulations release the GIL.

    import glassbox
    lib = glassbox.Library.load(glassbox.default_library_path())
    values, jac = lib.evaluate([[1.0, 0.0, 0.0, 0.3, 0.05]])      # (1, 8, 3), (1, 8, 3, 5)
    summary, samples = glassbox.simulate(scenario="wet", controller="adaptive")
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from . import _glassbox, specialists
from ._glassbox import __version__, default_library_path
from .casadi_export import to_casadi

__all__ = [
    "Library",
    "Track",
    "Nmpc",
    "SolveResult",
    "AdaptiveMpc",
    "Step",
    "Plant",
    "simulate",
    "study",
    "default_library_path",
    "specialists",
    "to_casadi",
    "STATE",
    "INPUT",
    "Z",
    "__version__",
]

#: State names, in order: position, heading, body velocities, yaw rate.
STATE = ("x", "y", "psi", "vx", "vy", "omega")
#: Input names: drive command and steering angle.
INPUT = ("D", "delta")
#: A specialist's inputs ``z``.
Z = ("vx", "vy", "omega", "D", "delta")


def _f64(a: Any, name: str) -> np.ndarray:
    """A C-contiguous float64 array, or a ValueError naming the argument."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous:
        return a
    try:
        arr = np.asarray(a)
    except Exception as e:  # pragma: no cover - numpy's own message is clear enough
        raise ValueError(f"{name}: {e}") from None
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected a float64 array, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.float64)


class Library:
    """A specialist library: frozen regime specialists, their regimes, values and Jacobians."""

    def __init__(self, native: _glassbox.Library):
        self._lib = native

    @staticmethod
    def load(path: str | os.PathLike[str], car: str = "orca", tier: str = "3b") -> Library:
        """Loads a library folder (``library.json``, manifests, weights) as ``tier``'s specialists.

        ``tier``: ``1`` (the exact models at the library's regimes), ``3a`` or ``3b`` (its MLPs).
        Raises ``FileNotFoundError`` for a missing folder, ``ValueError`` for a malformed one.
        """
        return Library(_glassbox.Library.load(str(path), car, tier))

    @property
    def path(self) -> str:
        return str(self._lib.path)

    @property
    def tier(self) -> str:
        return self._lib.tier

    @property
    def regimes(self) -> list[dict[str, float]]:
        """Each specialist's regime, in weight order: ``{"mu", "mass", "drag"}`` scales."""
        return [{"mu": m, "mass": ms, "drag": d} for (m, ms, d) in self._lib.regimes]

    def __len__(self) -> int:
        return len(self._lib)

    def __repr__(self) -> str:
        return repr(self._lib)

    def evaluate(self, z: Any) -> tuple[np.ndarray, np.ndarray]:
        """Every specialist's accelerations ``(vx', vy', omega')`` and their Jacobian in ``z``.

        ``z``: shape ``(n, 5)`` (or ``(5,)``), columns :data:`Z`. Returns ``values`` of shape
        ``(n, N, 3)`` and ``jacobians`` of shape ``(n, N, 3, 5)`` (``N`` specialists), from the
        same graph the solver differentiates.
        """
        arr = _f64(z, "Z")
        single = arr.ndim == 1
        if single:
            arr = arr.reshape(1, -1)
        v, j, n = self._lib._evaluate(arr)
        rows = arr.shape[0]
        values = np.asarray(v, dtype=np.float64).reshape(rows, n, 3)
        jac = np.asarray(j, dtype=np.float64).reshape(rows, n, 3, 5)
        return (values[0], jac[0]) if single else (values, jac)

    def audit(self, z: Any, weights: Any = None) -> dict[str, Any]:
        """Which specialist made which entry of the blend's Jacobian at ``z`` (5) with
        ``weights`` (default uniform), as ``glassbox audit --z`` prints it: ``value``,
        ``jacobian`` (3 x 5), ``specialist_values``, ``contributions`` (``w_i dPsi_i/dz``) and
        ``max_rel_sum_error`` (how exactly the contributions sum to the blend's entries)."""
        n = len(self)
        w = np.full(n, 1.0 / n) if weights is None else weights
        return json.loads(self._lib._audit(z, w))


class Track:
    """A track: centre line, width, length, and the NMPC's reference along it."""

    def __init__(self, native: _glassbox.Track):
        self._track = native

    @staticmethod
    def load(path: str | os.PathLike[str]) -> Track:
        """``builtin``, a folder with ``<name>_center.txt`` (ETHZ), such a file, or a CSV ``x,y[,width]``."""
        return Track(_glassbox.Track.load(str(path)))

    @staticmethod
    def builtin() -> Track:
        """The built-in 1:43 circuit (17.85 m, no data files needed)."""
        return Track(_glassbox.Track.builtin())

    @property
    def name(self) -> str:
        return self._track.name

    @property
    def length(self) -> float:
        return self._track.length

    @property
    def width(self) -> float | None:
        return self._track.width

    @property
    def points(self) -> np.ndarray:
        """The centre points as read, shape ``(n, 2)``."""
        return np.asarray(self._track._points(), dtype=np.float64).reshape(-1, 2)

    def position(self, s: float) -> np.ndarray:
        """The centre-line point at arc length ``s`` (periodic)."""
        return np.asarray(self._track.position(float(s)))

    def project(self, x: float, y: float) -> float:
        """Arc length of the centre-line point nearest to ``(x, y)``."""
        return self._track.project(float(x), float(y))

    def reference(self, s: float, v_ref: float, horizon: int = 15, ts: float = 0.02) -> np.ndarray:
        """The ``horizon`` reference points ``r_1..r_H`` from arc length ``s`` at ``v_ref``, ``(H, 2)``."""
        r = self._track._reference(float(s), float(v_ref), int(horizon), float(ts))
        return np.asarray(r, dtype=np.float64).reshape(-1, 2)

    def __repr__(self) -> str:
        return repr(self._track)


class SolveResult(NamedTuple):
    """One NMPC solve: the input to apply, the plan, and how the solve went (a named tuple: cheap
    to make at every sample)."""

    #: The first planned input ``(D, delta)``.
    u: np.ndarray
    #: Planned states ``x_0..x_H``, shape ``(H + 1, 6)`` (fresh arrays at every solve).
    x_plan: np.ndarray
    #: Planned inputs ``u_0..u_{H-1}``, shape ``(H, 2)``.
    u_plan: np.ndarray
    #: ``solved``, ``max_iterations``, ``deadline``, ``qp_failure``, ``non_finite``, ...
    status: str
    iterations: int
    #: Wall time of the solve, s.
    time_s: float
    objective: float
    kkt: float

    @property
    def usable(self) -> bool:
        """Whether the plan can be applied (solved, or stopped at an iteration or time limit)."""
        return self.status in ("solved", "max_iterations", "deadline")


class Nmpc:
    """The NMPC: the OCP (physics, or the ensemble of a library) and its native solver.

    ``model``: ``physics`` (parameters: the regime scales ``(mu, mass, drag)``) or ``ensemble``
    (parameters: the blend weights of ``library``'s specialists, on the simplex). ``solver``:
    ``sqp`` (converged) or ``rti`` (one QP per call); ``qp``: ``riccati`` or ``clarabel``.
    The workspace is allocated once; each :meth:`solve` is warm started from the last plan.
    """

    def __init__(
        self,
        car: str = "orca",
        model: str = "physics",
        library: Library | None = None,
        solver: str = "sqp",
        qp: str = "riccati",
    ):
        native = library._lib if library is not None else None
        self._nmpc = _glassbox.Nmpc(car, model, native, solver, qp)
        self._horizon = self._nmpc.horizon

    @property
    def horizon(self) -> int:
        return self._nmpc.horizon

    @property
    def n_params(self) -> int:
        return self._nmpc.n_params

    @property
    def model(self) -> str:
        return self._nmpc.model

    def solve(self, x0: Any, u_prev: Any, reference: Any, params: Any = None) -> SolveResult:
        """Solves from state ``x0`` (6) with the previous input ``u_prev`` (2) along ``reference``
        (``(H, 2)``, e.g. :meth:`Track.reference`). ``params``: the regime ``(mu, mass, drag)``
        for physics (default nominal), the weights for an ensemble (default uniform)."""
        if params is None:
            n = self.n_params
            params = np.ones(n) if self.model == "physics" else np.full(n, 1.0 / n)
        h = self._horizon
        xp, up = np.empty((h + 1, 6)), np.empty((h, 2))
        # the arguments go to Rust as given: it reads float64 arrays directly and converts the rest
        status, iterations, time_s, objective, kkt = self._nmpc._solve(x0, u_prev, reference, params, xp, up)
        return SolveResult(up[0].copy(), xp, up, status, iterations, time_s, objective, kkt)

    def stage(self, x: Any, u: Any, params: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The discretised stage ``F(x, u; params)`` (6) and its Jacobians ``A = dF/dx`` (6 x 6)
        and ``B = dF/du`` (6 x 2), from the tape the solver evaluates."""
        if params is None:
            n = self.n_params
            params = np.ones(n) if self.model == "physics" else np.full(n, 1.0 / n)
        f, a, b = self._nmpc._stage(x, u, params)
        return np.asarray(f), np.asarray(a).reshape(6, 6), np.asarray(b).reshape(6, 2)

    def reset(self) -> None:
        """Forgets the warm start."""
        self._nmpc.reset()


@dataclass(frozen=True)
class Step:
    """One sample of the adaptive NMPC."""

    #: The input applied ``(D, delta)``.
    u: np.ndarray
    status: str
    #: The input came from the last good plan (the solve failed).
    fallback: bool
    iterations: int
    time_s: float
    #: Cross-track error, m (positive to the left), and the arc length of the car's projection.
    cross_track: float
    s: float
    #: What the Governor did at this sample (``updated``, ``frozen``, ``rejected``, ...; ``None``
    #: for :meth:`AdaptiveMpc.solve` alone).
    governor: str | None = None


def _step(t: tuple, governor: str | None = None) -> Step:
    u, status, fallback, iterations, time_s, cross_track, s = t
    return Step(np.asarray(u), status, fallback, iterations, time_s, cross_track, s, governor)


class AdaptiveMpc:
    """The adaptive ensemble NMPC of one library on one track: per sample the Governor's feedback
    on the measurement, the solve with the blend it estimates, and the preparation of the next
    feedback (:meth:`step` does all three; :meth:`feedback`, :meth:`solve`, :meth:`prepare` split
    them, as a real-time loop does). ``governor``: ``consistent`` (the default) or ``paper``.
    """

    def __init__(
        self,
        library: Library,
        track: Track,
        car: str = "orca",
        solver: str = "rti",
        qp: str = "riccati",
        v_ref: float = 1.0,
        governor: str = "consistent",
        rho: float | None = None,
        support: int | None = None,
        threshold: float | None = None,
        regime_prior: float | None = None,
    ):
        self._regimes = library.regimes
        self._mpc = _glassbox.AdaptiveMpc(
            library._lib,
            track._track,
            car,
            solver,
            qp,
            float(v_ref),
            governor,
            rho,
            support,
            threshold,
            regime_prior,
        )

    def step(self, x: Any) -> Step:
        """One sample with the measurement ``x`` (6)."""
        t, governor = self._mpc._step(x)
        return _step(t, governor)

    def feedback(self, x: Any) -> str:
        """The Governor's update on the transition that ended at ``x``; returns its status."""
        return self._mpc.feedback(x)

    def solve(self, x: Any) -> Step:
        """The solve from ``x`` with the Governor's current weights."""
        return _step(self._mpc._solve(x))

    def prepare(self, x: Any, u: Any) -> None:
        """Prepares the next feedback: the transition that starts at ``x`` under ``u``."""
        self._mpc.prepare(x, u)

    @property
    def weights(self) -> np.ndarray:
        """The blend weights in force, one per specialist (exact zeros for those left out)."""
        return np.asarray(self._mpc.weights)

    @property
    def implied_regime(self) -> dict[str, float]:
        """The regime the last solve's blend implies: ``sum_i w_i theta_i`` for ``mu``, ``mass``,
        ``drag``, and the effective grip ``sum_i w_i mu_i / mass_i``."""
        (mu, mass, drag), grip = self._mpc.implied_regime
        return {"mu": mu, "mass": mass, "drag": drag, "grip": grip}


class Plant:
    """The plant: the single-track model at a regime ``(mu, mass, drag)``, integrated over each
    sample by RKF45 (the plant ``simulate`` drives)."""

    def __init__(self, car: str = "orca", regime: tuple[float, float, float] = (1.0, 1.0, 1.0), ts: float = 0.02):
        self._plant = _glassbox.Plant(car, tuple(float(v) for v in regime), float(ts))

    def step(self, x: Any, u: Any) -> np.ndarray:
        """The state one sample after ``x`` under the input ``u``, held over the sample."""
        return np.asarray(self._plant._step(x, u))


_TEXT_COLUMNS = {"status", "governor"}
_BOOL_COLUMNS = {"fallback", "shifted", "in_box"}


def _columns(text: str) -> dict[str, np.ndarray]:
    rows = list(csv.reader(io.StringIO(text)))
    header, body = rows[0], rows[1:]
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        col = [r[i] for r in body]
        if name in _TEXT_COLUMNS:
            out[name] = np.asarray(col, dtype=object)
        elif name in _BOOL_COLUMNS:
            out[name] = np.asarray([c == "true" for c in col], dtype=bool)
        else:
            out[name] = np.asarray([float(c) for c in col], dtype=np.float64)
    return out


def simulate(*, timings: bool = True, **options: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """One closed-loop experiment, as ``glassbox simulate`` runs it.

    The options are the CLI's flags with underscores (``car``, ``track``, ``controller``, ``tier``,
    ``library``, ``scenario``, ``shift_at``, ``duration``, ``v_ref``, ``seed``, ``noise_sigma``,
    ``solver``, ``qp``, ``governor``, ``rho``, ``support``, ``threshold``, ``latency``,
    ``deadline_ms``, ``estimator``, ``objective``, ``race``, ...), with the same defaults (with
    ``objective="race"`` the solver defaults to ``"rti"``, the only one that races; ``race`` takes
    the racing settings as a dict, e.g. ``{"margin": 0.05}``, docs/racing.md); an unknown name is a
    ``ValueError``. ``tier`` takes ``"1"``, ``"2"``, ``"3a"``, ``"3b"``. Returns the summary (the
    CLI's ``summary.json`` as a dict) and the samples (``samples.csv``'s columns as arrays,
    pandas-friendly: ``pandas.DataFrame(samples)``). ``timings=False`` leaves out the wall-clock
    fields, as ``--no-timings``.
    """
    opts = dict(options)
    if opts.get("objective") == "race" and "solver" not in opts:
        opts["solver"] = "rti"
    if "tier" in opts:
        opts["tier"] = str(opts["tier"])
    if "library" in opts and opts["library"] is not None:
        opts["library"] = str(opts["library"])
    if "track" in opts:
        opts["track"] = str(opts["track"])
    if "noise_target" in opts:
        opts["noise_target"] = {"both": "governor_and_controller"}.get(opts["noise_target"], opts["noise_target"])
    summary, samples = _glassbox._simulate(json.dumps(opts), timings)
    return json.loads(summary), _columns(samples)


def _names(v: Any) -> list[str]:
    """``"1,3b"``, ``["1", "3b"]`` or ``[1, "3b"]`` as ``["1", "3b"]``."""
    if isinstance(v, str):
        return [t.strip() for t in v.split(",")]
    return [str(t) for t in v]


def study(
    *,
    out: str | os.PathLike[str] = "out/study",
    jobs: int | None = None,
    shard: tuple[int, int] | None = None,
    progress: Any = None,
    **options: Any,
) -> dict[str, Any] | None:
    """The Phase II study, as ``glassbox study`` runs it, into the folder ``out``.

    The options are the CLI's flags with underscores and the same defaults (``car``, ``track``,
    ``tiers``, ``scenarios``, ``seeds``, ``solver``, ``qp``, ``measurement_noise``,
    ``governor``, ``estimator``, ``shift_jitter``, ``library_hybrid``, ``library_adam``,
    ``shift_at``, ``duration``, ``objective``, ``race``: the racing settings by name, as for
    :func:`simulate`); ``tiers`` and ``scenarios`` take a list or a comma-separated
    string. The folder is resumable exactly as the CLI's (runs already there are skipped; the
    CLI's ``glassbox study report DIR`` renders its table.md and report.html). ``jobs``: parallel
    runs (default: the cores; the results do not depend on it). ``shard``: ``(i, n)`` runs every
    n-th run from the i-th only (then nothing is analysed: returns ``None``). ``progress``:
    called as ``progress(done, total)`` after each run. Returns ``table.json`` as a dict: its
    ``rows`` (one per scenario x tier x metric: ``post_frozen``, ``post_adaptive``,
    ``mitigation_pct``, ...) are ``pandas.DataFrame(table["rows"])``-ready. The GIL is released
    while the runs go.
    """
    opts = dict(options)
    for key in ("tiers", "scenarios"):
        if key in opts:
            opts[key] = _names(opts[key])
    for key in ("track", "library_hybrid", "library_adam"):
        if opts.get(key) is not None:
            opts[key] = str(opts[key])
    if jobs is None:
        jobs = os.cpu_count() or 1
    if shard is not None:
        shard = (int(shard[0]), int(shard[1]))
    table = _glassbox._study(json.dumps(opts), os.fspath(out), int(jobs), shard, progress)
    return None if table is None else json.loads(table)
