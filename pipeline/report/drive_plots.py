"""Plots of a drive for people: the model's inputs and targets over time, and camera frames."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import polars as pl


def plot_drive(timeline: pl.DataFrame, path: Path, *, title: str, noise_floor: dict | None = None) -> Path:
    """Speed, steering angle, throttle/brake and steering torque of a timeline over time (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = timeline["t_s"].to_numpy()
    fig, ax = plt.subplots(4, 1, figsize=(11, 8), sharex=True)
    ax[0].plot(t, timeline["speed_mps"].to_numpy() * 3.6, lw=0.9)
    ax[0].set_ylabel("speed (km/h)")
    ax[1].plot(t, np.degrees(timeline["steer_rad"].to_numpy()), lw=0.9, color="tab:purple")
    ax[1].set_ylabel("steering wheel (deg)\n+ = left")
    ax[2].plot(t, timeline["throttle"].to_numpy(), lw=0.9, color="tab:green", label="throttle")
    ax[2].plot(t, timeline["brake"].to_numpy(), lw=0.9, color="tab:red", label="brake")
    ax[2].set_ylabel("pedal [0, 1]")
    ax[2].legend(loc="upper right", fontsize=8)
    ax[3].plot(t, timeline["torque"].to_numpy(), lw=0.9, color="tab:orange")
    ax[3].set_ylabel("steering torque\n[-1, 1]")
    ax[3].set_xlabel("time from drive start (s)")
    if noise_floor:
        floor = ", ".join(f"{k} {v:.4f}" for k, v in noise_floor.items())
        title = f"{title}\ndriver noise RMS (the floor no model can beat): {floor}"
    fig.suptitle(title, fontsize=10)
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def save_frame_png(frame_bgr: np.ndarray, path: Path, *, scale: int = 1) -> Path:
    """One camera frame (BGR uint8) as a PNG, optionally enlarged by an integer factor (nearest)."""
    import cv2

    img = frame_bgr if scale == 1 else cv2.resize(frame_bgr, None, fx=scale, fy=scale,
                                                  interpolation=cv2.INTER_NEAREST)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"{path}: could not write PNG")
    return path
