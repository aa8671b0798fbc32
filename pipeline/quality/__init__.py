"""The data-quality report: every frame, sample and video frame the pipeline did not use, counted and placed.

Three pure section builders feed one report per drive:

  can_quality(frames, parse_report, dbcs)  (pipeline.quality.can) per bus/ID: frames, measured vs nominal
                                           rate, period jitter, gaps over the staleness limit, rolling-
                                           counter jumps (frames lost), checksum failures, magic-byte
                                           mismatches, short/long frames; plus unknown IDs, unparsable
                                           lines, remote/error frames and a ledger that balances the
                                           frames table against the decode. Its rules: pipeline.dbc.rules.
  timeline_quality(report)                 (pipeline.quality.timeline_video) from TimelineReport.to_dict():
                                           coverage, segments, gaps per channel, missing channels, clipped
                                           (out-of-range) values.
  video_quality(report)                    (pipeline.quality.timeline_video) from VideoReport.to_dict():
                                           dropped, duplicated/out-of-order and surplus frames.

`drive_quality` (pipeline.quality.report) bundles the sections (JSON-ready, fixed key order) with flat
`totals`; `write_quality_report` writes `<out>/<dataset>/<drive>.json` and `.png`, `<out>/summary.md`
and `<out>/summary.json` (numbers only, for `dvc metrics`), all atomically.
Timestamps in the report are int64 UTC epoch ns (`*_ns`) or float seconds (`*_s`).
"""

from pipeline.quality.can import DEFAULT_STALE_CYCLES, can_quality, stale_s_from_vehicle
from pipeline.quality.common import MAX_LISTED
from pipeline.quality.report import (
    MAX_UNKNOWN_SHOWN,
    QUALITY_VERSION,
    drive_quality,
    drive_totals,
    plot_drive_quality,
    summary_markdown,
    summary_metrics,
    write_quality_report,
)
from pipeline.quality.timeline_video import timeline_quality, video_quality

__all__ = [
    "DEFAULT_STALE_CYCLES",
    "MAX_LISTED",
    "MAX_UNKNOWN_SHOWN",
    "QUALITY_VERSION",
    "can_quality",
    "drive_quality",
    "drive_totals",
    "plot_drive_quality",
    "stale_s_from_vehicle",
    "summary_markdown",
    "summary_metrics",
    "timeline_quality",
    "video_quality",
    "write_quality_report",
]
