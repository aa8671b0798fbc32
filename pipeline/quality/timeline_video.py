"""The timeline and video sections of the quality report, from the stages' own reports.

  timeline_quality(report)  from TimelineReport.to_dict(): coverage, segments, gaps per channel, missing
                            channels, clipped (out-of-range) values.
  video_quality(report)     from VideoReport.to_dict(): dropped, duplicated/out-of-order and surplus frames.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.quality.common import MAX_LISTED, jsonable

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work


def _merge_intervals(iv: np.ndarray) -> np.ndarray:
    """Union of closed intervals [[a, b], ...] as sorted disjoint intervals."""
    if iv.size == 0:
        return iv.reshape(0, 2)
    iv = iv[np.argsort(iv[:, 0], kind="stable")]
    ends = np.maximum.accumulate(iv[:, 1])
    new = np.concatenate(([True], iv[1:, 0] > ends[:-1]))
    idx = np.flatnonzero(new)
    return np.stack([iv[idx, 0], np.maximum.reduceat(ends, idx)], axis=1)


def _spans_from_timeline(timeline: pl.DataFrame) -> list[list[float]]:
    seg = (
        timeline.filter(pl.col("segment").is_not_null())
        .group_by("segment")
        .agg(pl.col("t_s").min().alias("a"), pl.col("t_s").max().alias("b"))
        .sort("segment")
    )
    return [[float(a), float(b)] for a, b in seg.select("a", "b").iter_rows()]


def _spans_from_gaps(report: Mapping[str, Any]) -> list[list[float]]:
    """Approximate valid spans (s from t0) from the required channels' sample gaps (report lists <= 100)."""
    t0 = report.get("t0_ns")
    grid_rows = int(report.get("grid_rows") or 0)
    if t0 is None or grid_rows == 0:
        return []
    period = int(report["period_ns"])
    end = t0 + (grid_rows - 1) * period
    bad: list[list[int]] = []
    for ch in report.get("channels", {}).values():
        if not ch.get("required"):
            continue
        if ch.get("first_ns") is None:
            return []
        if ch["first_ns"] > t0:
            bad.append([t0, ch["first_ns"] - 1])
        if ch["last_ns"] < end:
            bad.append([ch["last_ns"] + 1, end])
        stale = int(round(float(ch["stale_s"]) * 1e9)) if ch.get("rule") == "hold" else 0
        bad.extend(
            [a + stale + 1, b - 1] for a, b in ch.get("gap_positions_ns", []) if b - 1 >= a + stale + 1
        )
    invalid = _merge_intervals(np.asarray(bad, dtype=np.int64).reshape(-1, 2))
    spans, cur = [], t0
    for a, b in invalid.tolist():
        if a > cur:
            spans.append([cur, a - 1])
        cur = max(cur, b + 1)
    if cur <= end:
        spans.append([cur, end])
    return [[(a - t0) / 1e9, (b - t0) / 1e9] for a, b in spans]


