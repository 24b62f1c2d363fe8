"""The Python package against the Rust CLI: the same numbers, bit for bit, and clear errors.

The CLI binary is `GLASSBOX_BIN`, else the repository's `target/release/glassbox` or
`target/debug/glassbox` (CI builds it before running these tests).
"""

import csv
import json
import os
import pathlib
import subprocess
import tempfile

import glassbox
import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[3]
LIBRARY = REPO / "models" / "orca" / "hybrid"


def cli() -> pathlib.Path:
    if "GLASSBOX_BIN" in os.environ:
        return pathlib.Path(os.environ["GLASSBOX_BIN"])
    for profile in ("release", "debug"):
        p = REPO / "target" / profile / "glassbox"
        if p.exists():
            return p
    pytest.fail("no glassbox CLI binary: build it (cargo build --release) or set GLASSBOX_BIN")


def run_cli(*args: str) -> str:
    out = subprocess.run([str(cli()), *args], cwd=REPO, capture_output=True, text=True, check=True)
    return out.stdout


def test_simulate_equals_the_cli_number_for_number():
    opts = dict(duration=3.0, shift_at=1.5, controller="adaptive", tier="3b", solver="rti", scenario="wet")
    summary, samples = glassbox.simulate(timings=False, library=LIBRARY, **opts)
    with tempfile.TemporaryDirectory() as out:
        text = run_cli(
            "simulate",
            "--duration",
            "3",
            "--shift-at",
            "1.5",
            "--controller",
            "adaptive",
            "--tier",
            "3b",
            "--solver",
            "rti",
            "--scenario",
            "wet",
            "--library",
            str(LIBRARY),
            "--no-timings",
            "--json",
            "--out",
            out,
        )
        want = json.loads(text)
        csv_text = (pathlib.Path(out) / "samples.csv").read_text()
    assert summary == want
    cols = glassbox._columns(csv_text)
    assert list(cols) == list(samples)
    for name, col in cols.items():
        got = samples[name]
        if col.dtype == np.float64:
            # NaN where the CLI wrote NaN, every other value bit for bit
            assert np.array_equal(got.view(np.uint64), col.view(np.uint64)), name
        else:
            assert np.array_equal(got, col), name
    assert summary["verdict"] == "completed"
    assert samples["x"].shape == (150,)


def test_race_from_python():
    # the racing objective: rti by default, the racing metrics in the summary, settings by name
    summary, samples = glassbox.simulate(
        timings=False, objective="race", controller="oracle", scenario="nominal", duration=9.0
    )
    assert summary["race"]["laps_pre_shift_s"] == summary["lap_times_s"]
    assert len(summary["lap_times_s"]) == 1 and summary["lap_times_s"][0] < 8.0
    assert summary["off_track_steps"] == 0 and np.max(samples["vx"]) > 2.5
    # RTI: one QP per sample; the converged racer iterates until the applied input settles
    assert summary["iterations"]["median"] == 1
    sqp, _ = glassbox.simulate(timings=False, objective="race", controller="oracle", solver="sqp", duration=3.0)
    assert sqp["iterations"]["median"] >= 2 and sqp["off_track_steps"] == 0
    with pytest.raises(ValueError, match="race.margin"):
        glassbox.simulate(objective="race", controller="oracle", race={"margin": 0.5}, duration=5.0)
    with pytest.raises(ValueError, match="race.sqp_max_iterations"):
        glassbox.simulate(
            objective="race", controller="oracle", solver="sqp", race={"sqp_max_iterations": 0}, duration=5.0
        )


def test_race_config_and_race_margin_as_the_cli_takes_them(tmp_path):
    # the CLI's --race-config FILE and --race-margin M under their own names
    config = tmp_path / "race.json"
    config.write_text('{"margin": 0.5}')
    with pytest.raises(ValueError, match="race.margin"):
        glassbox.simulate(objective="race", controller="oracle", race_config=config, duration=5.0)
    with pytest.raises(ValueError, match="race.margin"):
        glassbox.simulate(objective="race", controller="oracle", race_margin=0.5, duration=5.0)
    with pytest.raises(ValueError, match="give the racing settings once"):
        glassbox.simulate(objective="race", race_config={"margin": 0.05}, race={"margin": 0.05})
    with pytest.raises(FileNotFoundError, match="nonexistent"):
        glassbox.simulate(objective="race", race_config=tmp_path / "nonexistent.json")
    config.write_text("[1, 2]")
    with pytest.raises(ValueError, match="a JSON object"):
        glassbox.simulate(objective="race", race_config=config)
    # a valid file is the same run as the settings by name
    config.write_text('{"margin": 0.06}')
    a, _ = glassbox.simulate(timings=False, objective="race", controller="oracle", race_config=config, duration=2.0)
    b, _ = glassbox.simulate(timings=False, objective="race", controller="oracle", race={"margin": 0.06}, duration=2.0)
    c, _ = glassbox.simulate(timings=False, objective="race", controller="oracle", race_margin=0.06, duration=2.0)
    assert a == b == c


