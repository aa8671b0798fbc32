"""One drive's quality report and the report files: JSON per drive, PNG per drive, summary.md, summary.json.

`drive_quality` bundles the sections (JSON-ready, fixed key order) with flat `totals`;
`write_quality_report` writes `<out>/<dataset>/<drive>.json` and `.png` (`plot_drive_quality`),
`<out>/summary.md` and `<out>/summary.json` (numbers only, for `dvc metrics`), all atomically.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import write_atomic
from pipeline.quality.common import MAX_LISTED, jsonable

MAX_UNKNOWN_SHOWN = 20  # unknown IDs drawn in the plot / rows in summary.md (the JSON keeps all)
QUALITY_VERSION = 1


_TOTAL_KEYS_CAN = (
    "frames",
    "unparsable_lines",
    "remote_frames",
    "error_frames",
    "unknown_ids",
    "unknown_id_frames",
    "short_frames",
    "dlc_mismatch_frames",
    "gaps",
    "counter_jumps",
    "frames_lost",
    "counter_repeats",
    "checksum_failures",
    "checksum_failures_unverified",
    "magic_mismatches",
)


def drive_totals(
    can: Mapping[str, Any] | None, timeline: Mapping[str, Any] | None, video: Mapping[str, Any] | None
) -> dict[str, float | int]:
    """Flat numbers of one drive (what summary.json and `dvc metrics` carry); absent sections are omitted."""
    out: dict[str, float | int] = {}
    if can is not None:
        for k in _TOTAL_KEYS_CAN:
            out[f"can_{k}"] = can["totals"][k]
        out["can_longest_gap_s"] = can["totals"]["longest_gap_s"]
    if timeline is not None:
        out["timeline_rows"] = timeline["rows"]
        out["timeline_coverage"] = timeline["coverage"]
        out["timeline_segments"] = timeline["segments"]["count"]
        out["timeline_channel_gaps"] = timeline["channel_gaps"]
        out["timeline_clipped"] = timeline["clipped_total"]
        out["timeline_missing_channels"] = len(timeline["missing_channels"]) + len(timeline["empty_channels"])
    if video is not None:
        out["video_frames_decoded"] = video["frames_decoded"]
        out["video_dropped"] = video["dropped"]
        out["video_duplicated_or_out_of_order"] = video["duplicated_or_out_of_order"]
        out["video_beyond_expected"] = video["beyond_expected"]
    return out


_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.=\-]+$")


def drive_quality(
    dataset: str,
    drive: str,
    *,
    can: Mapping[str, Any] | None = None,
    timeline: Mapping[str, Any] | None = None,
    video: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """One drive's report: the can/timeline/video_quality sections (None where absent) and flat totals."""
    for what, name in (("dataset", dataset), ("drive", drive)):
        if not _SAFE_NAME.match(str(name)) or name in (".", ".."):
            raise ValueError(f"{what} name {name!r} must be a plain file name ([A-Za-z0-9_.=-])")
    return jsonable(
        {
            "quality_version": QUALITY_VERSION,
            "dataset": str(dataset),
            "drive": str(drive),
            "totals": drive_totals(can, timeline, video),
            "can": can,
            "timeline": timeline,
            "video": video,
        }
    )


