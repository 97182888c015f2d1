"""No code runs from data: the training state and policy checkpoints are read without
unpickling objects, an old pickle is refused, and the simulator's state round-trips
exactly through plain data."""

from __future__ import annotations

import io
import pickle

import numpy as np
import pytest
import torch

from controllers import load_policy
from controllers.train import train
from controllers.train_config import TrainConfig
from controllers.train_state import TRAIN_STATE_FORMAT
from layered_atm import BatchedCorridorSim, EnvConfig, load_network
from layered_atm.sim import STATE_ARRAYS
from layered_atm.validation import ConfigError


class _Payload:
    """Unpickling this calls ``open(marker, "w")``: the marker file appears if (and only
    if) a loader executes what a pickle asks for."""

    def __init__(self, marker) -> None:
        self.marker = str(marker)

    def __reduce__(self):  # noqa: ANN204 - pickle protocol
        return (open, (self.marker, "w"))


def _malicious_bytes(marker, wrapper: str) -> bytes:
    """A crafted file: a bare pickle, or a torch zip file whose pickle holds the payload."""
    if wrapper == "pickle":
        return pickle.dumps({"format": TRAIN_STATE_FORMAT, "x": _Payload(marker)}, protocol=2)
    buf = io.BytesIO()
    torch.save({"format": TRAIN_STATE_FORMAT, "x": _Payload(marker)}, buf)
    return buf.getvalue()


def _tiny() -> TrainConfig:
    return TrainConfig.from_dict(
        {
            "total_steps": 16 * 8,
            "num_envs": 16,
            "rollout_steps": 8,
            "num_minibatches": 2,
            "update_epochs": 1,
            "eval_every": 1,
            "eval_episodes": 2,
            "env": {"episode_s": 20.0},
            "tensorboard": False,
            "progress_bar": False,
            "model": {"hidden": 16, "embed": 8},
        }
    )


@pytest.mark.parametrize("wrapper", ["pickle", "torch"])
@pytest.mark.parametrize(
    "name, match",
    [
        ("train_state.pkl", "state format changed: start the run anew with --overwrite"),
        ("train_state.pt", "is corrupt or not a training state"),
    ],
)
def test_crafted_training_state_runs_no_code(tmp_path, wrapper, name, match):
    marker = tmp_path / "marker"
    run = tmp_path / "run"
    run.mkdir()
    (run / name).write_bytes(_malicious_bytes(marker, wrapper))
    with pytest.raises(ConfigError, match=match) as exc:
        train(_tiny(), run, resume=True)
    assert not marker.exists()
    assert "\n" not in str(exc.value) and str(run / name) in str(exc.value)


@pytest.mark.parametrize("wrapper", ["pickle", "torch"])
def test_crafted_policy_checkpoint_runs_no_code(tmp_path, wrapper):
    marker = tmp_path / "marker"
    path = tmp_path / "policy.pt"
    path.write_bytes(_malicious_bytes(marker, wrapper))
    with pytest.raises(ConfigError, match="corrupt or not a checkpoint") as exc:
        load_policy(path)
    assert not marker.exists()
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)


def test_cli_resume_of_an_old_pickle_run_says_to_start_anew(tmp_path, capsys):
    from experiments.cli import main

    marker = tmp_path / "marker"
    (tmp_path / "train_state.pkl").write_bytes(_malicious_bytes(marker, "pickle"))
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        "total_steps: 128\nnum_envs: 16\nrollout_steps: 8\nnum_minibatches: 2\n"
        "update_epochs: 1\nenv: {episode_s: 20.0}\neval_episodes: 2\n"
        "tensorboard: false\nmodel: {hidden: 16, embed: 8}\n"
    )
    args = ["train", "--config", str(cfg), "--out", str(tmp_path), "--no-progress"]
    for extra in (["--resume"], []):
        with pytest.raises(SystemExit) as e:
            main([*args, *extra])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err
        assert "--overwrite" in err
    assert main([*args, "--overwrite"]) == 0  # the new run replaces the old pickle
    assert not (tmp_path / "train_state.pkl").exists()
    assert (tmp_path / "train_state.pt").exists()
    assert not marker.exists()


