"""The data-quality report: every frame, sample and video frame the pipeline did not use, counted and placed.

Three pure section builders feed one report per drive:

  can_quality(frames, parse_report, dbcs)  per bus/ID: frames, measured vs nominal rate, period jitter, gaps
                                           over the staleness limit, rolling-counter jumps (frames lost),
                                           checksum failures, magic-byte mismatches, short/long frames;
                                           plus unknown IDs, unparsable lines, remote/error frames and a
                                           ledger that balances the frames table against the decode.
  timeline_quality(report)                 from TimelineReport.to_dict(): coverage, segments, gaps per
                                           channel, missing channels, clipped (out-of-range) values.
  video_quality(report)                    from VideoReport.to_dict(): dropped, duplicated/out-of-order and
                                           surplus frames.

`drive_quality` bundles the sections (JSON-ready, fixed key order) with flat `totals`;
`write_quality_report` writes `<out>/<dataset>/<drive>.json` and `.png`, `<out>/summary.md` and
`<out>/summary.json` (numbers only, for `dvc metrics`), all atomically.

Integrity rules (DBC attributes, see pipeline.sim.can_encode): N2cRole "counter" signals must advance by
1 modulo their wrap (DBC max + 1, else 2**length) from one frame of a (bus, id) stream to the next; a
step d != 1 is a jump that lost d - 1 frames, where the wrap count is recovered from the time step over
the stream's median period (so 30 frames lost behind a 4-bit counter count 30, not 14); d == 0 is a
repeat. N2cRole "checksum" signals are recomputed with the N2cChecksum algorithm over the first DBC-length
bytes with the field zeroed. A checksum signal whose DBC comment contains the word ASSUMPTION has an
unverified algorithm: its failures are reported apart (`checksum_failures_unverified`), never mixed with
verified failures. Magic signals (N2cRole "magic", or DBC min == max) must hold their constant.
Timestamps in the report are int64 UTC epoch ns (`*_ns`) or float seconds (`*_s`).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from pipeline.atomic import write_atomic
from pipeline.frames.schema import ParseReport
from pipeline.inspect import frame_stats
from pipeline.sim.can_encode import CHECKSUMS, EncodeError, message_roles

MAX_LISTED = 10  # first N event times / lines listed per check
MAX_UNKNOWN_SHOWN = 20  # unknown IDs drawn in the plot / rows in summary.md (the JSON keeps all)
DEFAULT_STALE_CYCLES = 5  # gap limit when none is given: this many nominal cycle times
ASSUMPTION_MARK = re.compile(r"\bASSUMPTION\b")
QUALITY_VERSION = 1


# --------------------------------------------------------------------------------------------------
# small helpers


def _jsonable(obj: Any) -> Any:
    """Plain JSON types: numpy scalars to Python, NaN/inf to None, tuples to lists, keys to str."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return float(a) / float(b)


def _reports(parse_report: ParseReport | Sequence[ParseReport] | None) -> list[ParseReport]:
    if parse_report is None:
        return []
    if isinstance(parse_report, ParseReport):
        return [parse_report]
    return list(parse_report)


