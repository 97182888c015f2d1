"""Matplotlib rendering of one episode of the simulator into an RGB array."""

from __future__ import annotations

from typing import Any

import numpy as np

from layered_atm.network import Network
from layered_atm.units import M_TO_KM, MPS_TO_KT


def _matplotlib() -> tuple[Any, Any]:  # noqa: ANN401
    """``(Figure, FigureCanvasAgg)``, imported on first use: the one place the simulator
    touches matplotlib (only ``render_mode="rgb_array"`` needs it)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    return Figure, FigureCanvasAgg


def render_frame(
    network: Network,
    sim: Any,
    env_index: int = 0,  # noqa: ANN401
    size_px: int = 480,
) -> np.ndarray:
    """Draw corridors (as drawn this episode), aircraft coloured by speed, and headings."""
    Figure, FigureCanvasAgg = _matplotlib()
    fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    ax = fig.add_subplot(111)
    e = env_index
    entry, axis = sim.c_entry[e] * M_TO_KM, sim.c_axis[e]
    length, width = sim.c_length[e] * M_TO_KM, sim.c_width[e] * M_TO_KM
    for c in range(entry.shape[0]):
        u = axis[c]
        n = np.array([-u[1], u[0]]) * width[c] / 2
        p0, p1 = entry[c], entry[c] + u * length[c]
        poly = np.array([p0 + n, p1 + n, p1 - n, p0 - n, p0 + n])
        ax.plot(poly[:, 0], poly[:, 1], color="0.4", lw=0.8)
    st = sim.state[e]
    act = sim.active[e]
    if act.any():
        sc = ax.scatter(
            st[act, 0] * M_TO_KM,
            st[act, 1] * M_TO_KM,
            c=st[act, 3] * MPS_TO_KT,
            cmap="viridis_r",
            vmin=60,
            vmax=175,
            s=14,
            zorder=3,
        )
        ax.quiver(
            st[act, 0] * M_TO_KM,
            st[act, 1] * M_TO_KM,
            np.cos(st[act, 2]),
            np.sin(st[act, 2]),
            angles="xy",
            scale=30,
            width=0.004,
            zorder=3,
        )
        fig.colorbar(sc, ax=ax, label="speed (kt)", fraction=0.046)
    ax.set_aspect("equal")
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.set_title(f"{network.name}  t = {int(sim.t[e] * sim.config.dynamics.dt_s)} s")
    fig.tight_layout()
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    buf = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return buf
