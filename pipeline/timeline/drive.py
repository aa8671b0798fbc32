"""One drive through the `timeline` stage: decoded messages, camera frame times and GNSS resampled onto one
uniform clock (part.parquet), with a report the data-quality stage collects."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.core.atomic import write_json
from pipeline.core.startup import lazy_import
from pipeline.vehicle.signal_map import Vehicle

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

TIMELINE_REPORT = "timeline_report.json"


def read_channels(decoded_dir: Path,
                  vehicle: Vehicle) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], list[str]]:
    """Each mapped channel's (t_ns, decoded values) from per-message Parquet; and the channels not found."""
    channels: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    missing: list[str] = []
    for (bus, message), chans in vehicle.channels_by_message().items():
        path = Path(decoded_dir) / f"{message}.parquet"
        if not path.exists():
            missing.extend(c.name for c in chans)
            continue
        df = pl.read_parquet(path, columns=["t_ns", "bus", *sorted({c.signal for c in chans})])
        if bus is not None:
            df = df.filter(pl.col("bus") == bus)
        for c in chans:
            if df.height == 0:
                missing.append(c.name)
                continue
            channels[c.name] = (df["t_ns"].to_numpy(), df[c.signal].cast(pl.Float64).to_numpy())
    return channels, missing


def read_pose(gnss_csv: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(t_ns, x_m, y_m, yaw_rad) from a drive's gnss.csv, or None if the drive has none."""
    if not Path(gnss_csv).exists():
        return None
    g = pl.read_csv(gnss_csv, schema_overrides={"t_ns": pl.Int64})
    need = {"t_ns", "x_m", "y_m", "heading_rad"}
    if not need <= set(g.columns):
        raise ValueError(f"{gnss_csv}: expected columns {sorted(need)}, found {g.columns}")
    return (g["t_ns"].to_numpy(), g["x_m"].to_numpy(), g["y_m"].to_numpy(), g["heading_rad"].to_numpy())


def timeline_drive(decoded_dir: Path, raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, rate_hz: float,
                   frame_tol_s: float, pose_stale_s: float, drive: str) -> dict:
    """Decoded messages + camera frame times + GNSS -> out_dir/part.parquet on a uniform clock (+ report)."""
    from pipeline.timeline.resample import build_timeline, write_timeline
    from pipeline.video.frame_store import read_frame_index

    channels, missing = read_channels(decoded_dir, vehicle)
    required_missing = [n for n in missing if vehicle.channels[n].required]
    if required_missing:
        raise ValueError(f"drive {drive}: required channel(s) {required_missing} have no frames in "
                         f"{decoded_dir} (is the log from a {vehicle.name}? check `n2c inspect`)")
    frames_csv = Path(raw_dir) / "front.frames.csv"
    frames = read_frame_index(frames_csv) if frames_csv.exists() else None
    df, rep = build_timeline(
        channels, vehicle, rate_hz=rate_hz,
        frames_t_ns=None if frames is None else frames["t_ns"].to_numpy(),
        frames_index=None if frames is None else frames["frame"].to_numpy(),
        frame_tol_ns=int(round(frame_tol_s * 1e9)),
        pose=read_pose(Path(raw_dir) / "gnss.csv"), pose_stale_s=pose_stale_s,
    )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_timeline(df, out_dir / "part.parquet", report=rep, vehicle=vehicle, metadata={"n2c.drive": drive})
    report = {"drive": drive, "rows": df.height, "missing_channels": missing, **rep.to_dict()}
    write_json(report, out_dir / TIMELINE_REPORT)
    return report
