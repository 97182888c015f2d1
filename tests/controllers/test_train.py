"""Trainer: a tiny run writes checkpoints/logs, resume continues identically, config errors."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

from controllers import load_policy
from controllers.train import train
from controllers.train_cli import load_train_config
from controllers.train_config import TrainConfig
from layered_atm.validation import ConfigError


def tiny_config(env: dict | None = None, model: dict | None = None, **kw) -> TrainConfig:
    """A run of four tiny updates; ``env`` and ``model`` override those groups' fields, the
    other keyword arguments top-level fields (nested mappings, as in a YAML file)."""
    data = dict(
        total_steps=16 * 8 * 4,
        num_envs=16,
        rollout_steps=8,
        num_minibatches=2,
        update_epochs=2,
        eval_every=2,
        eval_episodes=4,
        checkpoint_every=2,
        tensorboard=False,
        progress_bar=False,
        env={"episode_s": 40.0, **(env or {})},
        model={"hidden": 16, "embed": 8, **(model or {})},
    )
    data.update(kw)
    return TrainConfig.from_dict(data)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    return train(tiny_config(), out), out


def test_tiny_run_writes_checkpoints_and_logs(full_run):
    res, out = full_run
    for name in ("progress.csv", "best.pt", "last.pt", "train_state.pt", "train_config.json"):
        assert (out / name).exists(), name
    rows = list(csv.DictReader(open(out / "progress.csv")))
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4]
    assert rows[-1]["val_S"] != "" and float(rows[-1]["env_steps"]) == 16 * 8 * 4
    # curriculum is logged: separation weight ramps up, collision raised last
    w_sep = [float(r["w_separation"]) for r in rows]
    assert w_sep[0] <= w_sep[-1]
    # every reward term is logged on its own; the time penalty is exactly its weight per
    # aircraft-step, and the terms the early policy earns are not all zero
    from layered_atm.rewards import TERMS, TRAINER_TERMS

    logged = [k for k in rows[0] if k.startswith("reward/")]
    assert logged == [f"reward/{k}" for k in TERMS + TRAINER_TERMS]
    assert all(float(r["reward/filter_correction"]) == 0.0 for r in rows)  # no filter
    cfg = tiny_config()
    assert cfg.curriculum.final.time_penalty == 0.3  # the default time penalty
    np.testing.assert_allclose(
        [float(r["reward/time_penalty"]) for r in rows], -cfg.curriculum.final.time_penalty
    )
    assert all(float(r["reward/lateral"]) == 0.0 for r in rows)  # weight 0 by default
    assert any(float(rows[0][f"reward/{k}"]) != 0.0 for k in ("approach", "progress"))
    assert all(torch.isfinite(p).all() for p in res.actor.parameters())


def test_resume_gives_identical_continuation(full_run, tmp_path):
    res_full, _ = full_run
    cfg = tiny_config()
    part = train(cfg, tmp_path, stop_after_updates=2)
    assert len(part.losses) == 2
    res = train(cfg, tmp_path, resume=True)
    assert res.losses == res_full.losses
    for a, b in zip(res.actor.state_dict().values(), res_full.actor.state_dict().values()):
        assert torch.equal(a, b)
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4]
    # the checkpoint written at the end loads into the same network
    pol = load_policy(tmp_path / "last.pt")
    for a, b in zip(pol.actor.state_dict().values(), res_full.actor.state_dict().values()):
        assert torch.equal(a, b)


def test_resume_with_changed_config_is_refused(full_run, tmp_path):
    train(tiny_config(total_steps=16 * 8), tmp_path)
    with pytest.raises(ConfigError, match="differs"):
        train(tiny_config(total_steps=16 * 8, lr=1e-3), tmp_path, resume=True)
    with pytest.raises(ConfigError, match=r"differs from the interrupted run in \['env\.episode"):
        train(tiny_config(total_steps=16 * 8, env={"episode_s": 30.0}), tmp_path, resume=True)
    with pytest.raises(ConfigError, match="no training state"):
        train(tiny_config(), tmp_path / "empty", resume=True)


def test_config_validation(tmp_path):
    with pytest.raises(ConfigError, match="unknown TrainConfig field 'learning_rate'"):
        TrainConfig.from_dict({"learning_rate": 1e-3})
    with pytest.raises(ConfigError, match="unknown env.single field 'gap'"):
        TrainConfig.from_dict({"env": {"single": {"gap": 1.0}}})
    with pytest.raises(ConfigError, match="model.activation='sigmoid' is not allowed"):
        TrainConfig.from_dict({"model": {"activation": "sigmoid"}})
    with pytest.raises(ConfigError, match="env.dynamics.profile='fast' is not allowed"):
        TrainConfig.from_dict({"env": {"dynamics": {"profile": "fast"}}})
    with pytest.raises(ConfigError, match="unknown curriculum.final field 'speed'"):
        TrainConfig.from_dict({"curriculum": {"final": {"speed": 1.0}}})
    p = tmp_path / "c.yaml"
    p.write_text("num_envs: 8\nbogus: 1\n")
    with pytest.raises(ConfigError, match="bogus"):
        load_train_config(p)
    p.write_text("num_envs: 8\nenv: {single: {spawn_gap_km_min: 0.4}}\n")
    cfg = load_train_config(p, {"seed": 7})
    assert cfg.seed == 7 and cfg.num_envs == 8 and cfg.env.single.spawn_gap_km_min == 0.4
    assert cfg.env.single.initial_speed_kt_max == 175.0  # rest of the dense defaults kept
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    # a key of the flat layout of earlier versions says where it went
    p.write_text("num_envs: 8\ndynamics_profile: authors_code\n")
    with pytest.raises(ConfigError, match="'dynamics_profile' is now 'env.dynamics.profile'"):
        load_train_config(p)


def test_nested_mappings_override_the_default_of_their_group():
    from controllers.train_config import DENSE_SINGLE
    from layered_atm.config import DynamicsConfig
    from layered_atm.rewards import RewardWeights

    # a profile brings its limits; explicit fields override them
    cfg = TrainConfig.from_dict({"env": {"dynamics": {"profile": "authors_code"}}})
    assert cfg.env.dynamics == DynamicsConfig.from_profile("authors_code")
    assert cfg.model_config.action_high == (0.375, 10.0)
    cfg = TrainConfig.from_dict(
        {"env": {"dynamics": {"profile": "authors_code", "omega_max_radps": 0.2}}}
    )
    assert cfg.env.dynamics == DynamicsConfig.from_profile("authors_code", omega_max_radps=0.2)
    # the other final weights, the time penalty among them, and the dense ranges are kept
    cfg = TrainConfig.from_dict(
        {"curriculum": {"final": {"goal": 40.0}}, "env": {"episode_s": 60.0}}
    )
    assert cfg.curriculum.final == RewardWeights(goal=40.0, time_penalty=0.3)
    assert cfg.env.single == DENSE_SINGLE and cfg.env.episode_s == 60.0
    assert cfg == TrainConfig.from_dict(cfg.to_dict())
    assert TrainConfig.from_dict({}) == TrainConfig()


def test_cli_train_and_errors(tmp_path, capsys):
    from experiments.cli import main

    p = tmp_path / "c.yaml"
    p.write_text(
        "total_steps: 128\nnum_envs: 16\nrollout_steps: 8\nnum_minibatches: 2\n"
        "update_epochs: 1\nenv: {episode_s: 20.0}\neval_episodes: 2\n"
        "tensorboard: false\nmodel: {hidden: 16, embed: 8}\n"
    )
    assert (
        main(
            [
                "train",
                "--config",
                str(p),
                "--out",
                str(tmp_path / "o"),
                "--no-progress",
                "--seed",
                "3",
            ]
        )
        == 0
    )
    assert (tmp_path / "o" / "best.pt").exists()
    assert load_policy(tmp_path / "o" / "best.pt").train_config["seed"] == 3
    written = json.loads((tmp_path / "o" / "train_config.json").read_text())
    want = load_train_config(p, {"seed": 3})
    assert written == dataclasses.replace(want, progress_bar=False).to_dict()  # nested layout
    with pytest.raises(SystemExit) as e:
        main(["train", "--config", str(p), "--out", str(tmp_path / "o"), "--no-progress"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["train", "--config", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "x")])
    assert e.value.code == 2
    assert "does not exist" in capsys.readouterr().err


def test_best_checkpoint_can_be_selected_on_held_out_junction_chains(tmp_path):
    cfg = tiny_config(
        select_by="transfer",
        transfer_chains=1,
        transfer_agents=2,
        transfer_episode_s=30.0,
        curriculum={"collision_window": [0.0, 0.25]},
    )
    train(cfg, tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    # transfer validation runs only where best.pt can be chosen (after the curriculum)
    logged = [r["update"] for r in rows if r["val_transfer_score"] != ""]
    assert logged == ["2", "4"]
    best = load_policy(tmp_path / "best.pt").metrics
    scores = {r["update"]: float(r["val_transfer_score"]) for r in rows if r["update"] in logged}
    assert best["validation_transfer"]["score"] == max(scores.values())
    assert str(best["update"]) == max(scores, key=scores.get)
    with pytest.raises(ConfigError, match="select_by='val' is not allowed; choose one of"):
        tiny_config(select_by="val").validate()


def test_transfer_validation_with_merges_averages_chains_and_merges():
    from controllers.held_out import validate_transfer
    from controllers.model import Actor

    kw = dict(transfer_chains=2, transfer_agents=2, transfer_episode_s=30.0)
    cfg = tiny_config(**kw)
    actor = Actor(cfg.model_config).eval()
    chains = validate_transfer(actor, cfg, torch.device("cpu"))
    assert "merges_I" not in chains
    both = validate_transfer(
        actor, tiny_config(transfer_merges=1, transfer_merge_agents=4, **kw), torch.device("cpu")
    )
    assert both["chains_score"] == pytest.approx(chains["score"])
    assert both["score"] == pytest.approx((2 * chains["score"] + both["merges_score"]) / 3)
    assert both["I"] == pytest.approx((2 * chains["I"] + both["merges_I"]) / 3)
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="transfer_merges="):
            tiny_config(transfer_merges=bad).validate()


def test_held_out_networks_flown_in_lockstep_score_as_flown_one_by_one():
    from controllers.held_out import held_out_scores
    from layered_atm.junction_chains import junction_chains, junction_merges
    from layered_atm.metrics import selection_score

    pol = load_policy("default")
    cfg = TrainConfig.from_dict({**pol.train_config, "transfer_episode_s": 300.0})
    nets = junction_chains(2, 5) + junction_merges(2, 5)
    together = held_out_scores(pol.actor, cfg, nets, 3, pol.device)
    alone = [held_out_scores(pol.actor, cfg, [n], 3, pol.device)[0] for n in nets]
    assert len(together) == len(nets)
    for t, a in zip(together, alone):
        assert t == pytest.approx(a, rel=1e-6)
    assert len({round(r["speed_kt"], 3) for r in together}) == len(nets)  # distinct networks
    for r in together:
        assert r["score"] == selection_score(r["C"], r["S"], r["I"])
        assert r["score"] == r["S"] + r["C"] - 10 * r["I"]


def test_training_with_the_speed_setpoint_action_keeps_it_in_the_checkpoint(tmp_path):
    from controllers import MARLPolicy
    from layered_atm import BatchedCorridorSim, EnvConfig, load_network

    res = train(tiny_config(model={"speed_action": "setpoint"}), tmp_path)
    assert res.model_config.speed_action == "setpoint"
    loaded = load_policy(tmp_path / "last.pt")
    assert loaded.model_config == res.model_config
    sim = BatchedCorridorSim(load_network("merge"), 6, 2, config=EnvConfig(), seed=0)
    obs = sim.reset(0)
    mem = MARLPolicy(res.actor, res.model_config, res.train_config.to_dict())
    np.testing.assert_array_equal(loaded.act(obs), mem.act(obs))


@pytest.mark.parametrize("speed_action", ["acceleration", "setpoint", "envelope"])
def test_to_unit_inverts_to_command(speed_action):
    from controllers.model import Actor

    actor = Actor(tiny_config(model={"speed_action": speed_action}).model_config)
    gen = torch.Generator().manual_seed(0)
    x = torch.rand((64, 2), generator=gen) * 0.9 + 0.05
    vector = torch.zeros((64, 20))
    vector[:, 2] = torch.rand(64, generator=gen) * 0.5 + 0.3  # speed / V_REF
    envelope = torch.rand(64, generator=gen) * 60.0 + 40.0  # m/s
    envelope[:8] = 10.0  # below v_min: the target range shrinks to v_min itself
    cmd = actor.to_command(x, vector, envelope)
    unit = actor.to_unit(cmd, vector, envelope)
    assert torch.isfinite(unit).all()
    back = actor.to_command(unit, vector, envelope)
    torch.testing.assert_close(back, cmd, atol=1e-5, rtol=0)
    if speed_action == "acceleration":  # a one-to-one map: the unit action itself returns
        torch.testing.assert_close(actor.to_unit(cmd, vector, envelope), x)


def test_behaviour_cloning_fits_the_rule_based_controller():
    from controllers.behaviour_cloning import behaviour_clone
    from controllers.model import Actor, obs_tensors
    from controllers.rule_based import RuleBasedController
    from controllers.training_env import MixedSim

    cfg = tiny_config(
        model={"speed_action": "setpoint"}, bc_steps=40, bc_epochs=30, bc_minibatch=256, bc_lr=3e-3
    )
    torch.manual_seed(0)
    actor = Actor(cfg.model_config)
    # held-out states (another seed) flown by the rule-based controller
    sim = MixedSim(dataclasses.replace(cfg, seed=99))
    rule = RuleBasedController(cfg.env.dynamics)
    for _ in range(15):
        sim.step(np.concatenate([rule.act(o) for o in sim.observations]))
    label = np.concatenate([rule.act(o) for o in sim.observations])
    v, nb, m, act = obs_tensors(sim.obs, torch.device("cpu"))
    env_v = torch.as_tensor(sim.obs["turn_envelope_mps"], dtype=torch.float32)

    def error() -> np.ndarray:  # mean |command - rule's command| per actuator
        with torch.no_grad():
            cmd = (
                actor.deterministic(
                    v.flatten(0, 1), nb.flatten(0, 1), m.flatten(0, 1), env_v.flatten()
                )
                .view(*act.shape, 2)
                .numpy()
            )
        return np.abs(cmd - label)[act.numpy()].mean(0)

    before = error()
    info = behaviour_clone(actor, cfg, torch.device("cpu"))
    assert info["samples"] > 500 and info["loss_per_epoch"][-1] < 0.5 * info["loss_per_epoch"][0]
    after = error()
    # at this size the larger error (the throttle) is what the fit removes first
    assert after[1] < 0.75 * before[1] and after[0] < 1.05 * before[0]
    assert set(info) >= {"validation_dense", "loss_per_epoch"}


def test_critic_warmup_leaves_the_actor_alone(tmp_path):
    from controllers.model import Actor

    cfg = tiny_config(critic_warmup_updates=2, total_steps=16 * 8 * 2)
    res = train(cfg, tmp_path)
    torch.manual_seed(cfg.seed)
    init = Actor(cfg.model_config)
    for a, b in zip(res.actor.state_dict().values(), init.state_dict().values()):
        assert torch.equal(a, b)
    assert np.isfinite(res.losses[-1]["v_loss"])
    moved = train(tiny_config(total_steps=16 * 8 * 2), tmp_path / "no_warmup").actor
    assert not all(
        torch.equal(a, b) for a, b in zip(moved.state_dict().values(), init.state_dict().values())
    )


def test_behaviour_cloning_warm_start_is_recorded_and_deterministic(tmp_path):
    import json

    cfg = tiny_config(bc_steps=10, bc_epochs=2, bc_minibatch=256, total_steps=16 * 8 * 2)
    a = train(cfg, tmp_path / "a")
    b = train(cfg, tmp_path / "b")
    rec = json.loads((tmp_path / "a" / "behaviour_cloning.json").read_text())
    assert rec["samples"] > 0 and len(rec["loss_per_epoch"]) == 2
    assert rec == json.loads((tmp_path / "b" / "behaviour_cloning.json").read_text())
    for x, y in zip(a.actor.state_dict().values(), b.actor.state_dict().values()):
        assert torch.equal(x, y)


def test_dagger_rounds_refit_on_the_actors_own_states(tmp_path):
    import json

    base = dict(bc_steps=10, bc_epochs=2, bc_minibatch=256, total_steps=16 * 8 * 2)
    plain = train(tiny_config(**base), tmp_path / "plain").actor
    cfg = tiny_config(bc_dagger_rounds=2, bc_dagger_epochs=3, **base)
    a, b = train(cfg, tmp_path / "a").actor, train(cfg, tmp_path / "b").actor
    rec = json.loads((tmp_path / "a" / "behaviour_cloning.json").read_text())
    rounds = rec["dagger_rounds"]
    assert len(rounds) == 3 and [len(r["loss_per_epoch"]) for r in rounds] == [2, 3, 3]
    # every round adds bc_steps of fresh states and refits on all of them
    assert 0 < rounds[0]["samples"] < rounds[1]["samples"] < rounds[2]["samples"]
    assert rec["samples"] == rounds[2]["samples"]
    assert rec["validation_dense"] == rounds[2]["validation_dense"]
    assert rec == json.loads((tmp_path / "b" / "behaviour_cloning.json").read_text())
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert not all(
        torch.equal(x, y) for x, y in zip(a.state_dict().values(), plain.state_dict().values())
    )


def test_bootstrap_adds_the_discounted_last_value_to_cut_off_aircraft_only():
    from controllers.train import bootstrap_truncated

    reward = np.full((2, 3), 1.0, dtype=np.float32)
    active = np.array([[True, True, False], [True, True, True]])
    done = np.array([[False, True, False], [False, False, False]])
    ended = np.array([True, False])
    value = np.array([[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]])
    out = bootstrap_truncated(reward, active, done, ended, value, 0.9)
    # only env 0 ended; there agent 1 finished and agent 2 was not flying
    np.testing.assert_allclose(out, [[10.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    assert out.dtype == np.float32


def test_time_limit_bootstrap_changes_the_update_deterministically(tmp_path, monkeypatch):
    import controllers.train as trainer

    # 20 s episodes inside 32 rollout steps: aircraft are cut off by the time limit
    base = dict(env={"episode_s": 20.0}, total_steps=16 * 8 * 4)
    cut = train(tiny_config(**base), tmp_path / "cut")
    original, added = trainer.bootstrap_truncated, []  # what the rollout adds, per call

    def spy(reward, *args):
        out = original(reward, *args)
        added.append(float(np.abs(out - reward).sum()))
        return out

    monkeypatch.setattr(trainer, "bootstrap_truncated", spy)
    a = train(tiny_config(bootstrap_time_limit=True, **base), tmp_path / "a")
    assert added and sum(added) > 0  # wired into the rollout, and it changed rewards
    monkeypatch.undo()
    b = train(tiny_config(bootstrap_time_limit=True, **base), tmp_path / "b")
    assert all(
        torch.equal(x, y)
        for x, y in zip(a.actor.state_dict().values(), b.actor.state_dict().values())
    )
    assert not all(
        torch.equal(x, y)
        for x, y in zip(a.actor.state_dict().values(), cut.actor.state_dict().values())
    )
    assert np.isfinite(a.losses[-1]["v_loss"])


def test_mixed_sim_hides_the_clock_and_keeps_the_last_observation_when_bootstrapping():
    from controllers.training_env import MixedSim

    sim = MixedSim(tiny_config(bootstrap_time_limit=True, env={"episode_s": 10.0}))
    for t in range(1, 11):
        *_, ep_end, _, _ = sim.step(np.zeros((16, 5, 2)))
        assert not sim.time_frac.any()
        assert ep_end.all() == (t == 10)
    # every episode restarted: the observation is the new one, final_obs the last one
    assert not np.array_equal(sim.final_obs["vector"], sim.obs["vector"])
    assert sim.final_obs["active"].any()


def test_imitation_term_pulls_ppo_toward_the_rule_based_controller(tmp_path):
    # the same run with and without the imitation term: both train, and the term changes
    # the update (it is in the loss), deterministically
    base = dict(model={"speed_action": "setpoint"}, total_steps=16 * 8 * 2)
    plain = train(tiny_config(**base), tmp_path / "plain").actor
    a = train(tiny_config(bc_coef=1.0, **base), tmp_path / "a").actor
    b = train(tiny_config(bc_coef=1.0, **base), tmp_path / "b").actor
    pairs = list(zip(a.state_dict().values(), plain.state_dict().values()))
    assert not all(torch.equal(x, y) for x, y in pairs)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    with pytest.raises(ConfigError, match="bc_coef"):
        tiny_config(bc_coef=-1.0).validate()
    for field, bad in (
        ("bc_nll", -0.1),
        ("bc_noise", -1.0),
        ("bc_lr", 0.0),
        ("bc_epochs", 0),
        ("critic_warmup_updates", -1),
        ("bc_dagger_rounds", -1),
        ("bc_dagger_epochs", 0),
        ("bootstrap_time_limit", "yes"),
    ):
        with pytest.raises(ConfigError, match=f"^{field}="):
            tiny_config(**{field: bad})


def test_the_logged_reward_terms_sum_to_the_reward_trained_on():
    """The simulator's reward is the reward trained on: every term of it, the time
    penalty and the lateral term among them, is in the logged sums."""
    from controllers.training_env import MixedSim

    sim = MixedSim(tiny_config(curriculum={"final": {"time_penalty": 0.5, "lateral": 0.3}}))
    rng = np.random.default_rng(0)
    seen = dict.fromkeys(("time_penalty", "lateral"), 0.0)
    for _ in range(30):
        u = rng.uniform([-0.075, -1.0], [0.075, 2.0], (16, 5, 2)) * sim.obs["active"][..., None]
        active = sim.obs["active"].sum()
        rew, _, _, _, sums = sim.step(u)
        assert sum(sums.values()) == pytest.approx(float(rew.sum()), rel=1e-12, abs=1e-9)
        assert sums["time_penalty"] == -0.5 * active
        for k in seen:
            seen[k] += sums[k]
    assert seen["lateral"] < 0.0


def test_fine_tuning_starts_from_the_init_policy(full_run, tmp_path):
    """``init_policy`` starts the actor from a trained policy (behaviour cloning skipped):
    with the critic warming up for the whole run the actor stays exactly that policy; a
    policy of another architecture is refused naming the field."""
    from controllers.policy import load_policy

    _, out = full_run
    cfg = tiny_config(
        init_policy=str(out / "best.pt"),
        critic_warmup_updates=2,
        total_steps=16 * 8 * 2,
        bc_steps=50,
    )
    res = train(cfg, tmp_path / "fine")
    start = load_policy(out / "best.pt").actor.state_dict()
    for a, b in zip(res.actor.state_dict().values(), start.values(), strict=True):
        assert torch.equal(a, b)
    assert not (tmp_path / "fine" / "behaviour_cloning.json").exists()
    other = tiny_config(init_policy=str(out / "best.pt"), model={"hidden": 24})
    with pytest.raises(ConfigError, match="init_policy=.*hidden"):
        train(other, tmp_path / "other")


def test_anchor_to_the_init_policy_labels_with_its_beta_mean(full_run, tmp_path):
    """``bc_target: init_policy``: the imitation labels are the initial actor's Beta means,
    so a fine-tune held by a strong anchor moves less than a free one; the anchor needs
    an ``init_policy``."""
    from collections import deque

    from controllers.model import obs_tensors
    from controllers.policy import load_policy
    from controllers.train import RECENT_KEYS, Learner, Rollout, _anchor_actor, collect_rollout
    from controllers.training_env import MixedSim

    _, out = full_run
    start = load_policy(out / "best.pt").actor.state_dict()
    kw = dict(init_policy=str(out / "best.pt"), critic_warmup_updates=0, lr=3e-3)

    def drift(**extra) -> float:
        res = train(tiny_config(**kw, **extra), tmp_path / str(len(list(tmp_path.iterdir()))))
        return sum(
            float(((a - b) ** 2).sum())
            for a, b in zip(res.actor.state_dict().values(), start.values(), strict=True)
        )

    free, held = drift(), drift(bc_coef=1000.0, bc_target="init_policy")
    assert held < 0.75 * free  # measured 0.61: Adam steps of lr size remain around the anchor
    # the labels of a rollout are the anchor's means on the rollout's own states
    cfg = tiny_config(**kw, bc_coef=1.0, bc_target="init_policy")
    device = torch.device("cpu")
    anchor = _anchor_actor(cfg, device)
    learner = Learner.create(cfg.model_config, cfg.lr, device)
    sim = MixedSim(cfg)
    buf = Rollout.allocate(cfg, device)
    recent = {k: deque(maxlen=8) for k in RECENT_KEYS}
    first = dict(sim.obs)
    with torch.no_grad():
        collect_rollout(sim, learner, buf, cfg, device, None, recent, anchor)
        v, nb, m, _ = obs_tensors(first, device)
        want = anchor.dist(v.flatten(0, 1), nb.flatten(0, 1), m.flatten(0, 1)).mean
    torch.testing.assert_close(buf.label[0].flatten(0, 1), want)
    with pytest.raises(ConfigError, match="bc_target"):
        tiny_config(bc_coef=1.0, bc_target="init_policy")


@pytest.mark.parametrize("bound", [True, False])
def test_the_teacher_takes_the_braking_bound_from_the_config(bound):
    from controllers.behaviour_cloning import teacher

    cfg = dataclasses.replace(TrainConfig(), bc_teacher_braking_bound=bound)
    assert teacher(cfg).p.follow_braking_bound is bound