def field_bits(sig: Any) -> list[tuple[int, int]]:
    """(byte, bit within byte) of each bit of a DBC signal's raw field, least significant first.

    Little-endian: raw bit i is bit start+i of the payload read as a little-endian integer. Big-endian
    (cantools' Motorola convention): `start` is the MSB in sawtooth numbering; raw bits run down the
    payload in network order.
    """
    n = int(sig.length)
    if sig.byte_order == "little_endian":
        return [((sig.start + i) // 8, (sig.start + i) % 8) for i in range(n)]
    msb = 8 * (sig.start // 8) + (7 - sig.start % 8)
    out = []
    for i in range(n):
        p = msb + n - 1 - i
        out.append((p // 8, 7 - p % 8))
    return out


def field_raw(payload: np.ndarray, bits: list[tuple[int, int]]) -> np.ndarray:
    """The unsigned raw value of a bit field for every row of an (n, bytes) uint8 payload matrix."""
    out = np.zeros(payload.shape[0], dtype=np.uint64)
    for i, (b, p) in enumerate(bits):
        out |= ((payload[:, b] >> np.uint8(p)) & np.uint8(1)).astype(np.uint64) << np.uint64(i)
    return out


def field_mask(bits: list[tuple[int, int]], width: int) -> np.ndarray:
    """A uint8 row of `width` bytes with the field's bits set (to zero a checksum before recomputing it)."""
    mask = np.zeros(width, dtype=np.uint8)
    for b, p in bits:
        mask[b] |= np.uint8(1 << p)
    return mask


def _expected_raw(sig: Any, value: float) -> int:
    """The raw field value a constant (magic) signal must carry: round((value - offset) / scale), masked."""
    raw = int(round((value - sig.offset) / sig.scale))
    return raw & ((1 << int(sig.length)) - 1)


def stale_s_from_vehicle(vehicle: Any) -> dict[str, float]:
    """Gap limit per DBC message from a vehicle map: the smallest `stale_s` of the channels it feeds."""
    out: dict[str, float] = {}
    for ch in vehicle.channels.values():
        out[ch.message] = min(out.get(ch.message, math.inf), float(ch.stale_s))
    return out


# --------------------------------------------------------------------------------------------------
# CAN


def _integrity(frames: pl.DataFrame, msg: Any, length: int, roles: Any, assumed: bool) -> dict[str, Any]:
    """Counter, checksum and magic checks over one (bus, id) stream (sorted by time), whole columns."""
    from pipeline.dbc.decode import payload_buffers, payload_matrix

    t = frames["t_ns"].to_numpy()
    starts, ends, vals = payload_buffers(frames["data"])
    lens = ends - starts
    role_signals = [n for n in (roles.counter, roles.checksum, *roles.constants) if n is not None]
    last_byte = max((b for n in role_signals for b, _ in field_bits(msg.get_signal_by_name(n))), default=0)
    mat = payload_matrix(starts, lens, vals, max(length, last_byte + 1))
    full = lens >= length
    out: dict[str, Any] = {"counter": None, "checksum": None, "magic": None}

    if roles.counter is not None:
        sig = msg.get_signal_by_name(roles.counter)
        bits = field_bits(sig)
        covered = lens * 8 >= max(b for b, _ in bits) * 8 + 8
        modulus = (
            int(round((sig.maximum - sig.offset) / sig.scale)) + 1
            if sig.maximum is not None
            else 1 << sig.length
        )
        c = field_raw(mat[covered], bits).astype(np.int64)
        tc = t[covered]
        jumps = lost = repeats = 0
        first: list[int] = []
        if c.size > 1 and modulus >= 2:
            d = np.mod(np.diff(c), modulus)
            dt = np.diff(tc)
            pos = dt[dt > 0]
            period = float(np.median(pos)) if pos.size else 0.0
            if period > 0:  # recover whole wraps hidden by the modulus from the time step
                steps = dt / period
                wraps = np.maximum(np.rint((steps - d) / modulus), 0).astype(np.int64)
            else:
                wraps = np.zeros_like(d)
            d_eff = d + modulus * wraps
            jump = d_eff >= 2
            jumps = int(np.count_nonzero(jump))
            lost = int((d_eff[jump] - 1).sum())
            repeats = int(np.count_nonzero(d_eff == 0))
            first = tc[1:][jump][:MAX_LISTED].tolist()
        out["counter"] = {
            "signal": roles.counter,
            "modulus": modulus,
            "checked": int(c.size),
            "jumps": jumps,
            "frames_lost": lost,
            "repeats": repeats,
            "first_jumps_t_ns": first,
        }

    if roles.checksum is not None and roles.checksum_algorithm is not None:
        sig = msg.get_signal_by_name(roles.checksum)
        bits = field_bits(sig)
        fn, _ = CHECKSUMS[roles.checksum_algorithm]
        m = mat[full][:, :length]
        expected = fn(m & ~field_mask(bits, length))
        actual = field_raw(m, bits)
        bad = expected.astype(np.uint64) != actual
        out["checksum"] = {
            "signal": roles.checksum,
            "algorithm": roles.checksum_algorithm,
            "algorithm_assumed": assumed,
            "checked": int(m.shape[0]),
            "failures": int(np.count_nonzero(bad)),
            "first_failures_t_ns": t[full][bad][:MAX_LISTED].tolist(),
        }

    if roles.constants:
        m = mat[full]
        bad = np.zeros(m.shape[0], dtype=bool)
        for name, value in roles.constants.items():
            sig = msg.get_signal_by_name(name)
            bad |= field_raw(m, field_bits(sig)) != np.uint64(_expected_raw(sig, value))
        out["magic"] = {
            "signals": sorted(roles.constants),
            "checked": int(m.shape[0]),
            "mismatches": int(np.count_nonzero(bad)),
            "first_mismatches_t_ns": t[full][bad][:MAX_LISTED].tolist(),
        }
    return out


def _message_index(result: Any) -> dict[tuple[str, int, bool], Any]:
    """(bus, frame id, extended) -> MessageTable of a DecodeResult, for every bus the message was seen on."""
    index = {}
    for mt in result.messages.values():
        for bus in mt.buses:
            index[(bus, int(mt.plan.frame_id), bool(mt.plan.extended))] = mt
    return index


def _cantools_message(mt: Any) -> Any:
    db = mt.dbc.db
    try:
        return db.get_message_by_name(mt.plan.name)
    except KeyError:
        return db.get_message_by_frame_id(mt.plan.frame_id)


def _per_id_timing(frames: pl.DataFrame, keys: pl.DataFrame) -> pl.DataFrame:
    """Per (bus, id): short/long frames against the DBC length and gaps over the staleness limit."""
    per = (
        frames.select("bus", "id", "t_ns", pl.col("data").bin.size().alias("nbytes"))
        .join(keys, on=["bus", "id"], how="left")
        .sort("bus", "id", "t_ns", maintain_order=True)
        .with_columns(dt=pl.col("t_ns").diff().over("bus", "id"))
        .with_columns(is_gap=(pl.col("dt") > pl.col("stale_ns")).fill_null(False))
    )
    return per.group_by("bus", "id", maintain_order=True).agg(
        short=(pl.col("nbytes") < pl.col("length")).sum(),
        long=(pl.col("nbytes") > pl.col("length")).sum(),
        first_ns=pl.col("t_ns").min(),
        last_ns=pl.col("t_ns").max(),
        gaps=pl.col("is_gap").sum(),
        longest_gap_ns=pl.col("dt").filter(pl.col("is_gap")).max(),
        gap_start_ns=(pl.col("t_ns") - pl.col("dt")).filter(pl.col("is_gap")).head(MAX_LISTED),
        gap_end_ns=pl.col("t_ns").filter(pl.col("is_gap")).head(MAX_LISTED),
    )


def _bus_dbcs(dbcs_or_db: Any) -> Any:
    """A BusDbcs from what decode_frames accepts, or from DBC paths / CLI specs (`bus=path.dbc`)."""
    from pipeline.dbc import load_dbcs
    from pipeline.dbc.load import as_bus_dbcs

    if isinstance(dbcs_or_db, str | os.PathLike):
        return load_dbcs([os.fspath(dbcs_or_db)])
    if isinstance(dbcs_or_db, list | tuple) and all(isinstance(x, str | os.PathLike) for x in dbcs_or_db):
        return load_dbcs([os.fspath(x) for x in dbcs_or_db])
    return as_bus_dbcs(dbcs_or_db)


def can_quality(
    frames: pl.DataFrame,
    parse_report: ParseReport | Sequence[ParseReport] | None,
    dbcs_or_db: Any,
    *,
    stale_s_by_message: Mapping[str, float] | None = None,
    decoded: Any | None = None,
) -> dict[str, Any]:
    """The CAN section of the quality report for one drive (see the module docstring for the rules).

    `dbcs_or_db`: whatever `pipeline.dbc.decode_frames` accepts (BusDbcs from load_dbcs, a LoadedDbc,
    a cantools Database, a mapping bus -> DBC) or DBC paths / `bus=path` specs.
    `stale_s_by_message` gives the gap limit per message
    name (e.g. `stale_s_from_vehicle(vehicle)`); messages without one use DEFAULT_STALE_CYCLES x their
    DBC cycle time, event messages (no cycle time) and unknown IDs get no gap check. Pass `decoded` (the
    DecodeResult of these frames) to avoid decoding twice.
    """
    from pipeline.dbc import decode_frames

    bus_dbcs = _bus_dbcs(dbcs_or_db)
    result = decoded if decoded is not None else decode_frames(frames, bus_dbcs)
    stale_by = dict(stale_s_by_message or {})
    reports = _reports(parse_report)
    warnings: list[str] = list(result.warnings)

    # which message each (bus, id) decodes as, with its DBC facts
    index = _message_index(result)
    ids = frames.group_by("bus", "id", maintain_order=True).agg(pl.col("extended").first()).sort("bus", "id")
    rows: list[dict[str, Any]] = []
    resolved: dict[tuple[str, int], Any] = {}
    for bus, fid, ext in ids.iter_rows():
        mt = index.get((bus, int(fid), bool(ext) or int(fid) > 0x7FF))
        if mt is None:
            continue
        resolved[(bus, int(fid))] = mt
        msg = _cantools_message(mt)
        cycle_ms = msg.cycle_time if msg.cycle_time else None
        stale_s = stale_by.get(mt.name, stale_by.get(mt.plan.name))
        if stale_s is None and cycle_ms:
            stale_s = DEFAULT_STALE_CYCLES * cycle_ms / 1000.0
        rows.append(
            {
                "bus": bus,
                "id": int(fid),
                "message": mt.name,
                "length": int(mt.plan.length),
                "cycle_ms": float(cycle_ms) if cycle_ms else None,
                "stale_s": stale_s,
                "stale_ns": int(round(stale_s * 1e9)) if stale_s is not None else None,
            }
        )
    keys = pl.DataFrame(
        rows,
        schema={
            "bus": pl.String,
            "id": pl.UInt32,
            "message": pl.String,
            "length": pl.Int64,
            "cycle_ms": pl.Float64,
            "stale_s": pl.Float64,
            "stale_ns": pl.Int64,
        },
    )
    names = {(r["bus"], r["id"]): r["message"] for r in rows}
    stats = frame_stats(frames, names) if frames.height else None
    timing = _per_id_timing(frames, keys.select("bus", "id", "length", "stale_ns"))
    table = (
        stats.drop("message")
        .join(keys, on=["bus", "id"], how="left")
        .join(timing, on=["bus", "id"], how="left")
        if stats is not None
        else None
    )

    # integrity checks, one (bus, id) stream at a time (whole columns inside)
    integrity: dict[tuple[str, int], dict[str, Any]] = {}
    assumptions: list[dict[str, Any]] = []
    seen_assumed: set[str] = set()
    if resolved:
        parts = frames.sort("t_ns", maintain_order=True).partition_by("bus", "id", as_dict=True)
        for (bus, fid), mt in resolved.items():
            msg = _cantools_message(mt)
            try:
                roles = message_roles(msg)
            except EncodeError as exc:
                warnings.append(f"{mt.name}: integrity roles unreadable, not checked: {exc}")
                continue
            if roles.counter is None and roles.checksum is None and not roles.constants:
                continue
            assumed = False
            if roles.checksum is not None:
                comment = msg.get_signal_by_name(roles.checksum).comment or ""
                assumed = bool(ASSUMPTION_MARK.search(comment))
                if assumed and mt.name not in seen_assumed:
                    seen_assumed.add(mt.name)
                    assumptions.append(
                        {
                            "message": mt.name,
                            "signal": roles.checksum,
                            "algorithm": roles.checksum_algorithm,
                            "dbc_comment": comment,
                        }
                    )
            integrity[(bus, fid)] = _integrity(parts[(bus, fid)], msg, int(mt.plan.length), roles, assumed)

    per_id: list[dict[str, Any]] = []
    for r in table.iter_rows(named=True) if table is not None else []:
        key = (r["bus"], int(r["id"]))
        known = key in resolved
        nominal_hz = 1000.0 / r["cycle_ms"] if r["cycle_ms"] else None
        checks = integrity.get(key, {"counter": None, "checksum": None, "magic": None})
        per_id.append(
            {
                "bus": r["bus"],
                "id": int(r["id"]),
                "id_hex": f"0x{int(r['id']):X}",
                "extended": bool(r["extended"]),
                "message": r["message"] if known else None,
                "frames": int(r["frames"]),
                "first_ns": int(r["first_ns"]),
                "last_ns": int(r["last_ns"]),
                "rate_hz": r["rate_hz"],
                "nominal_rate_hz": nominal_hz,
                "rate_ratio": _ratio(r["rate_hz"], nominal_hz),
                "period_ms": r["period_ms"],
                "nominal_period_ms": r["cycle_ms"],
                "jitter_ms": r["jitter_ms"],
                "dlcs": [int(d) for d in r["dlcs"]],
                "dbc_length": r["length"],
                "short": int(r["short"] or 0) if known else 0,
                "long": int(r["long"] or 0) if known else 0,
                "stale_s": r["stale_s"],
                "gaps": int(r["gaps"] or 0),
                "longest_gap_s": (r["longest_gap_ns"] / 1e9) if r["longest_gap_ns"] is not None else None,
                "first_gaps_ns": [
                    [int(a), int(b)]
                    for a, b in zip(r["gap_start_ns"] or [], r["gap_end_ns"] or [], strict=True)
                ],
                **checks,
            }
        )

    unknown = [
        {"bus": b, "id": int(i), "id_hex": f"0x{int(i):X}", "extended": bool(e), "frames": int(n)}
        for b, i, e, n in result.unknown.select("bus", "id", "extended", "frames").iter_rows()
    ]
    parse = _parse_section(reports)
    totals = _can_totals(frames, per_id, unknown, parse, result)
    decoded_frames = int(result.decoded_frames)
    short_dropped = (
        0 if result.allow_truncated else sum(int(m.counts.short) for m in result.messages.values())
    )
    accounting = {
        "records_read": parse["records"],
        "unparsable_lines": parse["unparsable_lines"],
        "remote_frames": parse["remote_frames"],
        "error_frames": parse["error_frames"],
        "frames_reported_by_readers": parse["frames"],
        "frames_in_table": int(frames.height),
        "decoded_frames": decoded_frames,
        "unknown_id_frames": totals["unknown_id_frames"],
        "short_frames_dropped": short_dropped,
        # frames in the table = decoded + unknown id + dropped as too short
        "balanced": decoded_frames + totals["unknown_id_frames"] + short_dropped == frames.height,
    }
    return _jsonable(
        {
            "frames": int(frames.height),
            "buses": sorted(set(frames["bus"].unique().to_list())) if frames.height else [],
            "accounting": accounting,
            "totals": totals,
            "checksum_assumptions": assumptions,
            "parse": parse,
            "unknown_ids": unknown,
            "ids": per_id,
            "dbcs": [{"path": d.path, "sha256": d.sha256} for d in bus_dbcs],
            "warnings": warnings,
        }
    )


def _parse_section(reports: list[ParseReport]) -> dict[str, Any]:
    bad_lines: list[str] = []
    examples: list[str] = []
    for rep in reports:
        bad_lines.extend(f"{rep.source}:{n}" for n in rep.bad_lines[: MAX_LISTED - len(bad_lines)])
        examples.extend(f"{rep.source}: {e}" for e in rep.bad_examples[: MAX_LISTED - len(examples)])
    return {
        "sources": [rep.source for rep in reports],
        "records": sum(rep.records for rep in reports),
        "frames": sum(rep.frames for rep in reports),
        "unparsable_lines": sum(rep.bad for rep in reports),
        "remote_frames": sum(rep.remote for rep in reports),
        "error_frames": sum(rep.error_frames for rep in reports),
        "first_bad_lines": bad_lines,
        "bad_examples": examples,
        "notes": [f"{rep.source}: {n}" for rep in reports for n in rep.notes],
    }


def _check_sum(per_id: list[dict[str, Any]], check: str, field: str, *, assumed: bool | None = None) -> int:
    total = 0
    for r in per_id:
        c = r.get(check)
        if c is None or (assumed is not None and bool(c.get("algorithm_assumed")) != assumed):
            continue
        total += int(c[field])
    return total


def _can_totals(
    frames: pl.DataFrame,
    per_id: list[dict[str, Any]],
    unknown: list[dict[str, Any]],
    parse: dict[str, Any],
    result: Any,
) -> dict[str, Any]:
    longest = [r["longest_gap_s"] for r in per_id if r["longest_gap_s"] is not None]
    return {
        "frames": int(frames.height),
        "ids": len(per_id),
        "known_ids": sum(1 for r in per_id if r["message"] is not None),
        "unknown_ids": len(unknown),
        "unknown_id_frames": sum(u["frames"] for u in unknown),
        "short_frames": sum(r["short"] for r in per_id),
        "dlc_mismatch_frames": sum(r["long"] for r in per_id),
        "gaps": sum(r["gaps"] for r in per_id),
        "longest_gap_s": max(longest) if longest else 0.0,
        "counter_jumps": _check_sum(per_id, "counter", "jumps"),
        "frames_lost": _check_sum(per_id, "counter", "frames_lost"),
        "counter_repeats": _check_sum(per_id, "counter", "repeats"),
        "checksums_checked": _check_sum(per_id, "checksum", "checked", assumed=False),
        "checksum_failures": _check_sum(per_id, "checksum", "failures", assumed=False),
        "checksums_checked_unverified": _check_sum(per_id, "checksum", "checked", assumed=True),
        "checksum_failures_unverified": _check_sum(per_id, "checksum", "failures", assumed=True),
        "magic_mismatches": _check_sum(per_id, "magic", "mismatches"),
        "mux_unknown_frames": sum(int(m.counts.mux_unknown) for m in result.messages.values()),
        "cantools_undecodable_frames": sum(
            int(m.counts.cantools_undecodable) for m in result.messages.values()
        ),
        "unparsable_lines": parse["unparsable_lines"],
        "remote_frames": parse["remote_frames"],
        "error_frames": parse["error_frames"],
    }


# --------------------------------------------------------------------------------------------------
# timeline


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
    return _jsonable(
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
    return _jsonable(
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


# --------------------------------------------------------------------------------------------------
# one drive, and the files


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
    return _jsonable(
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
    return _jsonable(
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


def plot_drive(d: Mapping[str, Any], path: Path) -> Path:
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
        png_paths.append(plot_drive(d, folder / f"{d['drive']}.png"))
    out.mkdir(parents=True, exist_ok=True)
    md = summary_markdown(drives)
    md_path = write_atomic(out / "summary.md", lambda tmp: tmp.write_text(md + "\n", encoding="utf-8"))
    js_path = _write_json(summary_metrics(drives), out / "summary.json")
    return {"drives": json_paths, "plots": png_paths, "summary_md": md_path, "summary_json": js_path}
