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
import pathlib
import warnings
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
    "Controller",
    "Report",
    "Plant",
    "Measurement",
    "simulate",
    "study",
    "library_extend",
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

    def racing_line(self, car: str = "orca", regime: str = "mu=1", **settings: Any) -> dict[str, Any]:
        """The offline racing line of ``car`` at ``regime`` (``"mu=0.5,mass=1.2"``), as
        ``glassbox track line`` computes it (docs/racing.md, "The racing line").

        ``settings`` are ``RacingLineSettings`` fields over the car's defaults (``points``,
        ``knots``, ``margin``, ``smoothing``, ``friction_use``, ``tyre_braking``, ``envelope``
        (``"car"`` or ``"friction-circle"``), ...). Returns a dict of arrays ``s, x, y, psi,
        kappa, v, t, offset`` (one entry per point) and ``info`` (the lap time, the centre
        line's and the minimum-curvature path's, the speeds, ...)."""
        flat, info = self._track._racing_line(str(car), str(regime), json.dumps(settings))
        a = np.asarray(flat, dtype=np.float64).reshape(-1, 8)
        names = ("s", "x", "y", "psi", "kappa", "v", "t", "offset")
        out: dict[str, Any] = {k: a[:, i].copy() for i, k in enumerate(names)}
        out["info"] = json.loads(info)
        return out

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
    ``sqp`` (converged) or ``rti`` (one QP per call); ``qp``: ``riccati``, ``condensed``, ``active-set`` or ``clarabel``.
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
class Report:
    """What one sample of the :class:`Controller` did."""

    #: The command ``(D, delta)``.
    u: np.ndarray
    #: How the solve ended (``solved``, ``max_iterations``, ``deadline``, ``qp_failure``, ...).
    status: str
    #: The command came from the last good plan (a non-finite measurement or a failed solve).
    fallback: bool
    #: A solve started at this sample (``False``: busy with an earlier one under a latency).
    solved: bool
    #: When the command reaches the wheels after the measurement, s (NaN when busy).
    latency_s: float
    #: What the Governor did (``updated``, ``surprised``, ``frozen``, ``rejected``, ``idle``).
    governor: str
    #: The regime the controller's model stands for: ``{"mu", "mass", "drag", "grip"}``.
    belief: dict
    #: Specialists with a non-zero weight (0 without an ensemble).
    active: int
    iterations: int
    qp_iterations: int
    #: The solve's wall time, s.
    solve_s: float
    #: Cross-track error, m (positive to the left), and the arc length of the car's projection.
    cross_track: float
    s: float
    #: The window test's statistic (NaN without a Governor, or on a short window) and its flag:
    #: the library does not explain the car (docs/beyond-the-library.md).
    novelty: float
    unexplained: bool
    #: Where the data point when it does not: ``{"mu", "mass", "drag", "grip"}`` (NaN otherwise).
    beyond: dict
    #: The reference speed the solve tracked, m/s (lower than asked where the believed grip
    #: cannot carry it, ``speed="grip"``).
    v_ref: float


def _settings(settings: Any, options: dict[str, Any]) -> str:
    """Settings as the JSON text the Rust side reads: a run folder or ``run.json`` path (its text),
    a JSON string, or a dict of ``simulate``'s options, with ``options`` on top."""
    if isinstance(settings, (str, os.PathLike)) and not str(settings).lstrip().startswith("{"):
        path = pathlib.Path(settings)
        if path.is_dir():
            path = path / "run.json"
        if not path.is_file():
            raise FileNotFoundError(f"settings: {path}: no such run.json")
        if options:
            raise ValueError("options with a run.json: the recorded run is rebuilt as it was")
        return path.read_text()
    base = json.loads(settings) if isinstance(settings, str) else dict(settings or {})
    return json.dumps(_spec_options({**base, **options}))