def test_racing_study_from_python(tmp_path):
    opts = dict(tiers="1", scenarios="nominal", seeds=1, duration=9.0, objective="race", jobs=2)
    table = glassbox.study(out=tmp_path / "race", race={"margin": 0.06}, **opts)
    race = table["race"]
    assert [r["controller"] for r in race] == ["physics", "oracle", "adaptive", "frozen"]
    assert all(r["lap_pre_s"] < 8.0 and r["off_track_steps"] == 0 for r in race)
    # the racing settings are the study's, recorded; bad ones name their field
    assert table["settings"]["race"]["margin"] == 0.06
    with pytest.raises(ValueError, match="race.margin"):
        glassbox.study(out=tmp_path / "bad", race={"margin": 0.5}, **opts)


def test_library_evaluate_equals_the_audit_bit_for_bit():
    lib = glassbox.Library.load(LIBRARY)
    assert len(lib) == 8
    assert lib.regimes[0] == {"mu": 1.0, "mass": 1.0, "drag": 1.0}
    rng = np.random.default_rng(3)
    z = np.column_stack(
        [
            rng.uniform(0.6, 2.0, 5),
            rng.uniform(-0.2, 0.2, 5),
            rng.uniform(-3, 3, 5),
            rng.uniform(-0.1, 1.0, 5),
            rng.uniform(-0.3, 0.3, 5),
        ]
    )
    values, jac = lib.evaluate(z)
    assert values.shape == (5, 8, 3) and jac.shape == (5, 8, 3, 5)
    for k in range(len(z)):
        point = ",".join(repr(float(v)) for v in z[k])
        audit = json.loads(run_cli("audit", "--library", str(LIBRARY), "--z", point, "--json"))
        want_v = np.asarray(audit["specialist_values"])
        assert np.array_equal(values[k].view(np.uint64), want_v.view(np.uint64))
        # the audit's contributions are w_i dPsi_i/dz at the uniform weights 1/8 (exact scaling)
        want_c = np.asarray(audit["contributions"])
        assert np.array_equal((0.125 * jac[k]).view(np.uint64), want_c.view(np.uint64))


def test_the_jacobian_matches_finite_differences():
    lib = glassbox.Library.load(LIBRARY)
    z = np.array([1.2, 0.05, 0.4, 0.3, 0.08])
    _, jac = lib.evaluate(z)
    h = 1e-6
    for c in range(5):
        dz = np.zeros(5)
        dz[c] = h
        (vp, _), (vm, _) = lib.evaluate(z + dz), lib.evaluate(z - dz)
        fd = (vp - vm) / (2 * h)
        scale = np.maximum(1.0, np.abs(jac[:, :, c]))
        assert np.all(np.abs(fd - jac[:, :, c]) <= 1e-5 * scale), c


def test_nmpc_drives_along_the_track_on_its_own_model():
    track = glassbox.Track.builtin()
    lib = glassbox.Library.load(LIBRARY)
    nmpc = glassbox.Nmpc(model="ensemble", library=lib, solver="rti")
    p0 = track.points[0]
    p1 = track.points[1]
    psi = float(np.arctan2(p1[1] - p0[1], p1[0] - p0[0]))
    x = np.array([p0[0], p0[1], psi, 1.0, 0.0, 0.0])
    u_prev = np.zeros(2)
    w = np.zeros(8)
    w[0] = 1.0
    s0 = track.project(x[0], x[1])
    for _ in range(250):
        s = track.project(x[0], x[1])
        res = nmpc.solve(x, u_prev, track.reference(s, 1.0), w)
        assert res.usable, res.status
        assert res.x_plan.shape == (16, 6) and res.u_plan.shape == (15, 2)
        assert -0.1 <= res.u[0] <= 1.0 and abs(res.u[1]) <= 0.35
        x, u_prev = res.x_plan[1].copy(), res.u
    travelled = (track.project(x[0], x[1]) - s0) % track.length
    assert 4.0 <= travelled <= 6.0  # 5 s at 1 m/s


