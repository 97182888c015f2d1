import csv

from experiments.training_curve import COLUMNS, main


def test_curve_is_drawn_from_progress_csv(tmp_path):
    with (tmp_path / "progress.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["update", *COLUMNS, "reward/goal"])
        w.writeheader()
        for u in range(1, 5):
            row = {c: float(u) for c in COLUMNS}
            if u % 2:  # validation only every other update
                for c in COLUMNS:
                    if c.startswith("val_"):
                        row[c] = ""
            w.writerow({"update": u, **row, "reward/goal": 0.1 * u})
    assert main([str(tmp_path), "--out", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    # the reward terms get a panel of their own: the figure is taller than without them
    from PIL import Image

    from experiments.training_curve import read_progress

    assert "reward/goal" in read_progress(tmp_path / "progress.csv")
    h_terms = Image.open(tmp_path / "c.png").size[1]
    with (tmp_path / "progress.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["update", *COLUMNS])
        w.writeheader()
        w.writerow({"update": 1, **{c: 1.0 for c in COLUMNS}})
    assert main([str(tmp_path), "--out", str(tmp_path / "d.png")]) == 0
    assert Image.open(tmp_path / "d.png").size[1] < h_terms


def test_missing_run_is_a_clear_error(tmp_path, capsys):
    assert main([str(tmp_path / "nope")]) == 2
    assert "no progress.csv" in capsys.readouterr().err