class Controller:
    """The controller ``glassbox simulate`` drives, for a car's own loop: the estimator, the
    Governor and its inputs, delay compensation, the NMPC with its deadline and fallback, for
    every control law (``controller="adaptive"``, ``"frozen"``, ``"physics"``, ``"oracle"``).

    ``settings``: a dict of ``simulate``'s options (or a JSON string), or a run folder /
    ``run.json`` that ``simulate`` wrote (``run`` names its run; the recorded initial weights
    make the same controller again); keyword options add to a dict. Per sample::

        report = controller.step(t, y)   # the critical path; send report.u to the car
        controller.prepare()             # while the car moves
    """

    def __init__(self, settings: Any = None, *, run: str | None = None, **options: Any):
        self.settings_json = _settings(settings, options)
        self._run = run
        self._c = _glassbox.Controller(self.settings_json, run)

    def step(self, t: float, y: Any, y_governor: Any = None) -> Report:
        """One sample at time ``t`` with the measurement ``y`` (6: x, y, psi, vx, vy, omega); a
        non-finite measurement is a sensor fault: the report's ``fallback`` says the command is
        the last good plan's. ``y_governor``: the Governor's measurement, when it differs."""
        (u, status, fallback, solved, latency, governor), (belief, grip, active), rest, nov = self._c._step(
            float(t), y, y_governor
        )
        iterations, qp_iterations, solve_s, cross_track, s = rest
        novelty, unexplained, beyond, beyond_grip, v_ref = nov
        mu, mass, drag = belief
        return Report(
            np.asarray(u),
            status,
            fallback,
            solved,
            latency,
            governor,
            {"mu": mu, "mass": mass, "drag": drag, "grip": grip},
            active,
            iterations,
            qp_iterations,
            solve_s,
            cross_track,
            s,
            novelty,
            unexplained,
            {"mu": beyond[0], "mass": beyond[1], "drag": beyond[2], "grip": beyond_grip},
            v_ref,
        )

    def prepare(self) -> None:
        """The preparation after the command went out (estimator, Governor, solver)."""
        self._c.prepare()

    def tell_regime(self, last: Any, now: Any, next: Any) -> None:  # noqa: A002
        """Tells the oracle the plant's regime ``(mu, mass, drag)`` over the last sample, now and
        over the next (:meth:`Plant.told`); the other controllers ignore it."""
        self._c.tell_regime(tuple(map(float, last)), tuple(map(float, now)), tuple(map(float, next)))

    def inject_solver_failure(self) -> None:
        """Makes the next solve fail (an injected fault)."""
        self._c.inject_solver_failure()

    @property
    def weights(self) -> np.ndarray:
        """The blend weights of the last solve (empty without an ensemble)."""
        return np.asarray(self._c.weights)

    @property
    def excitation(self) -> tuple[int, float]:
        """The Governor's excitation after the last preparation: ``(rank, condition number)``."""
        return self._c.excitation

    @property
    def last_step_s(self) -> float:
        """The wall time of the last :meth:`step` inside Rust, s (the rest is the binding's)."""
        return self._c.last_step_s


class Measurement(NamedTuple):
    """What the plant's sensors read at a sample."""

    #: The controller's measurement (6).
    controller: np.ndarray
    #: The Governor's measurement (the same unless only the Governor's is noisy).
    governor: np.ndarray
    #: An injected solver failure is due (:meth:`Controller.inject_solver_failure`).
    fail_solve: bool