def test_racing_line_as_the_cli_computes_it():
    track = glassbox.Track.builtin()
    line = track.racing_line(points=360, knots=60)
    info = line["info"]
    assert line["x"].shape == (360,) and set(line) >= {"s", "x", "y", "v", "t", "kappa", "offset", "info"}
    assert info["lap_time_s"] < info["min_curvature_lap_time_s"] < info["centre_lap_time_s"]
    # inside the track less the margin, time increasing along the line
    assert np.all(np.abs(line["offset"]) <= 0.5 * track.width - 0.05 + 1e-6)
    assert np.all(np.diff(line["t"]) > 0)
    # the lap time is the trapezoidal sum of the points' speeds
    seg = np.hypot(np.diff(np.append(line["x"], line["x"][0])), np.diff(np.append(line["y"], line["y"][0])))
    v = line["v"]
    lap = float(np.sum(2 * seg / (v + np.roll(v, -1))))
    assert abs(lap - info["lap_time_s"]) < 1e-9 * lap
    # the wet line is slower everywhere it corners
    wet = track.racing_line(regime="mu=0.5", points=360, knots=60)
    assert wet["info"]["lap_time_s"] > info["lap_time_s"]
    with pytest.raises(ValueError, match="line.margin"):
        track.racing_line(margin=0.5, points=360, knots=60)
    with pytest.raises(ValueError, match="tyre_braking"):
        track.racing_line(tyre_braking=2.0)
    with pytest.raises(ValueError, match="unknown field"):
        track.racing_line(speed=3.0)


def test_a_race_against_a_line_the_cli_planned(tmp_path):
    """``simulate(line=DIR)`` as ``glassbox simulate --line DIR``: the same comparison in the
    summary, and a line of another track refused by its file."""
    line = tmp_path / "line"
    subprocess.run([cli(), "track", "line", "--points", "360", "--knots", "60", "--out", line], check=True)
    options = {"objective": "race", "controller": "oracle", "duration": 9.0, "timings": False}
    summary, _ = glassbox.simulate(line=line, **options)
    out = tmp_path / "run"
    args = ["simulate", "--objective", "race", "--controller", "oracle", "--duration", "9"]
    subprocess.run([cli(), *args, "--line", line, "--out", out, "--no-timings", "--quiet"], check=True)
    cli_summary = json.loads((out / "summary.json").read_text())
    assert summary["race"]["line"] == cli_summary["race"]["line"]
    assert len(summary["race"]["line"]["sectors"]) == 8
    with pytest.raises(ValueError, match="does not match the track"):
        glassbox.simulate(line=line, track=str(REPO / "data" / "ethz"), **options)


def test_bad_input_raises_clear_exceptions():
    lib = glassbox.Library.load(LIBRARY)
    nmpc = glassbox.Nmpc(model="ensemble", library=lib, solver="rti")
    track = glassbox.Track.builtin()
    x0 = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    ref = track.reference(0.0, 1.0)
    with pytest.raises(ValueError, match="x0: expected shape"):
        nmpc.solve(x0[:3], [0, 0], ref)
    with pytest.raises(ValueError, match=r"x0\[3\] = NaN"):
        nmpc.solve(np.array([0, 0, 0, np.nan, 0, 0]), [0, 0], ref)
    with pytest.raises(ValueError, match="reference: expected shape"):
        nmpc.solve(x0, [0, 0], ref[:5])
    with pytest.raises(ValueError, match="weights: expected a point of the simplex"):
        nmpc.solve(x0, [0, 0], ref, np.ones(8))
    with pytest.raises(ValueError, match="x0: expected a float64 array"):
        nmpc.solve(np.array(["a"] * 6), [0, 0], ref)
    with pytest.raises(ValueError, match="Z: expected shape"):
        lib.evaluate(np.zeros((3, 4)))
    with pytest.raises(FileNotFoundError, match="library folder not found"):
        glassbox.Library.load("/no/such/library")
    with pytest.raises(FileNotFoundError):
        glassbox.Track.load("/no/such/track.csv")
    with pytest.raises(ValueError, match="unknown field `velocity`"):
        glassbox.simulate(velocity=3.0)
    with pytest.raises(ValueError, match="speed.*auto.*fixed.*grip"):
        glassbox.simulate(speed="fast")
    with pytest.raises(ValueError, match="model"):
        glassbox.Nmpc(model="neural")
    with pytest.raises(ValueError, match="library"):
        glassbox.Nmpc(model="ensemble")
    with pytest.raises(ValueError, match="tier"):
        glassbox.Library.load(LIBRARY, tier="9")
    with pytest.raises(ValueError, match="duration"):
        glassbox.simulate(duration=-1.0)


