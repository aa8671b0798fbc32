"""The paper's four tracker + controller pairs (Tables I-II: PP+NN, PP+PID, MPC+NN, MPC+PID) on a recorded
drive, open loop: the path tracker follows the human's own trajectory from each recorded pose, its
commands (v_cmd, steering-wheel angle from omega) go to the controller, whose throttle / brake / torque
are compared with the human's.

NN: the tracker's (v_cmd, steer_cmd) are the net's (speed_mps, steer_rad) inputs, one causal sequence
per run from the zero state (pipeline.control.n2c_controller.run_sequence, as pipeline.evaluate.predict does).
PID: setpoints are the tracker's commands, measured values the recorded speed and steering angle.
Rows: every row of the usable runs of pipeline.control.pure_pursuit.TRACK_COLUMNS (pose, speed,
steering finite); columns as evaluate.predict (t_ns, segment, t_run_s, <target>, <target>_pred) plus the
tracker's v_cmd_mps, omega_cmd_radps, steer_cmd_rad, so pipeline.evaluate.metrics.error_metrics works on it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import polars as pl

from pipeline.control.path import VehicleGeometry
from pipeline.control.pid import (
    LateralPID,
    LongitudinalPID,
    PIDGains,
    TuneResult,
    run_pid,
    tune_lateral,
    tune_longitudinal,
)
from pipeline.control.pure_pursuit import TRACK_COLUMNS, PurePursuit, track_recorded

TARGETS: tuple[str, ...] = ("throttle", "brake", "torque")
TRACKERS: tuple[str, ...] = ("pp", "mpc")
CONTROLLERS: tuple[str, ...] = ("nn", "pid")
NN_INPUTS: dict[str, str] = {"speed_mps": "v_cmd_mps", "steer_rad": "steer_cmd_rad"}


def make_tracker(name: str, geometry: VehicleGeometry | None = None,
                 params: Mapping[str, Any] | None = None) -> Any:
    """A fresh tracker: "pp" (PurePursuit(wheelbase, **params)) or "mpc" (MPCPathFollower(geometry, ...))."""
    geometry = geometry or VehicleGeometry()
    params = dict(params or {})
    if name == "pp":
        return PurePursuit(geometry.wheelbase_m, **params)
    if name == "mpc":
        from pipeline.control.mpc import MPCPathFollower

        return MPCPathFollower(geometry, **params)
    raise ValueError(f"unknown tracker {name!r}; known: {', '.join(TRACKERS)}")


def _runs(timeline: pl.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    from pipeline.timeline.runs import usable_runs

    starts, lengths = usable_runs(timeline, TRACK_COLUMNS)
    keep = lengths >= 2
    return starts[keep], lengths[keep]


def _dt_s(timeline: pl.DataFrame) -> float:
    dt = np.diff(timeline["t_ns"].to_numpy())
    return float(dt[dt > 0].min()) / 1e9 if (dt > 0).any() else 0.02


def tracker_commands(timeline: pl.DataFrame, tracker: str, geometry: VehicleGeometry,
                     tracker_params: Mapping[str, Any] | None
                     ) -> tuple[pl.DataFrame, pl.DataFrame, list[tuple[int, int]]]:
    """Tracker commands on the usable runs, the timeline rows they belong to, and the (start, length) of
    each run within them."""
    starts, lengths = _runs(timeline)
    cmds = track_recorded(timeline, make_tracker(tracker, geometry, tracker_params), geometry,
                          runs=(starts, lengths))
    idx = np.concatenate([np.arange(s, s + n) for s, n in zip(starts, lengths, strict=True)]
                         or [np.empty(0, np.int64)])
    pos = np.r_[0, np.cumsum(lengths)[:-1]] if len(lengths) else np.empty(0, np.int64)
    return cmds, timeline.select(pl.all().gather(idx)), list(zip(pos.tolist(), lengths.tolist(), strict=True))


def training_runs(train_timelines: Sequence[pl.DataFrame], *, tracker: str = "pp",
                  geometry: VehicleGeometry | None = None,
                  tracker_params: Mapping[str, Any] | None = None) -> tuple[list[dict], list[dict]]:
    """(longitudinal runs, lateral runs) for tune_longitudinal / tune_lateral: the tracker's commands as
    setpoints, the recorded speed / steering angle as measured values, the human's pedals / torque."""
    geometry = geometry or VehicleGeometry()
    lon, lat = [], []
    for tl in train_timelines:
        cmds, rows, runs = tracker_commands(tl, tracker, geometry, tracker_params)
        dt = _dt_s(tl)
        for p, n in runs:
            c, r = cmds.slice(p, n), rows.slice(p, n)
            col = {k: r[k].cast(pl.Float64).to_numpy() for k in ("speed_mps", "steer_rad", *TARGETS)}
            lon.append({"setpoint": c["v_cmd_mps"].to_numpy(), "measured": col["speed_mps"],
                        "throttle": col["throttle"], "brake": col["brake"], "dt_s": dt})
            lat.append({"setpoint": c["steer_cmd_rad"].to_numpy(), "measured": col["steer_rad"],
                        "torque": col["torque"], "dt_s": dt})
    return lon, lat