def _write_json(obj: Any, path: Path) -> Path:
    text = json.dumps(obj, indent=2, allow_nan=False) + "\n"
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def summary_metrics(drives: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """summary.json: totals over all drives (sums; coverage row-weighted) and each drive's flat numbers."""
    total: dict[str, float | int] = {"drives": len(drives)}
    rows = grid = 0
    for d in drives:
        for k, v in d["totals"].items():
            if k == "timeline_coverage" or v is None:
                continue
            if k == "can_longest_gap_s":
                total[k] = max(float(total.get(k, 0.0)), float(v))
            else:
                total[k] = total.get(k, 0) + v
        if d.get("timeline"):
            rows += d["timeline"]["rows"]
            grid += d["timeline"]["grid_rows"]
    if grid:
        total["timeline_coverage"] = rows / grid
    return jsonable(
        {"total": total, "drives": {f"{d['dataset']}/{d['drive']}": d["totals"] for d in drives}}
    )


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _shown_ids(ids: Sequence[Mapping[str, Any]]) -> tuple[list[Mapping[str, Any]], int]:
    """Known IDs and the MAX_UNKNOWN_SHOWN most frequent unknown ones (bus/id order), and the hidden count."""
    unknown = [r for r in ids if r["message"] is None]
    keep = {(r["bus"], r["id"]) for r in sorted(unknown, key=lambda r: -r["frames"])[:MAX_UNKNOWN_SHOWN]}
    shown = [r for r in ids if r["message"] is not None or (r["bus"], r["id"]) in keep]
    return shown, len(ids) - len(shown)


def _md_drive(d: Mapping[str, Any]) -> list[str]:
    out = [f"## {d['dataset']}/{d['drive']}", ""]
    can, tl, vid = d.get("can"), d.get("timeline"), d.get("video")
    if can:
        t, a = can["totals"], can["accounting"]
        out += [
            f"CAN: {t['frames']} frames on {', '.join(can['buses']) or '-'}; decoded {a['decoded_frames']}, "
            f"unknown-ID {a['unknown_id_frames']}, dropped as short {a['short_frames_dropped']} "
            f"({'balanced' if a['balanced'] else 'NOT balanced'}); read {a['records_read']} records, "
            f"{a['unparsable_lines']} unparsable, {a['remote_frames']} remote, "
            f"{a['error_frames']} error frames.",
            "",
            "| bus | id | message | frames | rate Hz (nominal) | jitter ms | gaps (longest s) | "
            "counter jumps "
            "(lost) | checksum fails / checked | magic | short / long |",
            "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        shown_ids, hidden = _shown_ids(can["ids"])
        for r in shown_ids:
            c, k, m = r["counter"], r["checksum"], r["magic"]
            cs = "-" if k is None else f"{k['failures']} / {k['checked']}"
            if k is not None and k["algorithm_assumed"]:
                cs += " (assumed alg.)"
            cj = "-" if c is None else f"{c['jumps']} ({c['frames_lost']})"
            out.append(
                f"| {r['bus']} | {r['id_hex']} | {r['message'] or 'unknown'} | {r['frames']} | "
                f"{_fmt(r['rate_hz'])} ({_fmt(r['nominal_rate_hz'], 0)}) | {_fmt(r['jitter_ms'], 3)} | "
                f"{r['gaps']} ({_fmt(r['longest_gap_s'], 3)}) | "
                f"{cj} | "
                f"{cs} | {'-' if m is None else m['mismatches']} | {r['short']} / {r['long']} |"
            )
        if hidden:
            out.append(f"| ... | | {hidden} rarer unknown IDs (see the drive's JSON) | | | | | | | | |")
        out.append("")
        if can["unknown_ids"]:
            shown = ", ".join(
                f"{u['id_hex']} on {u['bus']} ({u['frames']})" for u in can["unknown_ids"][:MAX_LISTED]
            )
            more = " ..." if len(can["unknown_ids"]) > MAX_LISTED else ""
            out += [f"Unknown IDs (frames): {shown}{more}", ""]
        for s in can["checksum_assumptions"]:
            out += [
                f"Checksum algorithm of {s['message']}.{s['signal']} ({s['algorithm']}) is an ASSUMPTION: "
                "its failures are counted apart (`checksum_failures_unverified`).",
                "",
            ]
        p = can["parse"]
        if p["unparsable_lines"]:
            out += [
                f"Unparsable lines: {p['unparsable_lines']}, first at {', '.join(p['first_bad_lines'])}",
                "",
                "```",
                *p["bad_examples"],
                "```",
                "",
            ]
        for w in can["warnings"]:
            out += [f"- warning: {w}"]
        if can["warnings"]:
            out.append("")
    if tl:
        s = tl["segments"]
        out += [
            f"Timeline: {tl['rows']}/{tl['grid_rows']} rows valid ({100 * tl['coverage']:.1f} %) at "
            f"{_fmt(tl['rate_hz'], 1)} Hz over {_fmt(tl['duration_s'], 1)} s; {s['count']} segments "
            f"(shortest {_fmt(s['shortest_s'])} s, median {_fmt(s['median_s'])} s, "
            f"longest {_fmt(s['longest_s'])} s); "
            f"{tl['clipped_total']} values clipped to range; missing channels: "
            f"{', '.join(tl['missing_channels'] + tl['empty_channels']) or 'none'}.",
            "",
            "| channel | required | samples | coverage | gaps | longest gap s | out of order | duplicates "
            "| non-finite |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for name, c in tl["channels"].items():
            out.append(
                f"| {name} | {'yes' if c['required'] else 'no'} | {c['samples']} | "
                f"{_fmt(c['coverage'], 3)} | "
                f"{c['gaps']} | {_fmt(c['longest_gap_s'], 3)} | {c['out_of_order']} | {c['duplicates']} | "
                f"{c['non_finite']} |"
            )
        clipped = {k: v for k, v in tl["clipped"].items() if v}
        if clipped:
            out += ["", "Clipped: " + ", ".join(f"{k} {v}" for k, v in clipped.items())]
        out.append("")
    if vid:
        rng = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in vid["dropped_ranges"][:MAX_LISTED])
        out += [
            f"Video: {vid['frames_decoded']}/{_fmt(vid['frames_expected'])} frames decoded, "
            f"{vid['dropped']} dropped"
            f"{f' ({rng})' if rng else ''}, {vid['duplicated_or_out_of_order']} duplicated/out of order, "
            f"{vid['beyond_expected']} beyond expected.",
            "",
        ]
        out += [f"- note: {n}" for n in vid["notes"]]
        if vid["notes"]:
            out.append("")
    out += [f"![{d['dataset']}/{d['drive']}]({d['dataset']}/{d['drive']}.png)", ""]
    return out


_OVERVIEW = (
    ("CAN frames", "can_frames"),
    ("unparsable", "can_unparsable_lines"),
    ("unknown-ID frames", "can_unknown_id_frames"),
    ("short", "can_short_frames"),
    ("DLC mismatch", "can_dlc_mismatch_frames"),
    ("gaps", "can_gaps"),
    ("counter jumps", "can_counter_jumps"),
    ("frames lost", "can_frames_lost"),
    ("checksum fails", "can_checksum_failures"),
    ("checksum fails (assumed alg.)", "can_checksum_failures_unverified"),
    ("magic", "can_magic_mismatches"),
    ("timeline coverage", "timeline_coverage"),
    ("segments", "timeline_segments"),
    ("clipped", "timeline_clipped"),
    ("video dropped", "video_dropped"),
)


def summary_markdown(drives: Sequence[Mapping[str, Any]]) -> str:
    """summary.md: one overview row per drive, then each drive's per-ID, timeline and video details."""
    out = [
        "# Data-quality report",
        "",
        f"{len(drives)} drive(s). Counts are frames unless named otherwise.",
        "",
        "| dataset | drive | " + " | ".join(h for h, _ in _OVERVIEW) + " |",
        "|---|---|" + "---:|" * len(_OVERVIEW),
    ]
    for d in drives:
        t = d["totals"]
        cells = [_fmt(t.get(k), 3) for _, k in _OVERVIEW]
        out.append(f"| {d['dataset']} | {d['drive']} | " + " | ".join(cells) + " |")
    out.append("")
    for d in drives:
        out += _md_drive(d)
    return "\n".join(out)


def plot_drive_quality(d: Mapping[str, Any], path: Path) -> Path:
    """PNG of one drive: per-ID measured vs nominal rate, and the timeline's segments and channel gaps."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    can, tl = d.get("can") or {}, d.get("timeline") or {}
    ids, hidden = _shown_ids(can.get("ids", []))
    chans = [(n, c) for n, c in tl.get("channels", {}).items()]
    fig = Figure(figsize=(10, 2.5 + 0.3 * max(len(ids), 1) + 0.3 * (len(chans) + 1)), dpi=100)
    ax1, ax2 = fig.subplots(2, 1, height_ratios=[max(len(ids), 1), len(chans) + 1.5])
    if ids:
        y = np.arange(len(ids))
        for known, color, label in (
            (True, "tab:blue", "measured"),
            (False, "tab:grey", "measured, unknown ID"),
        ):
            sel = [i for i, r in enumerate(ids) if (r["message"] is not None) == known]
            if sel:
                ax1.barh(sel, [ids[i]["rate_hz"] or 0.0 for i in sel], color=color, label=label)
        nom = [(i, r["nominal_rate_hz"]) for i, r in enumerate(ids) if r["nominal_rate_hz"]]
        if nom:
            ax1.scatter(
                [v for _, v in nom],
                [i for i, _ in nom],
                marker="|",
                s=300,
                color="black",
                label="nominal (DBC)",
            )
        ax1.set_yticks(y, [f"{r['bus']} {r['id_hex']} {r['message'] or 'unknown'}" for r in ids], fontsize=7)
        ax1.invert_yaxis()
        ax1.set_xlabel("rate (Hz)")
        ax1.legend(loc="lower right", fontsize=7)
    else:
        ax1.text(0.5, 0.5, "no CAN section", ha="center", va="center", transform=ax1.transAxes)
        ax1.set_yticks([])
    more = f" ({hidden} rarer unknown IDs not drawn)" if hidden else ""
    ax1.set_title(f"{d['dataset']}/{d['drive']}: CAN rates{more}", fontsize=9)
    dur = float(tl.get("duration_s") or 0.0)
    if tl and dur > 0:
        ax2.broken_barh([(0.0, dur)], (-0.4, 0.8), color="tab:red", alpha=0.6)
        row = float(tl.get("period_s") or 0.0)  # a span of rows [a, b] covers [a, b + one period)
        spans = tl["segments"]["spans_s"]
        ax2.broken_barh([(a, b - a + row) for a, b in spans], (-0.4, 0.8), color="tab:green")
        for i, (_, c) in enumerate(chans, start=1):
            ax2.broken_barh([(0.0, dur)], (i - 0.3, 0.6), color="0.85")
            gaps = [(a, max(b - a, dur * 1e-4)) for a, b in c["first_gaps_s"]]
            if gaps:
                ax2.broken_barh(gaps, (i - 0.3, 0.6), color="tab:red")
        ax2.set_yticks(range(len(chans) + 1), ["segments"] + [n for n, _ in chans], fontsize=7)
        ax2.invert_yaxis()
        ax2.set_xlim(0, dur)
        ax2.set_xlabel("time from drive start (s)")
    else:
        ax2.text(0.5, 0.5, "no timeline section", ha="center", va="center", transform=ax2.transAxes)
        ax2.set_yticks([])
    ax2.set_title("timeline coverage: segments (green), gaps (red)", fontsize=9)
    fig.tight_layout()
    return write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", metadata={"Software": None}))


def write_quality_report(drives: Iterable[Mapping[str, Any]], out_dir: str | os.PathLike) -> dict[str, Any]:
    """Write every drive's JSON and PNG, summary.md and summary.json under `out_dir`, atomically.

    Returns {"drives": [json paths], "plots": [png paths], "summary_md": path, "summary_json": path}.
    Drives are written in (dataset, drive) order so the same inputs give the same files.
    """
    out = Path(out_dir)
    drives = sorted(drives, key=lambda d: (d["dataset"], d["drive"]))
    seen = set()
    for d in drives:
        key = (d["dataset"], d["drive"])
        if key in seen:
            raise ValueError(f"drive {key[0]}/{key[1]} appears twice in the quality report")
        seen.add(key)
    json_paths, png_paths = [], []
    for d in drives:
        folder = out / d["dataset"]
        folder.mkdir(parents=True, exist_ok=True)
        json_paths.append(_write_json(d, folder / f"{d['drive']}.json"))
        png_paths.append(plot_drive_quality(d, folder / f"{d['drive']}.png"))
    out.mkdir(parents=True, exist_ok=True)
    md = summary_markdown(drives)
    md_path = write_atomic(out / "summary.md", lambda tmp: tmp.write_text(md + "\n", encoding="utf-8"))
    js_path = _write_json(summary_metrics(drives), out / "summary.json")
    return {"drives": json_paths, "plots": png_paths, "summary_md": md_path, "summary_json": js_path}