def test_solve_reads_lists_ints_and_strided_views_as_the_same_float64_arrays():
    track = glassbox.Track.builtin()
    ref = track.reference(0.0, 1.0)
    p0 = track.points[0]
    x0 = np.array([round(p0[0]), round(p0[1]), 0.0, 1.0, 0.0, 0.0])
    wide = np.zeros((ref.shape[0], 4))
    wide[:, ::2] = ref  # a strided (non-contiguous) view of the same numbers
    results = []
    for x, u, r in [
        (x0, np.zeros(2), ref),
        (x0.tolist(), [0, 0], ref.tolist()),
        (x0.astype(np.int64), np.zeros(2, dtype=np.int32), wide[:, ::2]),
    ]:
        nmpc = glassbox.Nmpc(model="physics", solver="rti")
        results.append(nmpc.solve(x, u, r))
    for res in results[1:]:
        assert np.array_equal(res.x_plan, results[0].x_plan) and np.array_equal(res.u, results[0].u)
    assert results[0].x_plan.flags.writeable and not np.shares_memory(results[0].u, results[0].u_plan)
    with pytest.raises(ValueError, match="u_prev: expected a float64 array.*bool"):
        glassbox.Nmpc(model="physics", solver="rti").solve(x0, np.zeros(2, dtype=bool), ref)


def test_the_qp_backends_give_the_same_plan():
    track = glassbox.Track.builtin()
    ref = track.reference(0.0, 1.0)
    p0 = track.points[0]
    x0 = np.array([p0[0], p0[1], 0.0, 1.0, 0.0, 0.0])
    plans = {}
    for qp in ["riccati", "condensed", "active-set", "clarabel"]:
        plans[qp] = glassbox.Nmpc(model="physics", solver="sqp", qp=qp).solve(x0, np.zeros(2), ref)
    for qp in ["condensed", "active-set", "clarabel"]:
        np.testing.assert_allclose(plans[qp].u_plan, plans["riccati"].u_plan, atol=1e-6)
    with pytest.raises(ValueError, match="active-set"):
        glassbox.Nmpc(model="physics", qp="dense")


def python_loop(controller: glassbox.Controller, samples: int) -> np.ndarray:
    """The closed loop of ``glassbox simulate``, written out in Python: the true state at every
    sample."""
    plant = glassbox.Plant(controller)
    xs = []
    while len(xs) < samples:
        m = plant.measure()
        if m.fail_solve:
            controller.inject_solver_failure()
        controller.tell_regime(*plant.told())
        r = controller.step(plant.time, m.controller, m.governor)
        if r.solved:
            plant.actuate(r.u, r.latency_s)
        controller.prepare()
        xs.append(plant.advance())
    return np.asarray(xs)


@pytest.mark.parametrize(
    "options",
    [
        {"tier": "1", "scenario": "wet", "solver": "rti"},
        {"tier": "2", "scenario": "wet", "solver": "rti"},  # the default estimator: the joint filter
        {
            "tier": "1",
            "scenario": "fleet",
            "solver": "rti",
            "latency": "30",
            "delay_compensation": True,
            "deadline_ms": 100000.0,
        },
        {"tier": "1", "scenario": "wet", "solver": "rti", "controller": "oracle", "faults": "nan=2@1.0,fail=0.05"},
    ],
    ids=["tier1-wet", "tier2-wet-joint", "latency-30ms", "oracle-faults"],
)
def test_the_controller_in_a_python_loop_is_simulate_bit_for_bit(options):
    summary, smp = glassbox.simulate(library=LIBRARY, timings=False, **options)
    controller = glassbox.Controller(library=LIBRARY, **options)
    xs = python_loop(controller, len(smp["t"]))
    want = np.stack([smp[c] for c in glassbox.STATE], axis=1)
    assert xs.shape == want.shape
    assert np.max(np.abs(xs - want)) == 0.0