def timeline_quality(report: Mapping[str, Any], timeline: pl.DataFrame | None = None) -> dict[str, Any]:
    """The timeline section from `TimelineReport.to_dict()`: coverage, segments, gaps, missing, clipped.

    With the timeline table itself (`t_s`, `segment` columns) the segment spans are exact; without it
    they are reconstructed from the required channels' sample gaps (`spans_source` says which).
    """
    period_s = float(report.get("period_ns") or 0) / 1e9
    grid_rows = int(report.get("grid_rows") or 0)
    rows = int(report.get("rows") or 0)
    lengths = [int(n) for n in report.get("segment_lengths", [])]
    lengths_s = [n * period_s for n in lengths]
    t0 = report.get("t0_ns")
    channels: dict[str, Any] = {}
    empty: list[str] = []
    for name, ch in report.get("channels", {}).items():
        if int(ch.get("samples") or 0) == 0:
            empty.append(name)
        channels[name] = {
            "required": bool(ch.get("required")),
            "rule": ch.get("rule"),
            "stale_s": ch.get("stale_s"),
            "samples": int(ch.get("samples") or 0),
            "coverage": ch.get("coverage"),
            "gaps": int(ch.get("gaps") or 0),
            "longest_gap_s": ch.get("longest_gap_s"),
            "out_of_order": int(ch.get("out_of_order") or 0),
            "duplicates": int(ch.get("duplicates") or 0),
            "non_finite": int(ch.get("non_finite") or 0),
            "first_gaps_s": [
                [(a - t0) / 1e9, (b - t0) / 1e9] for a, b in ch.get("gap_positions_ns", [])[:MAX_LISTED]
            ]
            if t0 is not None
            else [],
        }
    if timeline is not None and {"t_s", "segment"} <= set(timeline.columns):
        spans, source = _spans_from_timeline(timeline), "timeline"
    else:
        spans, source = _spans_from_gaps(report), "channel gaps (approximate)"
    clipped = {k: int(v) for k, v in report.get("clipped", {}).items()}
    frame_rows = int(report.get("frame_rows_matched") or 0)
    return jsonable(
        {
            "rate_hz": report.get("rate_hz"),
            "period_s": period_s,
            "t0_ns": t0,
            "grid_rows": grid_rows,
            "rows": rows,
            "invalid_rows": int(report.get("invalid_rows") or 0),
            "duration_s": grid_rows * period_s,
            "coverage": rows / grid_rows if grid_rows else 0.0,
            "segments": {
                "count": int(report.get("segments") or 0),
                "lengths_rows": lengths,
                "shortest_s": min(lengths_s) if lengths_s else None,
                "median_s": float(np.median(lengths_s)) if lengths_s else None,
                "longest_s": max(lengths_s) if lengths_s else None,
                "total_s": sum(lengths_s),
                "spans_s": spans,
                "spans_source": source,
            },
            "channels": channels,
            "channel_gaps": sum(c["gaps"] for c in channels.values()),
            "missing_channels": list(report.get("missing_channels", [])),
            "empty_channels": empty,
            "ignored_channels": list(report.get("ignored_channels", [])),
            "clipped": clipped,
            "clipped_total": sum(clipped.values()),
            "camera": {
                "frames_given": int(report.get("frames_given") or 0),
                "frames_used": int(report.get("frames_used") or 0),
                "rows_with_frame": frame_rows,
                "rows_without_frame": rows - frame_rows if report.get("frames_given") else None,
            },
            "pose_coverage": report.get("pose_coverage"),
            "notes": list(report.get("notes", [])),
        }
    )


# --------------------------------------------------------------------------------------------------
# video


def video_quality(report: Mapping[str, Any]) -> dict[str, Any]:
    """The video section from `VideoReport.to_dict()`: decoded vs expected, dropped ranges, out-of-order.

    `out_of_order` counts frames whose presentation index was not after the previous one (a duplicated
    or reordered timestamp); `beyond_expected` frames decoded past the expected count.
    """
    expected = report.get("frames_expected")
    decoded = int(report.get("frames_decoded") or 0)
    ranges = [[int(a), int(b)] for a, b in report.get("dropped_ranges", [])]
    dropped = report.get("dropped")
    dropped = len(dropped) if isinstance(dropped, list) else int(dropped or 0)
    return jsonable(
        {
            "path": report.get("path"),
            "opened": bool(report.get("opened")),
            "frames_decoded": decoded,
            "frames_expected": expected,
            "container_frames": report.get("container_frames"),
            "fps": report.get("fps"),
            "size": [report.get("width"), report.get("height")],
            "dropped": dropped,
            "dropped_ranges": ranges,
            "duplicated_or_out_of_order": int(report.get("out_of_order") or 0),
            "beyond_expected": int(report.get("beyond_expected") or 0),
            "decoded_fraction": decoded / expected if expected else None,
            "notes": list(report.get("notes", [])),
        }
    )