def tune_gains(train_timelines: Sequence[pl.DataFrame], *, tracker: str = "pp",
               geometry: VehicleGeometry | None = None, tracker_params: Mapping[str, Any] | None = None,
               deadband: float = 0.02) -> dict[str, TuneResult]:
    """{"longitudinal", "lateral"}: PID gains fitted OPEN LOOP on TRAINING drives behind `tracker`
    (pipeline.control.pid's least-squares procedure), for the paper's open-loop tables
    (pair_predictions(gains=...)); the closed loop tunes its own (pipeline.evaluate.closed_loop_tune)."""
    lon, lat = training_runs(train_timelines, tracker=tracker, geometry=geometry,
                             tracker_params=tracker_params)
    return {"longitudinal": tune_longitudinal(lon, deadband=deadband), "lateral": tune_lateral(lat)}


def _gains(gains: Mapping[str, Any] | None, key: str) -> PIDGains:
    if gains is None or key not in gains:
        raise ValueError(f"controller 'pid' needs gains[{key!r}] (PIDGains or TuneResult; see tune_gains)")
    g = gains[key]
    g = g.gains if isinstance(g, TuneResult) else g
    return g if isinstance(g, PIDGains) else PIDGains(**dict(g))


def pair_predictions(timeline: pl.DataFrame, *, tracker: str = "pp", controller: str = "nn",
                     model: Any = None, gains: Mapping[str, Any] | None = None,
                     geometry: VehicleGeometry | None = None, tracker_params: Mapping[str, Any] | None = None,
                     deadband: float = 0.02, commands: tuple | None = None) -> pl.DataFrame:
    """One pair on one drive -> DataFrame(t_ns, segment, t_run_s, throttle, brake, torque (the human's),
    throttle_pred, brake_pred, torque_pred, v_cmd_mps, omega_cmd_radps, steer_cmd_rad).

    `commands`: this drive's `tracker_commands(...)` computed once for several controllers."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; known: {', '.join(CONTROLLERS)}")
    geometry = geometry or VehicleGeometry()
    cmds, rows, runs = commands or tracker_commands(timeline, tracker, geometry, tracker_params)
    pred = np.full((cmds.height, len(TARGETS)), np.nan)
    if controller == "nn":
        if model is None:
            raise ValueError("controller 'nn' needs model (a pipeline.models LoadedModel)")
        from pipeline.control.n2c_controller import run_sequence

        inputs, targets = list(model.meta["inputs"]), list(model.meta["targets"])
        unknown = [n for n in inputs if n not in NN_INPUTS]
        if unknown or sorted(targets) != sorted(TARGETS):
            raise ValueError(f"the pairs feed {sorted(NN_INPUTS)} -> {list(TARGETS)}; the model takes "
                             f"{inputs} -> {targets}")
        X = cmds.select(pl.col(NN_INPUTS[n]) for n in inputs).to_numpy()
        order = [targets.index(t) for t in TARGETS]
        for p, n in runs:
            pred[p:p + n] = run_sequence(model, X[p:p + n])[:, order]
    else:
        lon = LongitudinalPID(_gains(gains, "longitudinal"), deadband=deadband)
        lat = LateralPID(_gains(gains, "lateral"))
        dt = _dt_s(timeline)
        v_sp, s_sp = cmds["v_cmd_mps"].to_numpy(), cmds["steer_cmd_rad"].to_numpy()
        v_m = rows["speed_mps"].cast(pl.Float64).to_numpy()
        s_m = rows["steer_rad"].cast(pl.Float64).to_numpy()
        for p, n in runs:
            pred[p:p + n, :2] = run_pid(lon, v_sp[p:p + n], v_m[p:p + n], dt)
            pred[p:p + n, 2] = run_pid(lat, s_sp[p:p + n], s_m[p:p + n], dt)
    out: dict[str, Any] = {c: cmds[c] for c in ("t_ns", "segment", "t_run_s")}
    for j, name in enumerate(TARGETS):
        recorded = rows[name].cast(pl.Float64) if name in rows.columns else pl.Series(np.full(cmds.height,
                                                                                               np.nan))
        out[name] = recorded.alias(name)
        out[f"{name}_pred"] = pl.Series(f"{name}_pred", pred[:, j])
    for c in ("v_cmd_mps", "omega_cmd_radps", "steer_cmd_rad"):
        out[c] = cmds[c]
    return pl.DataFrame(out)