class Plant:
    """The simulator's plant of the experiment ``controller`` was built from: the regime schedule
    (the shift; racing: after the first lap), the sensors (noise, faults), the wheels (latency) and
    the integrator. With a :class:`Controller` it reproduces ``glassbox simulate`` in a Python loop::

        m = plant.measure()
        controller.tell_regime(*plant.told())          # the oracle is told the regime
        r = controller.step(plant.time, m.controller, m.governor)
        if r.solved:
            plant.actuate(r.u, r.latency_s)
        controller.prepare()
        x = plant.advance()                            # the true state at the sample's start
    """

    def __init__(self, controller: Controller):
        self._p = _glassbox.Plant(controller.settings_json, controller._c, controller._run)

    def measure(self) -> Measurement:
        """The sample's start: the sensors' reading."""
        c, g, fail = self._p.measure()
        return Measurement(np.asarray(c), np.asarray(g), fail)

    def told(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """The plant's regime ``(mu, mass, drag)`` over the last sample, now, and over the next."""
        last, now, nxt = self._p.told()
        return tuple(last), tuple(now), tuple(nxt)

    def actuate(self, u: Any, latency_s: float = 0.0) -> None:
        """The command ``u`` (2), sent now, reaches the wheels ``latency_s`` later."""
        self._p.actuate(u, float(latency_s))

    def advance(self) -> np.ndarray:
        """The sample's end: the plant moves; returns the true state at the sample's start."""
        return np.asarray(self._p.advance())

    @property
    def time(self) -> float:
        """The current sample's time, s."""
        return self._p.time

    @property
    def state(self) -> np.ndarray:
        """The true state."""
        return np.asarray(self._p.state)


_TEXT_COLUMNS = {"status", "governor"}
_BOOL_COLUMNS = {"fallback", "shifted", "in_box", "unexplained"}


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


def _race_options(opts: dict[str, Any]) -> dict[str, Any]:
    """The CLI's ``--race-config FILE`` and ``--race-margin M`` as ``race_config`` (a path to the
    JSON file, or the dict itself) and ``race_margin``, folded into ``race`` (the racing settings
    by name); given beside ``race`` they are a ValueError, as is a file that is not a JSON object."""
    config = opts.pop("race_config", None)
    margin = opts.pop("race_margin", None)
    if config is None and margin is None:
        return opts
    if opts.get("race") is not None:
        given = "race_config" if config is not None else "race_margin"
        raise ValueError(f"{given} and race: give the racing settings once (race takes them by name)")
    if config is None:
        race: dict[str, Any] = {}
    elif isinstance(config, dict):
        race = dict(config)
    elif isinstance(config, (str, os.PathLike)):
        path = os.fspath(config)
        try:
            with open(path, encoding="utf-8") as f:
                race = json.load(f)
        except FileNotFoundError as e:
            raise FileNotFoundError(f"race_config = {path!r}: no such file") from e
        except (OSError, ValueError) as e:
            raise ValueError(f"race_config = {path!r}: {e}") from e
        if not isinstance(race, dict):
            raise ValueError(f"race_config = {path!r}: expected a JSON object of racing settings")
    else:
        raise ValueError(f"race_config = {config!r}: expected a path to a JSON file or a dict of racing settings")
    if margin is not None:
        race["margin"] = margin
    opts["race"] = race
    return opts


def _spec_options(options: dict[str, Any]) -> dict[str, Any]:
    """``simulate``'s options as the experiment's fields (types the JSON side reads)."""
    opts = _race_options(dict(options))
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
    return opts


def simulate(*, timings: bool = True, **options: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """One closed-loop experiment, as ``glassbox simulate`` runs it.

    The options are the CLI's flags with underscores (``car``, ``track``, ``controller``, ``tier``,
    ``library``, ``scenario``, ``shift_at``, ``duration``, ``v_ref``, ``seed``, ``noise_sigma``,
    ``solver``, ``qp``, ``governor``, ``rho``, ``support``, ``threshold``, ``latency``,
    ``deadline_ms``, ``estimator``, ``objective``, ``race``, ...), with the same defaults (with
    ``objective="race"`` the solver defaults to ``"rti"``, the only one that races; ``race`` takes
    the racing settings as a dict, e.g. ``{"margin": 0.05}``, docs/racing.md; ``race_config``, a
    path to such a JSON file or the dict, and ``race_margin`` do as the CLI's flags); an unknown name is a
    ``ValueError``. ``tier`` takes ``"1"``, ``"2"``, ``"3a"``, ``"3b"``. Returns the summary (the
    CLI's ``summary.json`` as a dict) and the samples (``samples.csv``'s columns as arrays,
    pandas-friendly: ``pandas.DataFrame(samples)``). ``timings=False`` leaves out the wall-clock
    fields, as ``--no-timings``. ``line``, a folder ``glassbox track line`` wrote, compares a race
    with that racing line as ``--line`` does (``summary["race"]["line"]``); a line of another
    track, scale or car is a ``ValueError``.
    """
    line = options.pop("line", None)
    line = None if line is None else os.fspath(line)
    summary, samples = _glassbox._simulate(json.dumps(_spec_options(options)), timings, line)
    return json.loads(summary), _columns(samples)


def library_extend(
    from_: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    library: str | os.PathLike[str] | None = None,
    run: str | None = None,
    car: str | None = None,
    quick: bool = False,
    seed: int = 1,
) -> dict[str, Any]:
    """Grows a library by a specialist learned from a drive, as ``glassbox library extend``:
    ``from_`` is a run folder that :func:`simulate` wrote (its transitions where the library did
    not explain the car) or a log CSV of a car (``t,x,y,psi,vx,vy,omega,D,delta``, every
    transition); ``library``: the library to extend (default: the run's; needed for a log);
    ``out``: the new library's folder (must not exist, or be empty). Returns the report: the
    regime the data point to, the held-back RMSE of the library's blend, its affine blend and
    the new specialist, and ``warnings`` (e.g. a log whose sample time is not the Governor's
    20 ms), also issued as :class:`UserWarning`. Raises ValueError for bad input (a run that never flagged, too few
    transitions, a library that already explains the drive), FileNotFoundError for a missing
    file."""
    lib = None if library is None else os.fspath(library)
    text = _glassbox._library_extend(os.fspath(from_), os.fspath(out), lib, run, car, bool(quick), int(seed))
    done = json.loads(text)
    for w in done.get("warnings", []):
        warnings.warn(w, UserWarning, stacklevel=2)
    return done


def _names(v: Any) -> list[str]:
    """``"1,3b"``, ``["1", "3b"]`` or ``[1, "3b"]`` as ``["1", "3b"]``; a string with ``;``
    splits there (a condition such as ``mu=0.35,mass=1.3`` has commas of its own)."""
    if isinstance(v, str):
        return [t.strip() for t in v.split(";" if ";" in v else ",")]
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
    ``shift_at``, ``duration``, ``objective``, ``race``: the racing settings by name, or ``race_config``
    and ``race_margin``, as for :func:`simulate`); ``tiers`` and ``scenarios`` take a list or a comma-separated
    string (``;``-separated when a condition such as ``"mu=0.35,mass=1.3"`` is among them). The folder is resumable exactly as the CLI's (runs already there are skipped; the
    CLI's ``glassbox study report DIR`` renders its table.md and report.html). ``jobs``: parallel
    runs (default: the cores; the results do not depend on it). ``shard``: ``(i, n)`` runs every
    n-th run from the i-th only (then nothing is analysed: returns ``None``). ``progress``:
    called as ``progress(done, total)`` after each run. Returns ``table.json`` as a dict: its
    ``rows`` (one per scenario x tier x metric: ``post_frozen``, ``post_adaptive``,
    ``mitigation_pct``, ...) are ``pandas.DataFrame(table["rows"])``-ready. The GIL is released
    while the runs go.
    """
    if not str(os.fspath(out)).strip():
        raise ValueError("out = '': expected a folder for the study (it would write into the current folder)")
    opts = _race_options(dict(options))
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
