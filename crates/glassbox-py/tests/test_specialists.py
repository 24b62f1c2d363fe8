"""Specialists brought from numpy: saved into a library folder, evaluated by the Rust crate equal to
numpy's forward pass, a library of them driving the closed loop, and clear errors."""

import json
import pathlib

import glassbox
import numpy as np
import pytest
from glassbox.specialists import ACTIVATIONS, Network, forward, save

REPO = pathlib.Path(__file__).resolve().parents[3]
LIBRARY = REPO / "models" / "orca" / "hybrid"
REGIMES = [(1.0, 1.0, 1.0), (0.5, 1.0, 1.0)]


def random_net(rng, activation, sizes=(5, 32, 32, 3)):
    ws = [rng.normal(0, 1 / np.sqrt(a), (b, a)) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    bs = [rng.normal(0, 0.3, b) for b in sizes[1:]]
    return Network(
        ws,
        bs,
        [activation] * (len(sizes) - 2),
        input_mean=np.array([1.0, 0.0, 0.0, 0.3, 0.0]),
        input_std=np.array([0.5, 0.2, 2.0, 0.4, 0.2]),
        output_mean=np.array([0.1, -0.2, 0.3]),
        output_std=np.array([2.0, 3.0, 20.0]),
    )


@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_a_saved_mlp_evaluates_equal_to_numpy(tmp_path, activation):
    rng = np.random.default_rng(ACTIVATIONS.index(activation))
    nets = [random_net(rng, activation) for _ in REGIMES]
    save(tmp_path, nets, REGIMES)
    lib = glassbox.Library.load(tmp_path, tier="3b")
    assert [tuple(r.values()) for r in lib.regimes] == REGIMES
    z = np.array([1.0, 0.0, 0.0, 0.3, 0.0]) + np.array([0.5, 0.2, 2.0, 0.4, 0.2]) * rng.uniform(-3, 3, (200, 5))
    values, _ = lib.evaluate(z)
    for i, net in enumerate(nets):
        want = forward(net, z)
        err = np.max(np.abs(values[:, i, :] - want) / (1.0 + np.abs(want)))
        assert err <= 1e-12, (activation, i, err)
    manifest = json.loads((tmp_path / "specialist_0" / "manifest.json").read_text())
    assert manifest["activations"] == [activation, activation]
    assert manifest["source"] == "numpy" and "report" not in manifest
    assert json.loads((tmp_path / "library.json").read_text())["protocol"] == "external"


def test_the_weights_file_is_read_by_the_safetensors_package(tmp_path):
    st = pytest.importorskip("safetensors.numpy")
    net = random_net(np.random.default_rng(5), "gelu")
    save(tmp_path, [net, net], REGIMES)
    tensors = st.load_file(str(tmp_path / "specialist_1" / "weights.safetensors"))
    assert sorted(tensors) == [
        "layer0.bias",
        "layer0.weight",
        "layer1.bias",
        "layer1.weight",
        "layer2.bias",
        "layer2.weight",
    ]
    for k, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        assert tensors[f"layer{k}.weight"].dtype == np.float64
        assert np.array_equal(tensors[f"layer{k}.weight"], w) and np.array_equal(tensors[f"layer{k}.bias"], b)


def quick_library(path, rng):
    """8 specialists fitted in seconds: a random tanh layer, the output layer by least squares on
    the exact models (Tier 1) at the shipped library's regimes."""
    exact = glassbox.Library.load(LIBRARY, tier="1")
    lo, hi = np.array([0.3, -0.6, -6.0, -0.1, -0.35]), np.array([3.0, 0.6, 6.0, 1.0, 0.35])
    z = lo + (hi - lo) * rng.random((6000, 5))
    y, _ = exact.evaluate(z)
    mean, std = z.mean(0), z.std(0)
    w1, b1 = rng.normal(0, 1.5 / np.sqrt(5), (200, 5)), rng.normal(0, 0.5, 200)
    phi = np.column_stack([np.tanh(((z - mean) / std) @ w1.T + b1), np.ones(len(z))])
    nets = []
    for i in range(len(exact)):
        om, os_ = y[:, i].mean(0), y[:, i].std(0)
        coef, *_ = np.linalg.lstsq(phi, (y[:, i] - om) / os_, rcond=None)
        nets.append(Network([w1, coef[:-1].T], [b1, coef[-1]], ["tanh"], mean, std, om, os_))
    save(path, nets, [tuple(r.values()) for r in exact.regimes])
    return nets


def test_a_library_of_fitted_mlps_drives_the_adaptive_loop(tmp_path):
    # (a rough fit: normalised RMSE ~0.16 against the shipped library's 4e-4; it keeps the nominal
    # track on every seed tried, the wet one on half of them)
    quick_library(tmp_path, np.random.default_rng(0))
    summary, samples = glassbox.simulate(
        library=tmp_path, tier="3b", controller="adaptive", solver="rti", scenario="nominal", timings=False
    )
    assert summary["verdict"] == "completed" and summary["off_track_steps"] == 0
    assert summary["laps"] >= 1.9
    assert summary["post_shift"]["rmse"]["position"] < 0.03
    assert samples["active"].max() <= 3


def test_bad_networks_are_refused_before_anything_is_written(tmp_path):
    rng = np.random.default_rng(1)
    good = random_net(rng, "tanh")
    bad_act = random_net(rng, "tanh")
    bad_act.activations = ["swish", "tanh"]
    with pytest.raises(ValueError, match="unknown activation `swish`"):
        save(tmp_path / "a", [good, bad_act], REGIMES)
    assert not (tmp_path / "a").exists()
    wrong = random_net(rng, "tanh", sizes=(4, 8, 3))
    with pytest.raises(ValueError, match=r"weights\[0\]: shape \(8, 4\)"):
        save(tmp_path / "b", [wrong], REGIMES[:1])
    nan = random_net(rng, "relu")
    nan.weights[1][0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        save(tmp_path / "c", [nan], REGIMES[:1])
    with pytest.raises(ValueError, match="regimes"):
        save(tmp_path / "d", [good], [(0.0, 1.0, 1.0)])
    with pytest.raises(ValueError, match="2 networks for 1 regimes"):
        save(tmp_path / "e", [good, good], REGIMES[:1])
    save(tmp_path / "f", [good], REGIMES[:1])
    with pytest.raises(ValueError, match="already here"):
        save(tmp_path / "f", [good], REGIMES[:1])
    save(tmp_path / "f", [good, good], REGIMES, overwrite=True)
    assert len(glassbox.Library.load(tmp_path / "f")) == 2


@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_a_torch_sequential_saved_evaluates_equal_to_torch(tmp_path, activation):
    # runs where torch is importable (it is not a dependency; CI skips it)
    torch = pytest.importorskip("torch")
    from glassbox.specialists import from_torch
    from torch import nn

    make = {
        "tanh": nn.Tanh,
        "relu": nn.ReLU,
        "softplus": nn.Softplus,
        "gelu": lambda: nn.GELU(approximate="tanh"),
    }[activation]
    torch.manual_seed(ACTIVATIONS.index(activation))
    modules = [
        nn.Sequential(nn.Linear(5, 32), make(), nn.Linear(32, 32), make(), nn.Linear(32, 3)).double() for _ in REGIMES
    ]
    save(tmp_path, modules, REGIMES)
    lib = glassbox.Library.load(tmp_path, tier="3b")
    rng = np.random.default_rng(7)
    z = rng.uniform(-3, 3, (200, 5))
    values, _ = lib.evaluate(z)
    for i, m in enumerate(modules):
        with torch.no_grad():
            want = m(torch.from_numpy(z)).numpy()
        err = np.max(np.abs(values[:, i, :] - want) / (1.0 + np.abs(want)))
        assert err <= 1e-12, (activation, i, err)
    # a float32 module is read as float64 (its weights exactly), and normalisation can be given
    m32 = nn.Sequential(nn.Linear(5, 8), make(), nn.Linear(8, 3))
    net = from_torch(m32, input_std=np.full(5, 2.0), output_mean=np.array([1.0, 2.0, 3.0]))
    assert net.weights[0].dtype == np.float64
    assert np.array_equal(net.weights[0], m32[0].weight.detach().numpy().astype(np.float64))
    assert np.array_equal(net.input_std, np.full(5, 2.0))
    manifest = json.loads((tmp_path / "specialist_0" / "manifest.json").read_text())
    assert manifest["source"] == "torch" and manifest["activations"] == [activation, activation]


def test_torch_modules_glassbox_cannot_represent_are_refused(tmp_path):
    pytest.importorskip("torch")
    from torch import nn

    for module, want in [
        (nn.Sequential(nn.Linear(5, 8), nn.GELU(), nn.Linear(8, 3)), "approximate='tanh'"),
        (nn.Sequential(nn.Linear(5, 8), nn.Softplus(beta=2.0), nn.Linear(8, 3)), "beta"),
        (nn.Sequential(nn.Linear(5, 8), nn.Dropout(0.1), nn.Linear(8, 3)), r"module\[1\]: Dropout"),
        (nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 3)), r"networks\[0\]"),
    ]:
        with pytest.raises(ValueError, match=want):
            save(tmp_path / "lib", [module], [(1.0, 1.0, 1.0)])
    assert not (tmp_path / "lib").exists()