def test_a_run_json_rebuilds_the_same_controller(tmp_path):
    out = tmp_path / "run"
    run_cli(
        "simulate",
        "--tier",
        "1",
        "--solver",
        "rti",
        "--duration",
        "6",
        "--shift-at",
        "3",
        "--no-timings",
        "--library",
        str(LIBRARY),
        "--out",
        str(out),
        "--quiet",
    )
    controller = glassbox.Controller(out)
    xs = python_loop(controller, 300)
    with open(out / "samples.csv") as f:
        rows = list(csv.DictReader(f))
    want = np.array([[float(r[c]) for c in glassbox.STATE] for r in rows])
    assert np.max(np.abs(xs - want)) == 0.0
    with pytest.raises(ValueError, match="options with a run.json"):
        glassbox.Controller(out, tier="2")


def test_the_controller_refuses_bad_input_and_keeps_the_fallback():
    with pytest.raises(ValueError, match="unknown field `horizon_typo`"):
        glassbox.Controller(horizon_typo=3)
    with pytest.raises(ValueError, match="settings.v_ref"):
        glassbox.Controller(v_ref="fast")
    with pytest.raises(FileNotFoundError):
        glassbox.Controller(library="/nonexistent/library")
    with pytest.raises(FileNotFoundError):
        glassbox.Controller("/nonexistent/run")
    c = glassbox.Controller(tier="1", solver="rti", library=LIBRARY)
    y = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    good = c.step(0.0, y)
    c.prepare()
    assert good.status == "solved" and not good.fallback
    bad = c.step(0.02, np.array([0.0, 0.0, 0.0, np.nan, 0.0, 0.0]))
    assert bad.fallback and bad.status == "invalid_input" and np.all(np.isfinite(bad.u))
    with pytest.raises(ValueError, match="y"):
        c.step(0.04, np.zeros(5))
    with pytest.raises(ValueError, match="t = NaN"):
        c.step(float("nan"), y)


def test_library_audit_equals_the_cli():
    lib = glassbox.Library.load(LIBRARY)
    z = [1.1, 0.05, 0.3, 0.3, 0.05]
    w = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0])
    got = lib.audit(z, w)
    want = json.loads(
        run_cli(
            "audit",
            "--library",
            str(LIBRARY),
            "--z",
            ",".join(map(str, z)),
            "--weights",
            ",".join(map(str, w)),
            "--json",
        )
    )
    for key in ("value", "jacobian", "contributions", "specialist_values", "max_rel_sum_error"):
        assert got[key] == want[key], key
    assert got["max_rel_sum_error"] < 1e-12
    with pytest.raises(ValueError, match="simplex"):
        lib.audit(z, np.ones(8))


def test_study_equals_the_cli_and_resumes(tmp_path):
    opts = ["--tiers", "1,3b", "--scenarios", "wet", "--seeds", "1", "--duration", "2", "--shift-at", "1.5"]
    run_cli("study", "--out", str(tmp_path / "cli"), "--library-hybrid", str(LIBRARY), *opts)
    seen = []
    # the same options as the CLI's, the lists given both ways
    opts = dict(tiers="1,3b", seeds=1, duration=2.0, shift_at=1.5, library_hybrid=LIBRARY)
    progress = lambda done, total: seen.append((done, total))  # noqa: E731
    table = glassbox.study(out=tmp_path / "py", scenarios=["wet"], jobs=2, progress=progress, **opts)
    want = json.loads((tmp_path / "cli" / "table.json").read_text())
    assert table == want
    assert (tmp_path / "py" / "table.json").read_text() == (tmp_path / "cli" / "table.json").read_text()
    # 2 references + 2 tiers x (adaptive, frozen)
    assert sorted(seen) == [(k, 6) for k in range(1, 7)]
    rows = [r for r in table["rows"] if r["metric"] == "position"]
    assert {r["tier"] for r in rows} == {"1", "3b"}
    # a rerun into the same folder skips every run and gives the same table
    seen.clear()
    again = glassbox.study(out=tmp_path / "py", scenarios="wet", progress=progress, **opts)
    assert again == table and seen == []
    # another configuration into that folder is refused, naming the difference
    with pytest.raises(ValueError, match="another configuration.*seeds"):
        glassbox.study(out=tmp_path / "py", scenarios="wet", **{**opts, "seeds": 2})
    with pytest.raises(ValueError, match="unknown field `velocity`"):
        glassbox.study(out=tmp_path / "bad", velocity=2.0)
    with pytest.raises(ValueError, match="speed.*auto.*fixed.*grip"):
        glassbox.study(out=tmp_path / "bad", speed="fast")
    with pytest.raises(ValueError, match="tiers"):
        glassbox.study(out=tmp_path / "bad", tiers="5")
    with pytest.raises(ValueError, match="study.shard"):
        glassbox.study(out=tmp_path / "bad", tiers="1", scenarios="wet", seeds=1, shard=(3, 2))


