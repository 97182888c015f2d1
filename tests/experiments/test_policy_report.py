from experiments.policy_report import main, markdown


def _m(c, s, v, i):
    return {
        "conformance_pct": c,
        "completion_pct": s,
        "avg_speed_kt": v,
        "intervention_pct": i,
        "min_separation_km": 0.2,
    }


def test_markdown_reads_speed_against_the_free_flight_bound():
    rep = {
        "policy": "default",
        "dynamics": "paper",
        "single": {
            "plain": {
                "marl": {
                    **_m(99, 100, 150, 0.5),
                    "conformance_by_queue_position_pct": [95.0, 100.0],
                },
                "rule": {**_m(90, 100, 147, 0), "conformance_by_queue_position_pct": [80.0, 100.0]},
            }
        },
        "networks": {
            "merge": {"10": {"marl": _m(98, 100, 110, 1.0), "rule": _m(100, 100, 90, 3.0)}}
        },
        "free_flight_kt": {"merge": 100.0},
        "exit_speed_by_turn": {
            "marl": [
                {
                    "turn_deg": [70, 105],
                    "exit_speed_kt": 120.0,
                    "goal_heading_error_deg": 10.0,
                    "reached_pct": 100.0,
                }
            ],
            "rule": [
                {
                    "turn_deg": [70, 105],
                    "exit_speed_kt": 150.0,
                    "goal_heading_error_deg": 40.0,
                    "reached_pct": 100.0,
                }
            ],
        },
        "junction_chains": {
            "count": 16,
            "seed": 2026,
            "marl": _m(80, 100, 120, 0),
            "rule": _m(97, 100, 115, 0),
        },
        "junction_merges": {
            "count": 16,
            "seed": 2026,
            "marl": _m(95, 100, 130, 1.5),
            "rule": _m(99, 100, 110, 4),
        },
    }
    text = markdown(rep)
    assert "| plain | 99.0 / 100.0 / 150.0 / 0.50 | 90.0 / 100.0 / 147.0 / 0.00 |" in text
    assert "| plain: C% by queue position, lead first | 95.0 / 100.0 | 80.0 / 100.0 |" in text
    assert "| merge (free flight 100.0 kt) | 10 | 98.0 / 100.0 / 110.0 / 1.00 (110%) |" in text
    assert "| 70-105 deg | 120.0 / 10.0 deg | 150.0 / 40.0 deg |" in text
    assert (
        "| 16 held-out junction chains (seed 2026) | 10 | 80.0 / 100.0 / 120.0 / 0.00 | "
        "97.0 / 100.0 / 115.0 / 0.00 |"
    ) in text
    assert (
        "| 16 held-out merges (seed 2026) | 20 | 95.0 / 100.0 / 130.0 / 1.50 | "
        "99.0 / 100.0 / 110.0 / 4.00 |"
    ) in text


def test_bad_counts_are_a_clear_error(capsys):
    assert main(["--seeds", "0"]) == 2
    assert "--seeds" in capsys.readouterr().err
    assert main(["--merges", "0"]) == 2
    assert "--merges" in capsys.readouterr().err
    assert main(["--policy", "/no/such.pt", "--seeds", "1"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_exit_speed_by_turn_bins_the_dense_episodes_by_their_coming_turn():
    from controllers import RuleBasedController
    from controllers.train_config import DENSE_SINGLE
    from experiments.policy_report import TURN_BINS_DEG, exit_speed_by_turn
    from layered_atm.config import DynamicsConfig, EnvConfig

    dyn = DynamicsConfig.from_profile("paper")
    cfg = EnvConfig(dynamics=dyn, single=DENSE_SINGLE)
    rows = exit_speed_by_turn(RuleBasedController(dyn), cfg, episodes=24, seed=1)
    assert [r["turn_deg"] for r in rows] == [list(b) for b in TURN_BINS_DEG]
    assert sum(r["episodes"] for r in rows) == 24
    for r in rows:
        if r["episodes"]:
            assert 60.0 <= r["exit_speed_kt"] <= 175.0 and 0.0 <= r["reached_pct"] <= 100.0


def test_small_report_covers_every_section_and_both_controllers():
    from experiments.policy_report import report

    rep = report("default", seeds=1, agents=(2,), het_seeds=1, chains=1, merges=2)
    assert set(rep["networks"]) == {"merge", "double_merge", "split_merge", "combined"}
    assert rep["junction_merges"]["count"] == 2 and rep["junction_chains"]["count"] == 1
    for key in ("junction_chains", "junction_merges"):
        for ctrl in ("marl", "rule"):
            assert 0.0 <= rep[key][ctrl]["completion_pct"] <= 100.0
    assert "held-out merges (seed 2026) | 20 |" in markdown(rep)
