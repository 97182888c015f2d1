import json

import pytest

from experiments.select_checkpoint import main, score_checkpoint

SMALL = dict(chains=1, merges=2, chain_agents=2, merge_agents=(2, 3), episode_s=40.0)


def test_score_is_the_mean_over_every_held_out_episode_and_repeats():
    r = score_checkpoint("default", **SMALL)
    assert list(r["groups"]) == ["chains_2", "merges_2", "merges_3"]
    assert r["episodes"] == 1 + 2 + 2
    g = r["groups"]
    for k in ("C", "S", "I", "score"):
        want = (g["chains_2"][k] + 2 * g["merges_2"][k] + 2 * g["merges_3"][k]) / 5
        assert r[k] == pytest.approx(want)
    for m in g.values():
        assert m["score"] == pytest.approx(m["S"] + m["C"] - 10 * m["I"])
    assert score_checkpoint("default", **SMALL) == r


def test_cli_ranks_best_first_and_writes_json(tmp_path, capsys):
    out = tmp_path / "ranking.json"
    args = [
        "--chains",
        "1",
        "--merges",
        "1",
        "--chain-agents",
        "2",
        "--merge-agents",
        "2",
        "--episode-s",
        "40",
    ]
    assert main(["default", "authors_code", *args, "--out", str(out)]) == 0
    ranking = json.loads(out.read_text())
    assert [r["score"] for r in ranking] == sorted((r["score"] for r in ranking), reverse=True)
    assert f"| 1 | `{ranking[0]['policy']}` |" in capsys.readouterr().out


def test_bad_counts_name_the_flag(capsys):
    assert main(["default", "--merges", "0"]) == 2
    assert "--merges=0 must be >= 1" in capsys.readouterr().err
    assert main(["/no/such.pt"]) == 2
    assert "does not exist" in capsys.readouterr().err
