"""`experiments.ablations.filter_held_out`: filter settings on held-out merges."""

from __future__ import annotations

import json
import re

import pytest

from experiments.ablations.filter_held_out import compare_filters, main, setting, settings
from layered_atm.validation import ConfigError

SMALL = dict(merges=1, seeds=(5,), agents=(3,), episode_s=150.0)


def test_settings_fly_the_same_merges_and_the_default_barrier_is_the_plain_cbf():
    from controllers import load_policy
    from layered_atm import Stack
    from layered_atm.config import DynamicsConfig, EnvConfig
    from layered_atm.junction_chains import junction_merges
    from layered_atm.metrics import episode_metrics
    from layered_atm.rollout import run_episode
    from safety import CBFConfig, CBFFilter

    default = CBFConfig().barrier
    res = compare_filters("default", barriers=(default,), **SMALL)
    r = res["results"]
    assert list(r) == [
        "none",
        "cbf",
        "mvp",
        "cbf+walls",
        "cbf+bearing",
        "cbf+condition",
        "cbf+bearing+condition",
        "cbf+gamma06",
        f"cbf@{default}",
        f"cbf+walls@{default}",
    ]
    assert r["none"]["3"]["filter_intervention_pct"] == 0.0
    assert r[f"cbf@{default}"] == r["cbf"] and r[f"cbf+walls@{default}"] == r["cbf+walls"]
    assert all(m["3"]["episodes"] == 1 for m in r.values())
    dyn = DynamicsConfig.from_profile("paper")
    rec, flog = run_episode(
        junction_merges(1, 5)[0],
        Stack(load_policy("default"), CBFFilter(CBFConfig(dynamics=dyn))),
        3,
        EnvConfig(dynamics=dyn, episode_s=150.0),
        seed=5,
    )
    want = {**episode_metrics(rec), **flog.summary()}
    for k in ("conformance_pct", "intervention_exact_pct", "filter_intervention_pct"):
        assert r["cbf"]["3"][k] == pytest.approx(want[k])
    assert r["cbf"]["3"]["min_separation_km"] == pytest.approx(want["min_separation_km"])


def test_cli_writes_markdown_and_json_and_names_bad_flags(tmp_path, capsys):
    out = tmp_path / "filters.json"
    argv = [
        "--merges",
        "1",
        "--seeds",
        "5",
        "--agents",
        "3",
        "--episode-s",
        "100",
        "--settings",
        "none",
        "cbf+walls",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    assert "| cbf+walls | 3 |" in capsys.readouterr().out
    assert list(json.loads(out.read_text())["results"]) == ["none", "cbf+walls"]
    assert main(["--merges", "0"]) == 2
    assert "--merges=0 must be >= 1" in capsys.readouterr().err
    assert main(["--barrier", "straight"]) == 2
    assert "--barrier 'straight' is not known" in capsys.readouterr().err
    assert main(["--settings", "cbf+mvp"]) == 2
    assert "--settings 'cbf+mvp' is not known" in capsys.readouterr().err
    assert main(["--policy", "/no/such.pt"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_chains_fly_the_held_out_junction_chains_and_the_look_ahead_reaches_the_sim():
    from controllers import load_policy
    from layered_atm import Stack
    from layered_atm.config import DynamicsConfig, EnvConfig
    from layered_atm.junction_chains import junction_chains
    from layered_atm.metrics import episode_metrics
    from layered_atm.rollout import run_episode

    res = compare_filters(
        "default", only=("none",), networks="chains", spawn_lookahead_s=0.0, **SMALL
    )
    assert res["networks"] == "chains" and res["spawn_lookahead_s"] == 0.0
    dyn = DynamicsConfig.from_profile("paper")
    rec, _ = run_episode(
        junction_chains(1, 5)[0],
        Stack(load_policy("default")),
        3,
        EnvConfig(dynamics=dyn, episode_s=150.0, spawn_lookahead_s=0.0),
        seed=5,
    )
    got = res["results"]["none"]["3"]
    assert got["conformance_pct"] == pytest.approx(episode_metrics(rec)["conformance_pct"])
    with pytest.raises(Exception, match="--networks 'lattices' is not known"):
        compare_filters("default", networks="lattices", **SMALL)


def test_setting_labels_compose_options_and_name_the_named_settings_alike():
    named = settings(("route",))
    assert named["none"] is None and named["mvp"] == ("mvp", {}) and named["cbf"] == ("cbf", {})
    assert named["cbf+bearing+condition"] == (
        "cbf",
        {"evasion": "bearing", "evade_trigger": "condition"},
    )
    assert named["cbf+walls@route"] == ("cbf", {"corridor_walls": True, "barrier": "route"})
    assert setting("cbf+walls+gamma06") == ("cbf", {"corridor_walls": True, "gamma": 0.6})
    assert setting("cbf+condition+bearing@route") == (
        "cbf",
        {"evade_trigger": "condition", "evasion": "bearing", "barrier": "route"},
    )
    for bad in ("cbf+gamma1+gamma06", "cbf+bearing+predictive", "cbf+fast", "mvp+walls", "cbf@x"):
        with pytest.raises(ConfigError, match=re.escape(f"--settings '{bad}' is not known")):
            setting(bad)
