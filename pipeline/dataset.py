"""One drive through the dataset stages: decode -> timeline (-> windows over a dataset's drives).

These are the functions the DVC stages call; each reads its inputs from directories given by the
caller (no hard-coded paths), writes its outputs atomically and returns a JSON-ready report that the
data-quality stage collects.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.vehicle.signal_map import Vehicle

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

DECODE_REPORT = "decode_report.json"
TIMELINE_REPORT = "timeline_report.json"
CAN_QUALITY = "can_quality.json"  # the CAN section of the data-quality report, made where the log is read


def write_json(obj: Any, path: Path) -> None:
    """Write JSON atomically (temp file, then rename), keys in insertion order, floats as written."""
    from pipeline.core.atomic import write_text_atomic

    write_text_atomic(json.dumps(obj, indent=2, default=_json_default) + "\n", path)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def vehicle_dbcs(vehicle: Vehicle):
    """The vehicle map's DBC per bus, loaded for the decoder (`pipeline.dbc.BusDbcs`)."""
    from pipeline.dbc import load_dbcs

    return load_dbcs([f"{bus}={path}" for bus, path in sorted(vehicle.bus_dbcs.items())])


def decode_drive(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log") -> dict:
    """Decode `raw_dir/can.log` by the vehicle's DBCs to `out_dir/<MESSAGE>.parquet` + decode_report.json."""
    from pipeline.ingest.decode_files import decode_files

    log = Path(raw_dir) / log_name
    if not log.exists():
        raise FileNotFoundError(f"{log}: no CAN log in this drive (expected {log_name})")
    out_dir = Path(out_dir)
    if out_dir.exists():
        shutil.rmtree(out_dir)  # a message that vanished from the DBC must not survive from an old run
    out_dir.mkdir(parents=True)
    dbcs = vehicle_dbcs(vehicle)
    outcome = decode_files([log], dbcs, out_dir, source=str(log))
    report = {
        "log": str(log),
        "vehicle": vehicle.name,
        "dbc_sha256": dbcs.sha256,
        "dbc_warnings": list(dbcs.warnings),
        "frames_read": outcome.frames,
        "parse": [r.to_dict() for r in outcome.reports],
        "decode": outcome.summary,
    }
    write_json(report, out_dir / DECODE_REPORT)
    return report


def can_quality_drive(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log") -> dict:
    """The CAN section of a drive's quality report (rates, gaps, counters, checksums against the DBC) ->
    out_dir/can_quality.json, so the quality stage reads decoded outputs only, never the raw drives."""
    from pipeline.dbc import decode_frames
    from pipeline.frames.read import read_frames
    from pipeline.quality import can_quality, stale_s_from_vehicle

    dbcs = vehicle_dbcs(vehicle)
    frames, report = read_frames(Path(raw_dir) / log_name)
    can = can_quality(frames, report, dbcs, stale_s_by_message=stale_s_from_vehicle(vehicle),
                      decoded=decode_frames(frames, dbcs))
    write_json(can, Path(out_dir) / CAN_QUALITY)
    return can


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


def windows_dataset(timeline_root: Path, out_dir: Path, *, length: int, stride: int,
                    test_drives: Sequence[str],
                    inputs: Sequence[str], targets: Sequence[str], meta: Mapping[str, Any] | None = None,
                    drives: Sequence[str] | None = None) -> dict:
    """A dataset's drives' timelines -> train/test windows split by drive, norm fitted on train only.

    `drives` names the drives to use (default: every drive=<id> under timeline_root); a drive no longer
    listed is left out even if an old timeline of it is still on disk."""
    from pipeline.timeline.channels import fit_norm
    from pipeline.windows import build_windows, select_drives, split_by_drive, write_windows

    parts = sorted(Path(timeline_root).glob("drive=*/part.parquet"))
    if drives is not None:
        found = {p.parent.name.removeprefix("drive="): p for p in parts}
        missing = [d for d in drives if d not in found]
        if missing:
            raise FileNotFoundError(f"{timeline_root}: no timeline for drive(s) {missing} "
                                    "(expected drive=<id>/part.parquet)")
        parts = [found[d] for d in sorted(drives)]
    if not parts:
        raise FileNotFoundError(f"no timelines under {timeline_root} (expected drive=<id>/part.parquet)")
    timelines = {p.parent.name.removeprefix("drive="): pl.read_parquet(p) for p in parts}
    train_ids, test_ids = split_by_drive(list(timelines), test_drives=list(test_drives))
    windows = build_windows(timelines, length=length, stride=stride, inputs=inputs, targets=targets)
    train, test = select_drives(windows, train_ids), select_drives(windows, test_ids)
    if train.height == 0 or test.height == 0:
        raise ValueError(f"{timeline_root}: {train.height} train / {test.height} test windows of "
                         f"length {length}; drives too short for this window length?")
    norm = fit_norm(train, inputs=inputs, targets=targets)
    write_windows(train, test, norm, out_dir, meta={"length": length, "stride": stride, **(meta or {})})
    return {"train_drives": train_ids, "test_drives": test_ids, "train_windows": train.height,
            "test_windows": test.height, "length": length, "stride": stride}