def _good_state(tmp_path):
    """The training state of a one-update run, as written."""
    train(_tiny(), tmp_path)
    return torch.load(tmp_path / "train_state.pt", weights_only=True)


def test_damaged_training_state_is_refused_naming_the_file(tmp_path):
    st = _good_state(tmp_path)
    path = tmp_path / "train_state.pt"
    raw = path.read_bytes()
    cases = [
        (raw[: len(raw) // 2], "corrupt or not a training state"),
        (b"not a torch file", "corrupt or not a training state"),
        ([1, 2], "not a training state of this version"),
        ({**st, "format_version": 0}, "not a training state of this version"),
        ({k: v for k, v in st.items() if k != "optim"}, "lacks 'optim'"),
        ({**st, "update": "3"}, "lacks 'update'"),
        ({**st, "sim": {"sims": []}}, "does not fit this run"),
    ]
    sim = st["sim"]["sims"][0]
    arrays = {**sim["arrays"], "state": sim["arrays"]["state"][:1]}
    cases.append(
        (
            {**st, "sim": {"sims": [{**sim, "arrays": arrays}, *st["sim"]["sims"][1:]]}},
            r"arrays\.state is float64\(1, 5, 4\)",
        )
    )
    for content, match in cases:
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            torch.save(content, path)
        with pytest.raises(ConfigError, match=match) as exc:
            train(_tiny(), tmp_path, resume=True)
        assert "\n" not in str(exc.value) and str(path) in str(exc.value)


def _fly(sim: BatchedCorridorSim, steps: int, seed: int) -> list:
    """Step with random commands within the actuator bounds; the StepResults."""
    rng = np.random.default_rng(seed)
    dyn = sim.config.dynamics
    out = []
    for _ in range(steps):
        u = rng.uniform(
            [-dyn.omega_max_radps, dyn.a_min_mps2],
            [dyn.omega_max_radps, dyn.a_max_mps2],
            (sim.num_envs, sim.num_agents, 2),
        )
        out.append(sim.step(u))
    return out


@pytest.mark.parametrize(
    "network, kw",
    [
        ("single", dict(config=EnvConfig(episode_s=15.0), final_obs=True)),
        ("merge", dict(config=EnvConfig(episode_s=20.0))),
    ],
)
def test_simulator_state_round_trips_exactly(network, kw):
    net = load_network(network)
    sim = BatchedCorridorSim(net, 4, 3, seed=5, **kw)
    sim.set_training_progress(0.3)
    flown = _fly(sim, 50, 0)
    assert any(r.episode_end.any() for r in flown)  # autoreset drew from the generator
    last = flown[-1]
    state = sim.state_dict()
    # everything a simulator holds as an array is saved, or fixed by its arguments
    held = {k for k, v in vars(sim).items() if isinstance(v, np.ndarray)}
    assert held <= set(STATE_ARRAYS) | {"_eidx", "_nidx"}
    other = BatchedCorridorSim(net, 4, 3, seed=99, **kw)
    obs = other.load_state_dict(state)
    for k, v in vars(last.obs).items():
        np.testing.assert_array_equal(getattr(obs, k), v, err_msg=k)
    assert other.weights == sim.weights
    for a, b in zip(_fly(sim, 40, 1), _fly(other, 40, 1)):
        np.testing.assert_array_equal(a.reward, b.reward)
        np.testing.assert_array_equal(a.obs.vector, b.obs.vector)
        np.testing.assert_array_equal(a.episode_end, b.episode_end)
    with pytest.raises(ConfigError, match=r"arrays\.leg is float64"):
        other.load_state_dict(
            {**state, "arrays": {**state["arrays"], "leg": state["arrays"]["leg"] * 1.0}}
        )
    with pytest.raises(ConfigError, match="rng or weights"):
        other.load_state_dict({**state, "rng": {"bit_generator": "MT19937"}})
