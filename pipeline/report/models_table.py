"""The models table: one row per trained model file under models/ (what `n2c models list` prints and the
README shows): dataset, model, kind, parameters, epochs, best validation loss, training time, device, and
the test RMSE (mean over the model's targets, in their units) recomputed from data/predictions/. The
training time is a log of the run (data/logs/train/<dataset>/<model>.json), not part of the model file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

COLUMNS = ("dataset", "model", "kind", "parameters", "epochs", "best_epoch", "val_loss", "test_rmse",
           "train_time_s", "train_windows_or_frames", "device")


def _train_time(logs: str | Path | None, dataset: str, model: str, meta: dict[str, Any]) -> float | None:
    """The run's wall time from its timing log; model files written before the logs carry it in meta."""
    import json

    f = Path(logs, dataset, f"{model}.json") if logs is not None else None
    if f is not None and f.is_file():
        return json.loads(f.read_text(encoding="utf-8")).get("train_time_s")
    return meta.get("train_time_s")


def model_rows(root: str | Path = "models", predictions: str | Path | None = "data/predictions",
               logs: str | Path | None = "data/logs/train") -> list[dict[str, Any]]:
    """Rows of every `<root>/<dataset>/*.pt` and `<root>/<dataset>/baselines/*.pt`, sorted; `test_rmse`
    from `<predictions>/<dataset>/<model>/` where those files exist (else None), `train_time_s` from
    `<logs>/<dataset>/<model>.json` (None where there is no log: baselines are 0)."""
    from pipeline.evaluate.metrics import model_metrics
    from pipeline.models import load

    root = Path(root)
    paths = sorted(root.glob("*/*.pt")) + sorted(root.glob("*/baselines/*.pt"))
    if not paths:
        raise FileNotFoundError(f"{root}/: no model files (<dataset>/<model>.pt); run `dvc repro` first")
    rows = []
    for p in paths:
        m = load(p)
        meta = m.meta
        ds = meta.get("dataset", p.parent.name)
        test_rmse = None
        if predictions is not None and Path(predictions, ds, p.stem).is_dir():
            test_rmse = model_metrics(Path(predictions, ds), p.stem, meta["targets"])["mean"]["rmse"]
        rows.append({
            "dataset": meta.get("dataset", p.parent.name), "model": p.stem,
            "kind": meta.get("kind", "?") + (" baseline" if p.parent.name == "baselines" else ""),
            "parameters": int(meta.get("n_parameters", 0)), "epochs": len(meta.get("history", [])),
            "best_epoch": meta.get("best_epoch"), "val_loss": meta.get("best_val_loss"),
            "test_rmse": test_rmse,
            "train_time_s": 0.0 if p.parent.name == "baselines" else _train_time(logs, ds, p.stem, meta),
            "train_windows_or_frames": meta.get("train_windows", meta.get("train_frames")),
            "device": meta.get("device", "-"),
        })
    rows.sort(key=lambda r: (r["dataset"], "baseline" in r["kind"], r["model"]))
    return rows


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1000 else f"{v:,.0f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def format_rows(rows: list[dict[str, Any]], fmt: str = "table") -> str:
    """A terminal table, a Markdown table or JSON lines of the rows."""
    if fmt == "json":
        import json

        return "\n".join(json.dumps(r) for r in rows)
    cells = [[_cell(r[c]) for c in COLUMNS] for r in rows]
    if fmt == "markdown":
        head = "| " + " | ".join(COLUMNS) + " |"
        numeric = {"parameters", "epochs", "best_epoch", "val_loss", "test_rmse", "train_time_s",
                   "train_windows_or_frames"}
        rule = "|" + "|".join("---:" if c in numeric else "---" for c in COLUMNS) + "|"
        return "\n".join([head, rule, *("| " + " | ".join(c) + " |" for c in cells)])
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(COLUMNS)]
    line = lambda vals: "  ".join(v.rjust(w) if v[:1].isdigit() else v.ljust(w)  # noqa: E731
                                  for v, w in zip(vals, widths, strict=True)).rstrip()
    return "\n".join([line(list(COLUMNS)), *(line(c) for c in cells)])
