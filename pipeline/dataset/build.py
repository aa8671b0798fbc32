"""The `windows` stage: a dataset's drives' timelines -> train/test windows split by drive, with the input
normalisation fitted on the training drives only."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.core.startup import lazy_import

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work


def windows_dataset(timeline_root: Path, out_dir: Path, *, length: int, stride: int,
                    test_drives: Sequence[str],
                    inputs: Sequence[str], targets: Sequence[str], meta: Mapping[str, Any] | None = None,
                    drives: Sequence[str] | None = None) -> dict:
    """A dataset's drives' timelines -> train/test windows split by drive, norm fitted on train only.

    `drives` names the drives to use (default: every drive=<id> under timeline_root); a drive no longer
    listed is left out even if an old timeline of it is still on disk."""
    from pipeline.dataset.norm import fit_norm
    from pipeline.dataset.splits import select_drives, split_by_drive
    from pipeline.dataset.windows import build_windows, write_windows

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
