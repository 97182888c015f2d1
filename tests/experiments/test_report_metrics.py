"""The report, the reproduced-tables document, the throughput figure and the free-flight
table under the traversal metrics: the route table's gate-centre and shortest distances,
summaries with and without the newer keys, and summaries written before them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments import report, reproduction_doc
from layered_atm.config import SPAWN_LOOKAHEAD_S

NEW_EXTRAS = (
    "avg_speed_from_spawn_kt",
    "intervention_flight_pct",
    "intervention_exact_flight_pct",
    "throughput_reference_peak_per_min",
)


def _stat(v: float) -> dict:
    return {"mean": v, "std": 0.0, "n": 1, "ci95": None}


def _summary(*, whole_flight: bool = False, route_keys: tuple[str, ...] = ()) -> dict:
    """A combined-network summary at 40 aircraft without filter; ``whole_flight``: as
    written before the traversal metrics; ``route_keys``: the newer route keys it has."""
    res = {
        "conformance_pct": _stat(99.0),
        "completion_pct": _stat(100.0),
        "avg_speed_kt": _stat(170.0),
        "intervention_pct": _stat(1.5),
        "intervention_exact_pct": _stat(2.0),
        "throughput_bound_peak_per_min": _stat(9.0),
    }
    if not whole_flight:
        res |= dict(zip(NEW_EXTRAS, map(_stat, (160.0, 1.25, 1.75, 8.5))))
    route = {
        "shortest_km": _stat(13.05),
        "actual_km": _stat(13.5),
        "speed_kt": _stat(168.0),
        "aircraft": 5,
        "finished": 5,
    }
    if "centerline_km" in route_keys:
        route["centerline_km"] = _stat(13.76)
    if "through_gates" in route_keys:
        route["through_gates"] = 4
    return {
        "scenario": "combined",
        "controller": "rule",
        "filter": "none",
        "dynamics": "authors_code",
        "trials": 1,
        "seed": 0,
        "spawn": "queue",
        "num_slow": {"40": 0},
        "trials_by_agents": {"40": 1},
        "results": {"40": res},
        "routes": {"40": {"R1": route}},
    }


def _tables(s: dict) -> dict[str, report.Table]:
    (group,) = report.group_runs([(Path("run"), s)])
    return {t.label: t for t in report.group_tables(group, report.ours_labels())}


def _cells(t: report.Table, row: int = 0) -> dict[str, str]:
    return dict(zip(t.head, t.rows[row]))


def test_route_table_sets_the_papers_shortest_distance_beside_the_gate_centre_one():
    t = _tables(_summary(route_keys=("centerline_km", "through_gates")))["Table VII"]
    cells = _cells(t)
    assert cells["shortest, gate centres (km) [none]"] == "13.76"
    assert cells["shortest, gate centres (km) [paper]"] == "13.8"
    assert cells["shortest through gates (km) [none]"] == "13.05"
    assert "shortest through gates (km) [paper]" not in cells  # the paper has none
    assert cells["actual (km) [paper]"] == "14.6" and cells["speed (kt) [paper]"] == "174.2"
    assert cells["through gates [none]"] == "4" and cells["aircraft (all trials)"] == "5"
    assert "lower bound" in t.caption


def test_summaries_without_the_newer_route_keys_render_them_as_not_available():
    cells = _cells(_tables(_summary())["Table VII"])
    assert cells["shortest, gate centres (km) [none]"] == "n/a"
    assert cells["through gates [none]"] == "n/a"
    assert cells["shortest through gates (km) [none]"] == "13.05"
    extras = _cells(_tables(_summary())["Table A1 (ours)"])
    assert extras["speed from spawn (kt)"] == "160.0" and extras["I% flight"] == "1.25"
    assert extras["175 kt ref. exits/min"] == "8.5" and extras["bound exits/min"] == "9.0"


def test_a_summary_from_before_the_traversal_metrics_is_read_in_todays_names():
    s = _summary(whole_flight=True)
    assert report.whole_flight_summary(s) and not report.whole_flight_summary(_summary())
    tables = _tables(s)
    main = _cells(tables["Table VI"])
    assert main["Avg. speed (kt) [none]"] == "n/a" and main["I% [none]"] == "n/a"
    assert main["C% [none]"] == "99.0"
    extras = _cells(tables["Table A1 (ours)"])
    assert extras["speed from spawn (kt)"] == "170.0" and extras["I% flight"] == "1.50"
    assert extras["I% exact flight"] == "2.00" and extras["I% exact"] == "n/a"
    assert extras["175 kt ref. exits/min"] == "9.0" and extras["bound exits/min"] == "n/a"
    routes = _cells(tables["Table VII"])
    assert routes["shortest, gate centres (km) [none]"] == "13.05"
    assert routes["shortest through gates (km) [none]"] == "n/a"
    md = report.render(report.group_runs([(Path("run"), s)]), "md")
    assert f"> Filter none: {report.WHOLE_FLIGHT_NOTE}" in md
    assert report.WHOLE_FLIGHT_NOTE not in report.render(
        report.group_runs([(Path("run"), _summary())]), "md"
    )


def test_reproduction_doc_route_rows_have_the_reports_columns():
    s = _summary(route_keys=("centerline_km", "through_gates"))
    src = reproduction_doc.Source(Path("run"), "ours", {}, {("combined", False, "none"): s}, None)
    rows = reproduction_doc.route_rows([src], 40, ["none"], "")
    assert len(reproduction_doc.ROUTE_HEAD) == len(rows[0])
    by = {r[1]: dict(zip(reproduction_doc.ROUTE_HEAD, r)) for r in rows if r[0] == "R1"}
    assert by["paper"]["shortest, gate centres (km)"] == "13.8"
    assert by["paper"]["shortest through gates (km)"] == "--"
    assert by["ours"]["shortest, gate centres (km)"] == "13.76"
    assert by["ours"]["shortest through gates (km)"] == "13.05"
    assert by["ours"]["through gates"] == "4"
    old = reproduction_doc.Source(
        Path("old"), "old", {}, {("combined", False, "none"): _summary(whole_flight=True)}, None
    )
    (row,) = reproduction_doc.route_rows([old], 40, ["none"], None)
    cells = dict(zip(reproduction_doc.ROUTE_HEAD, row))
    assert cells["shortest, gate centres (km)"] == "13.05"
    assert cells["shortest through gates (km)"] == "n/a"
    assert not reproduction_doc.identical_trials(_summary(whole_flight=True), 40)


def test_throughput_figure_draws_the_bound_and_labels_the_reference(tiny_run):
    from experiments.plots import _plt, _throughput_panel
    from experiments.trials import TrialSpec, env_config, load_episode
    from layered_atm.network import load_network

    rec, spec = load_episode(sorted((tiny_run / "episodes").glob("*.npz"))[0])
    plt = _plt()
    fig, (rate_ax, exits_ax) = plt.subplots(2, 1)
    _throughput_panel(
        rate_ax, exits_ax, load_network(spec["scenario"]), rec, env_config(TrialSpec(**spec)), "t"
    )
    labels = [t.get_text() for ax in (rate_ax, exits_ax) for t in ax.get_legend().get_texts()]
    assert "free-flow reference (175 kt, not a bound)" in labels
    assert not any("upper bound" in s for s in labels)
    exits, bound = (line.get_ydata() for line in exits_ax.get_lines())
    assert exits[-1] == (rec.finish_step >= 0).sum() and np.all(exits <= bound)
    plt.close(fig)


def test_free_flight_gives_both_route_lengths_and_both_speeds():
    from experiments.free_flight import free_flight
    from layered_atm.config import DynamicsConfig
    from layered_atm.network import load_network

    rows = free_flight(load_network("merge"), DynamicsConfig.from_profile("authors_code"))
    for r in rows:
        assert r["shortest_km"] < r["centerline_km"]
        assert r["avg_speed_from_spawn_kt"] < r["avg_speed_kt"] <= 175.0 + 1e-6
        assert r["completion_pct"] == 100.0 and np.isfinite(r["travel_time_s"])


def test_reproduction_doc_names_the_folders_with_whole_flight_metrics():
    setting = {
        "controller": "rule",
        "policy": None,
        "dynamics": "authors_code",
        "spawn": "queue",
        "traffic": "stochastic",
        "route_assignment": None,
        "seed": 0,
    }

    def doc(s: dict) -> str:
        src = reproduction_doc.Source(
            Path("run"), "ours", setting, {("combined", False, "none"): s}, None
        )
        return reproduction_doc.render([src], Path("d.md"))

    old = doc(_summary(whole_flight=True))
    assert "> **Older metrics:** `run` was " + report.WHOLE_FLIGHT_NOTE in old
    table = old.split("**Table VI:**")[1].split("**Table")[0]
    assert "| 40 | ours | none | 1 | 99.0 | 100.0 | n/a | n/a |" in table
    assert "**Older metrics:**" not in doc(_summary())


def test_runs_with_another_spawn_look_ahead_are_not_put_side_by_side():
    from experiments.report import group_key, group_title

    base = {"scenario": "merge", "controller": "marl", "dynamics": "paper", "spawn": "metered"}
    look = {**base, "spawn_lookahead_s": 20.0}
    default = {**base, "spawn_lookahead_s": SPAWN_LOOKAHEAD_S}
    assert group_key(base) == group_key({**base, "spawn_lookahead_s": 0.0})
    assert len({group_key(base), group_key(look), group_key(default)}) == 3
    assert "spawn metered (look-ahead 20 s)," in group_title(look, {})
    # a summary without the field flew the distance check alone
    assert "spawn metered (look-ahead 0 s)," in group_title(base, {})
    assert "spawn metered," in group_title(default, {})
