"""Figures of the closed loop (pipeline.evaluate.closed_loop): every run's driven path over the human's and
its cross-track error (`plot_paths`), and one figure per route of the chosen runs (`plot_route`): the path
over the road (lane edges), speed against the reference, and the commands (pedals, torque).

Written atomically (pipeline.core.atomic.write_atomic); matplotlib's Agg backend, no display needed.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

# a run and its route (pipeline.evaluate.closed_loop's ClosedLoopResult, Route), typed loosely here: the
# closed loop imports this module, so importing it back, even for type checking, would be a cycle
ClosedLoopResult = Route = Any


def _lane_edges(ax: Any, route: Route) -> None:
    """Dashed lane edges of the route's road (where it has one) up to just past the human's end."""
    if route.road is None:
        return
    r = route.road
    sel = (r.s_m >= 0) & (r.s_m <= r.project(route.x_m[-1], route.y_m[-1])["s_m"][0] + 20.0)
    nx, ny = -np.sin(r.heading_rad[sel]), np.cos(r.heading_rad[sel])
    half = 0.5 * r.lane_width_m[sel]
    for sign in (-1.0, 1.0):
        ax.plot(r.x_m[sel] + sign * half * nx, r.y_m[sel] + sign * half * ny, color="0.3", lw=0.6,
                ls="--", zorder=0)


def _save(fig: Any, path_png: str | os.PathLike[str]) -> Path:
    import matplotlib.pyplot as plt

    from pipeline.core.atomic import write_atomic

    out = Path(path_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, lambda tmp: fig.savefig(tmp, format="png", dpi=110, metadata={"Software": None}))
    plt.close(fig)
    return out


def plot_paths(results: Mapping[str, ClosedLoopResult], route: Route,
               path_png: str | os.PathLike[str]) -> Path:
    """The driven paths over the human's reference (top; lane edges where the route has a road) and each
    run's cross-track error along the route (bottom); failures marked with an x where they happened.
    Written atomically (pipeline.core.atomic.write_atomic)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_p, ax_e) = plt.subplots(2, 1, figsize=(10.0, 7.5), gridspec_kw={"height_ratios": [2, 1]})
    ax_p.plot(route.x_m, route.y_m, color="0.6", lw=4.0, alpha=0.6, label="human (reference)", zorder=1)
    _lane_edges(ax_p, route)
    runs = [(k, r) for k, r in results.items() if not k.startswith("human")]
    cmap = plt.get_cmap("tab10" if len(runs) <= 10 else "tab20")
    for j, (key, res) in enumerate(runs):
        colour = cmap(j % cmap.N)
        ax_p.plot(res.x_m, res.y_m, lw=1.0, color=colour,
                  label=key + ("" if res.completed else f" (failed: {res.fail_reason})"))
        ax_e.plot(res.s_m, res.cross_track_m, lw=0.8, color=colour, label=key)
        if not res.completed and len(res.t_s):
            ax_p.plot(res.x_m[-1], res.y_m[-1], "x", ms=10, mew=2, color=colour)
            ax_e.plot(res.s_m[-1], res.cross_track_m[-1], "x", ms=8, mew=2, color=colour)
    ax_p.set_xlabel("x (m, east)")
    ax_p.set_ylabel("y (m, north)")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.set_title(f"closed loop on {route.name}: driven paths over the human's")
    ax_p.legend(fontsize=7, loc="best")
    ax_e.axhline(0.0, color="0.6", lw=1.0)
    ax_e.set_xlabel("arc length along the human's path (m)")
    ax_e.set_ylabel("cross-track error (m, + left)")
    fig.tight_layout()
    return _save(fig, path_png)


def plot_route(results: Mapping[str, ClosedLoopResult], route: Route,
               path_png: str | os.PathLike[str]) -> Path:
    """One route's figure of the chosen runs: the path over the road (top), speed against time with the
    human's (time-indexed reference) and each run's speed command (middle), and the commands: throttle
    minus brake (solid) and torque (dotted), normalised (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_p, ax_v, ax_u) = plt.subplots(3, 1, figsize=(10.0, 11.0),
                                           gridspec_kw={"height_ratios": [2.2, 1, 1]})
    ax_p.plot(route.x_m, route.y_m, color="0.6", lw=4.0, alpha=0.6, label="human", zorder=1)
    _lane_edges(ax_p, route)
    ax_v.plot(route.t_s, route.speed_mps, color="0.5", lw=2.5, alpha=0.7, label="human (reference)")
    cmap = plt.get_cmap("tab10")
    runs = [(k, r) for k, r in results.items() if not k.startswith("human")]
    for j, (key, res) in enumerate(runs):
        c = cmap(j % cmap.N)
        tag = key + ("" if res.completed else f" (failed: {res.fail_reason})")
        ax_p.plot(res.x_m, res.y_m, lw=1.0, color=c, label=tag)
        ax_v.plot(res.t_s, res.speed_mps, lw=1.0, color=c, label=key)
        ax_v.plot(res.t_s, res.v_cmd_mps, lw=0.6, ls=":", color=c)
        ax_u.plot(res.t_s, res.throttle - res.brake, lw=0.8, color=c, label=f"{key} throttle - brake")
        ax_u.plot(res.t_s, res.torque, lw=0.6, ls=":", color=c)
    ax_p.set_xlabel("x (m, east)")
    ax_p.set_ylabel("y (m, north)")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.set_title(f"closed loop on {route.name}: path over the road, speed, commands")
    ax_p.legend(fontsize=7, loc="best")
    ax_v.set_xlabel("t (s)")
    ax_v.set_ylabel("speed (m/s); dotted: command")
    ax_v.legend(fontsize=7, loc="best")
    ax_u.axhline(0.0, color="0.6", lw=0.8)
    ax_u.set_xlabel("t (s)")
    ax_u.set_ylabel("throttle - brake; dotted: torque")
    fig.tight_layout()
    return _save(fig, path_png)