def test_a_one_stage_horizon_runs_instead_of_panicking():
    # it panicked with an index out of bounds (a PanicException, which `except Exception` misses)
    for objective in ("track", "race"):
        summary, smp = glassbox.simulate(
            horizon=1, duration=2.0, shift_at=1.5, solver="rti", objective=objective, library=LIBRARY, timings=False
        )
        assert summary["steps"] == 100 and len(smp["t"]) == 100


def test_substeps_change_the_prediction_and_are_checked():
    """``substeps`` as the CLI's ``--substeps``: the racer's plan changes with the finer prediction,
    and a count outside 1..=16 is refused by name."""
    options = {"controller": "oracle", "objective": "race", "duration": 3.0, "shift_at": 2.0, "timings": False}
    runs = [glassbox.simulate(substeps=m, **options)[1] for m in (1, 4)]
    assert not np.array_equal(runs[0]["delta"], runs[1]["delta"])
    with pytest.raises(ValueError, match="ocp.substeps = 0"):
        glassbox.simulate(substeps=0, duration=2.0)


def test_a_study_into_an_empty_folder_name_is_refused():
    with pytest.raises(ValueError, match="out = ''"):
        glassbox.study(out="", tiers="1", scenarios="wet", seeds=1)


def test_beyond_the_library_from_python(tmp_path):
    """A condition beyond the hull, as a scenario: the Python loop's reports flag it and slow
    down as simulate's samples do; library_extend grows the library from the run, and refuses a
    run that never flagged."""
    options = {"tier": "3b", "scenario": "mu=0.35", "shift_at": 1.5, "duration": 10.0, "solver": "rti"}
    summary, smp = glassbox.simulate(library=LIBRARY, timings=False, **options)
    assert summary["unexplained_from_s"] >= 1.5
    controller = glassbox.Controller(library=LIBRARY, **options)
    plant = glassbox.Plant(controller)
    flags, speeds = [], []
    for _ in range(len(smp["t"])):
        m = plant.measure()
        controller.tell_regime(*plant.told())
        r = controller.step(plant.time, m.controller, m.governor)
        plant.actuate(r.u, r.latency_s)
        controller.prepare()
        plant.advance()
        flags.append(r.unexplained)
        speeds.append(r.v_ref)
    assert any(flags)
    assert flags == list(smp["unexplained"])
    assert np.array_equal(np.asarray(speeds), smp["v_ref"])
    out = tmp_path / "run"
    run_cli(
        "simulate",
        "--library",
        str(LIBRARY),
        "--tier",
        "3b",
        "--scenario",
        "mu=0.35",
        "--shift-at",
        "1.5",
        "--duration",
        "10",
        "--solver",
        "rti",
        "--no-timings",
        "--out",
        str(out),
    )
    report = glassbox.library_extend(out, tmp_path / "lib", quick=True)
    assert abs(report["report"]["regime"]["mu"] - 0.35) < 0.05
    assert (tmp_path / "lib" / "library.json").is_file()
    nominal = tmp_path / "nominal"
    run_cli(
        "simulate",
        "--tier",
        "1",
        "--scenario",
        "nominal",
        "--duration",
        "3",
        "--shift-at",
        "1.5",
        "--out",
        str(nominal),
    )
    with pytest.raises(ValueError, match="nothing to learn"):
        glassbox.library_extend(nominal, tmp_path / "lib2", quick=True)
    assert not (tmp_path / "lib2").exists()
