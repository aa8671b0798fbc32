"""Per-epoch training curves in dvclive's file layout, written without importing dvclive (its import, pandas
included, cost ~1.2 s of every training stage's start): `<dir>/metrics.json` (the latest value of each
curve, `step`, and the run's summary: what `dvc metrics` reads) and `<dir>/plots/metrics/<name>.tsv`
(`step<TAB><name>`, one row per epoch: what `dvc plots` and the report's figure read). The bytes equal
dvclive 3's for the same values (tests/test_train_curves.py checks it against dvclive itself).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

CURVES = ("loss", "val_loss", "lr")


def _value(v: Any) -> Any:
    """dvclive writes a non-finite number as its string ('nan', 'inf')."""
    return str(v) if not isinstance(v, str) and (math.isnan(v) or math.isinf(v)) else v


class CurveLog:
    """A fresh log in `live_dir` (its previous curves and metrics.json removed, as dvclive's resume=False
    does); `log(row)` appends one epoch, `end(**summary)` adds the run's summary to metrics.json."""

    def __init__(self, live_dir: str | os.PathLike[str], names: Sequence[str] = CURVES):
        self.dir = Path(live_dir)
        self.names = tuple(names)
        shutil.rmtree(self.dir / "plots" / "metrics", ignore_errors=True)
        (self.dir / "metrics.json").unlink(missing_ok=True)
        (self.dir / "plots" / "metrics").mkdir(parents=True, exist_ok=True)
        self.summary: dict[str, Any] = {}
        self.step = 0

    def _write_summary(self) -> None:
        with open(self.dir / "metrics.json", "w", encoding="utf-8") as f:
            json.dump(self.summary, f, indent=4)
            f.write("\n")

    def log(self, row: Mapping[str, Any]) -> None:
        """One epoch: row[name] for every curve name, at the next step."""
        for name in self.names:
            val = _value(row[name])
            path = self.dir / "plots" / "metrics" / f"{name}.tsv"
            new = not path.exists()
            with open(path, "a", encoding="utf-8", newline="") as f:
                if new:
                    f.write(f"step\t{name}{os.linesep}")
                f.write(f"{self.step}\t{val}{os.linesep}")
            self.summary[name] = val
        self.summary["step"] = self.step
        self._write_summary()
        self.step += 1

    def end(self, **summary: Any) -> None:
        """The run's summary (best_val_loss, best_epoch, ...) added to metrics.json."""
        self.summary.update(summary)
        self._write_summary()
