"""Training curve of a ``layered-atm train`` run, drawn from its ``progress.csv``.

Panels against environment steps: the training episode return (under the
curriculum's weights at the time), C% and S% on the training episodes and on the two
validation sets (dense and plain single corridor), I%, the curriculum's separation
and collision weights, the zero-shot C% and S% on held-out junction chains (runs with
``select_by: transfer``), and (for runs that log them) each reward term as trained on,
per aircraft-step (``reward/<term>``), so the curriculum can be read off the plot.

    python -m experiments.training_curve RUN_DIR [--out RUN_DIR/training_curve.png]
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from layered_atm.validation import ConfigError

COLUMNS = (
    "env_steps",
    "episode_return",
    "train_C",
    "train_S",
    "train_I",
    "val_C",
    "val_S",
    "val_I",
    "val_paper_C",
    "val_paper_S",
    "val_paper_I",
    "w_separation",
    "w_collision",
)


def read_progress(path: Path) -> dict[str, np.ndarray]:
    """Columns of ``progress.csv`` as float arrays (NaN where a row has no value)."""
    if not path.is_file():
        raise ConfigError(f"{str(path)!r}: no progress.csv (is this a training run folder?)")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ConfigError(f"{str(path)!r} has no rows yet")
    missing = [c for c in COLUMNS if c not in rows[0]]
    if missing:
        raise ConfigError(f"{str(path)!r} lacks the columns {missing}")
    extra = [c for c in rows[0] if c.startswith("reward/") or c.startswith("val_transfer_")]
    return {
        c: np.array([float(r[c]) if r[c] not in ("", None) else np.nan for r in rows])
        for c in (*COLUMNS, *extra)
    }


def plot_training_curve(progress_csv: Path, out: Path, title: str) -> None:
    """Write the figure of one run to ``out`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = read_progress(progress_csv)
    x = d["env_steps"] / 1e6
    val = np.isfinite(d["val_C"])
    terms = [c for c in d if c.startswith("reward/")]
    fig = plt.figure(figsize=(11, 11 if terms else 7.5))
    grid = fig.add_gridspec(3 if terms else 2, 2)
    axs = np.array([[fig.add_subplot(grid[i, j]) for j in range(2)] for i in range(2)])
    ax = axs[0, 0]
    ax.plot(x, d["episode_return"], label="train episode return (curriculum weights)")
    ax.set_ylabel("return per aircraft")
    ax = axs[0, 1]
    ax.plot(x, d["train_C"], alpha=0.5, label="train C%")
    ax.plot(x, d["train_S"], alpha=0.5, label="train S%")
    for key, label in (
        ("val_C", "val dense C%"),
        ("val_S", "val dense S%"),
        ("val_paper_C", "val plain C%"),
        ("val_paper_S", "val plain S%"),
    ):
        ax.plot(x[val], d[key][val], ".-", label=label)
    for key, label in (
        ("val_transfer_C", "val junction chains C%"),
        ("val_transfer_S", "val junction chains S%"),
    ):
        if key in d and np.isfinite(d[key]).any():
            ok = np.isfinite(d[key])
            ax.plot(x[ok], d[key][ok], "s-", ms=3, label=label)
    ax.set_ylabel("%")
    ax = axs[1, 0]
    ax.plot(x, d["train_I"], alpha=0.5, label="train I%")
    ax.plot(x[val], d["val_I"][val], ".-", label="val dense I%")
    ax.plot(x[val], d["val_paper_I"][val], ".-", label="val plain I%")
    ax.set_ylabel("I% (loss of separation time share)")
    ax = axs[1, 1]
    ax.plot(x, d["w_separation"], label="separation weight")
    ax.plot(x, d["w_collision"], label="collision weight")
    ax.set_ylabel("curriculum weight")
    panels = list(axs.ravel())
    if terms:
        ax = fig.add_subplot(grid[2, :])
        ax.set_prop_cycle(color=plt.cm.tab20(np.linspace(0.0, 1.0, 20))[: len(terms)])
        for key in terms:
            ax.plot(x, d[key], label=key, lw=1)
        ax.set_ylabel("weighted reward per aircraft-step")
        ax.legend(fontsize=7, ncol=4)
        panels.append(ax)
    for ax in panels:
        ax.set_xlabel("environment steps (M)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    tmp.replace(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="draw the training curve of a training run")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--title", default="graph MAPPO training (single corridor, 5 aircraft)")
    args = ap.parse_args(argv)
    try:
        plot_training_curve(
            args.run_dir / "progress.csv",
            args.out or args.run_dir / "training_curve.png",
            args.title,
        )
    except ConfigError as exc:
        print(f"training_curve: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
