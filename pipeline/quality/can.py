"""The CAN section of the quality report: what the frames of one drive say about the bus.

  can_quality(frames, parse_report, dbcs)  per bus/ID: frames, measured vs nominal rate, period jitter, gaps
                                           over the staleness limit, rolling-counter jumps (frames lost),
                                           checksum failures, magic-byte mismatches, short/long frames;
                                           plus unknown IDs, unparsable lines, remote/error frames and a
                                           ledger that balances the frames table against the decode.
  can_quality_streams(streams, ...)        the same from frames held as CanStreams: a table (TableStreams),
                                           or running statistics per stream that
                                           pipeline.quality.can_stream.ChunkedStreams folded the chunks
                                           of the decode's read into (one read for both).

Integrity rules (DBC attributes, defined once in pipeline.dbc.rules, which the simulator's encoder fills):
N2cRole "counter" signals must advance by 1 modulo their wrap (DBC max + 1, else 2**length) from one frame
of a (bus, id) stream to the next; a step d != 1 is a jump that lost d - 1 frames, where the wrap count is
recovered from the time step over the stream's median period (so 30 frames lost behind a 4-bit counter
count 30, not 14); d == 0 is a repeat. N2cRole "checksum" signals are recomputed with the N2cChecksum
algorithm over the first DBC-length bytes with the field zeroed. A checksum signal whose DBC comment
contains the word ASSUMPTION has an unverified algorithm: its failures are reported apart
(`checksum_failures_unverified`), never mixed with verified failures. Magic signals (N2cRole "magic", or
DBC min == max) must hold their constant. Timestamps are int64 UTC epoch ns (`*_ns`) or float seconds (`*_s`).

pipeline.dbc (whose package imports the decoder) is imported by the functions that decode, not by this
module: the quality stage, which reads the can_quality.json that decode@ wrote, never loads it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.frames.schema import ParseReport
from pipeline.ingest.inspect import frame_stats
from pipeline.quality.common import MAX_LISTED, jsonable

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

DEFAULT_STALE_CYCLES = 5  # gap limit when none is given: this many nominal cycle times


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


def stale_s_from_vehicle(vehicle: Any) -> dict[str, float]:
    """Gap limit per DBC message from a vehicle map: the smallest `stale_s` of the channels it feeds."""
    out: dict[str, float] = {}
    for ch in vehicle.channels.values():
        out[ch.message] = min(out.get(ch.message, math.inf), float(ch.stale_s))
    return out


def role_width(msg: Any, length: int, roles: Any) -> int:
    """Payload bytes a message's integrity checks read: its DBC length, or up to its last role bit."""
    from pipeline.dbc.rules import field_bits

    role_signals = [n for n in (roles.counter, roles.checksum, *roles.constants) if n is not None]
    last_byte = max((b for n in role_signals for b, _ in field_bits(msg.get_signal_by_name(n))), default=0)
    return max(length, last_byte + 1)


def counter_rows(mat: np.ndarray, lens: np.ndarray, t: np.ndarray, msg: Any, counter: str
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Raw counter values (int64) and times of the frames whose payload holds the whole counter field."""
    from pipeline.dbc.rules import field_bits, field_raw

    bits = field_bits(msg.get_signal_by_name(counter))
    covered = lens * 8 >= max(b for b, _ in bits) * 8 + 8
    return field_raw(mat[covered], bits).astype(np.int64), t[covered]


def counter_steps(d: np.ndarray, dt: np.ndarray, period: float, modulus: int) -> np.ndarray:
    """Counter steps with the whole wraps the modulus hides recovered from the time step over `period`
    (the stream's median period; 0: none recovered): `d` counter differences mod `modulus`, `dt` times."""
    if period > 0:
        steps = dt / period
        wraps = np.maximum(np.rint((steps - d) / modulus), 0).astype(np.int64)
    else:
        wraps = np.zeros_like(d)
    return d + modulus * wraps


def checksum_failures(mat: np.ndarray, lens: np.ndarray, msg: Any, length: int, roles: Any
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(full, bad): frames holding the whole DBC length, and which of those fail their checksum."""
    from pipeline.dbc.rules import CHECKSUMS, field_bits, field_mask, field_raw

    bits = field_bits(msg.get_signal_by_name(roles.checksum))
    fn, _ = CHECKSUMS[roles.checksum_algorithm]
    full = lens >= length
    m = mat[full][:, :length]
    expected = fn(m & ~field_mask(bits, length))
    return full, expected.astype(np.uint64) != field_raw(m, bits)


def magic_mismatches(mat: np.ndarray, lens: np.ndarray, msg: Any, length: int, roles: Any
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(full, bad): frames holding the whole DBC length, and which of those break a magic constant."""
    from pipeline.dbc.rules import constant_raw, field_bits, field_raw

    full = lens >= length
    m = mat[full]
    bad = np.zeros(m.shape[0], dtype=bool)
    for name, value in roles.constants.items():
        sig = msg.get_signal_by_name(name)
        bad |= field_raw(m, field_bits(sig)) != np.uint64(constant_raw(sig, value))
    return full, bad


def _integrity(t: np.ndarray, lens: np.ndarray, payload: Callable[[int], np.ndarray], msg: Any, length: int,
               roles: Any, assumed: bool) -> dict[str, Any]:
    """Counter, checksum and magic checks over one (bus, id) stream sorted by time, whole columns.

    `t`, `lens` (int64 payload byte counts): the stream's frames; `payload(width)`: their first `width`
    bytes as a zero-padded uint8 matrix (from a frames table).
    """
    from pipeline.dbc.rules import counter_modulus

    mat = payload(role_width(msg, length, roles))
    out: dict[str, Any] = {"counter": None, "checksum": None, "magic": None}

    if roles.counter is not None:
        modulus = counter_modulus(msg.get_signal_by_name(roles.counter))
        c, tc = counter_rows(mat, lens, t, msg, roles.counter)
        jumps = lost = repeats = 0
        first: list[int] = []
        if c.size > 1 and modulus >= 2:
            d = np.mod(np.diff(c), modulus)
            dt = np.diff(tc)
            pos = dt[dt > 0]
            d_eff = counter_steps(d, dt, float(np.median(pos)) if pos.size else 0.0, modulus)
            jump = d_eff >= 2
            jumps = int(np.count_nonzero(jump))
            lost = int((d_eff[jump] - 1).sum())
            repeats = int(np.count_nonzero(d_eff == 0))
            first = tc[1:][jump][:MAX_LISTED].tolist()
        out["counter"] = counter_section(roles.counter, modulus, int(c.size), jumps, lost, repeats, first)

    if roles.checksum is not None and roles.checksum_algorithm is not None:
        full, bad = checksum_failures(mat, lens, msg, length, roles)
        out["checksum"] = checksum_section(roles, assumed, int(np.count_nonzero(full)),
                                           int(np.count_nonzero(bad)), t[full][bad][:MAX_LISTED].tolist())

    if roles.constants:
        full, bad = magic_mismatches(mat, lens, msg, length, roles)
        out["magic"] = magic_section(roles, int(np.count_nonzero(full)), int(np.count_nonzero(bad)),
                                     t[full][bad][:MAX_LISTED].tolist())
    return out


def counter_section(signal: str, modulus: int, checked: int, jumps: int, lost: int, repeats: int,
                    first: list[int]) -> dict[str, Any]:
    """The `counter` entry of a stream's checks."""
    return {"signal": signal, "modulus": modulus, "checked": checked, "jumps": jumps, "frames_lost": lost,
            "repeats": repeats, "first_jumps_t_ns": first}


def checksum_section(roles: Any, assumed: bool, checked: int, failures: int, first: list[int]
                     ) -> dict[str, Any]:
    """The `checksum` entry of a stream's checks."""
    return {"signal": roles.checksum, "algorithm": roles.checksum_algorithm, "algorithm_assumed": assumed,
            "checked": checked, "failures": failures, "first_failures_t_ns": first}


def magic_section(roles: Any, checked: int, mismatches: int, first: list[int]) -> dict[str, Any]:
    """The `magic` entry of a stream's checks."""
    return {"signals": sorted(roles.constants), "checked": checked, "mismatches": mismatches,
            "first_mismatches_t_ns": first}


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
    """Per (bus, id): short/long frames against the DBC length and gaps over the staleness limit.

    `frames`: bus, id, t_ns and `nbytes` (each payload's byte count) of every frame, in any row order."""
    per = (
        frames.select("bus", "id", "t_ns", pl.col("nbytes").cast(pl.UInt32))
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


class CanStreams(Protocol):
    """The frames can_quality reads, however they are held: a frames table (`TableStreams`). Streams that
    checked their frames while they were read (`pipeline.quality.can_stream.ChunkedStreams`) have, instead
    of `stream` and `tables`, `finish(plans)` (the StreamPlan can_quality resolved per stream, given first),
    `integrity(bus, fid, msg, length, roles, assumed)` and `timing_rows(keys)`."""

    height: int

    def buses(self) -> list[str]:
        """The buses of the frames, sorted."""

    def first_extended(self) -> pl.DataFrame:
        """Per (bus, id), sorted: `extended` of its first frame by time (by file order among equal times)."""

    def stream(self, bus: str, fid: int) -> tuple[np.ndarray, np.ndarray, Callable[[int], np.ndarray]]:
        """One (bus, id) stream in time order (stable): t_ns, int64 payload byte counts, payload(width)."""

    def tables(self) -> Iterator[pl.DataFrame]:
        """t_ns, bus, id, extended, dlc and nbytes of every frame (row order free), called last: one table,
        or several that each hold whole (bus, id) streams, at least two of them (see can_quality_streams)."""


class TableStreams:
    """CanStreams over a frames table (pipeline.frames.schema) held whole."""

    def __init__(self, frames: pl.DataFrame) -> None:
        self.frames = frames
        self.height = int(frames.height)
        self._parts: dict[tuple[str, int], pl.DataFrame] | None = None

    def buses(self) -> list[str]:
        """The buses of the table, sorted."""
        return sorted(set(self.frames["bus"].unique().to_list())) if self.height else []

    def first_extended(self) -> pl.DataFrame:
        """Per (bus, id), sorted: the extended flag of its first row."""
        return (self.frames.group_by("bus", "id", maintain_order=True).agg(pl.col("extended").first())
                .sort("bus", "id"))

    def stream(self, bus: str, fid: int) -> tuple[np.ndarray, np.ndarray, Callable[[int], np.ndarray]]:
        """The rows of one (bus, id), stable-sorted by t_ns, with their payloads."""
        from pipeline.dbc.decode import payload_buffers, payload_matrix

        if self._parts is None:
            by_time = self.frames.sort("t_ns", maintain_order=True)
            self._parts = by_time.partition_by("bus", "id", as_dict=True)
        f = self._parts[(bus, fid)]
        starts, ends, vals = payload_buffers(f["data"])
        lens = ends - starts
        return f["t_ns"].to_numpy(), lens, lambda width: payload_matrix(starts, lens, vals, width)

    def tables(self) -> Iterator[pl.DataFrame]:
        """The table's timing columns, with nbytes = the payload's byte count (one table)."""
        self._parts = None  # the streams' sorted copy: not held while the timing statistics run
        yield self.frames.select("t_ns", "bus", "id", "extended", "dlc",
                                 pl.col("data").bin.size().alias("nbytes"))


@dataclass(frozen=True)
class StreamPlan:
    """What can_quality checks one (bus, id) stream against: its cantools message, the DBC length, the
    nominal cycle and the gap limit (`stale_s`, and as ns)."""

    msg: Any
    length: int
    cycle_ms: float | None
    stale_s: float | None
    stale_ns: int | None

    def row(self) -> dict[str, Any]:
        """The stream's columns of the keys table."""
        return {"length": self.length, "cycle_ms": self.cycle_ms, "stale_s": self.stale_s,
                "stale_ns": self.stale_ns}

    def same(self, other: StreamPlan | None) -> bool:
        """The same checks: the same message object, length and gap limit."""
        return (other is not None and other.msg is self.msg and other.length == self.length
                and other.stale_ns == self.stale_ns)


def stream_plan(mt: Any, stale_by: Mapping[str, float]) -> StreamPlan:
    """The StreamPlan of a stream that decodes as `mt` (a decoded message's table or totals: name, plan,
    dbc); `stale_by`: gap limit per message name (else DEFAULT_STALE_CYCLES x the DBC cycle time)."""
    msg = _cantools_message(mt)
    cycle_ms = msg.cycle_time if msg.cycle_time else None
    stale_s = stale_by.get(mt.name, stale_by.get(mt.plan.name))
    if stale_s is None and cycle_ms:
        stale_s = DEFAULT_STALE_CYCLES * cycle_ms / 1000.0
    return StreamPlan(msg, int(mt.plan.length), float(cycle_ms) if cycle_ms else None, stale_s,
                      int(round(stale_s * 1e9)) if stale_s is not None else None)


def _timing_rows(streams: Any, keys: pl.DataFrame, names: Mapping[tuple[str, int], str], height: int
                 ) -> list[dict[str, Any]]:
    """Per (bus, id), sorted: frame_stats and _per_id_timing over the streams' tables, joined with the keys.

    polars gives a stream the same period mean and jitter whichever other streams share its table, but
    not when it is alone in one (measured, polars 2.2: 1 ulp apart), so a table holds at least two
    streams unless it is the only one."""
    timing_keys = keys.select("bus", "id", "length", "stale_ns")
    stats_parts, timing_parts = [], []
    for frames in streams.tables():
        if frames.height:
            stats_parts.append(frame_stats(frames, names))
        timing_parts.append(_per_id_timing(frames, timing_keys))
        del frames
    if not height:
        return []
    stats = stats_parts[0] if len(stats_parts) == 1 else pl.concat(stats_parts).sort("bus", "id")
    timing = timing_parts[0] if len(timing_parts) == 1 else pl.concat(timing_parts)
    table = (stats.drop("message").join(keys, on=["bus", "id"], how="left")
             .join(timing, on=["bus", "id"], how="left"))
    return list(table.iter_rows(named=True))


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
    return can_quality_streams(TableStreams(frames), parse_report, bus_dbcs,
                               stale_s_by_message=stale_s_by_message, decoded=result)


def can_quality_streams(
    streams: CanStreams,
    parse_report: ParseReport | Sequence[ParseReport] | None,
    dbcs_or_db: Any,
    *,
    decoded: Any,
    stale_s_by_message: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """can_quality over frames held as CanStreams, with their decode (`decoded`: a DecodeResult, or the
    DecodeTotals of a chunked decode): the same section can_quality gives for the same frames."""
    from pipeline.dbc.rules import RoleError, checksum_assumed, message_roles

    bus_dbcs = _bus_dbcs(dbcs_or_db)
    result = decoded
    stale_by = dict(stale_s_by_message or {})
    reports = _reports(parse_report)
    warnings: list[str] = list(result.warnings)
    height = streams.height

    # which message each (bus, id) decodes as, with its DBC facts
    index = _message_index(result)
    ids = streams.first_extended()
    rows: list[dict[str, Any]] = []
    resolved: dict[tuple[str, int], Any] = {}
    plans: dict[tuple[str, int], StreamPlan] = {}
    for bus, fid, ext in ids.iter_rows():
        mt = index.get((bus, int(fid), bool(ext) or int(fid) > 0x7FF))
        if mt is None:
            continue
        resolved[(bus, int(fid))] = mt
        plan = stream_plan(mt, stale_by)
        plans[(bus, int(fid))] = plan
        rows.append({"bus": bus, "id": int(fid), "message": mt.name, **plan.row()})
    finish = getattr(streams, "finish", None)
    if finish is not None:  # a stream that checked its frames while they were read: against these plans?
        finish(plans)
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

    # integrity checks, one (bus, id) stream at a time; before the timing table, so that streams that
    # hold frames can let go of what they kept for them
    integrity: dict[tuple[str, int], dict[str, Any]] = {}
    assumptions: list[dict[str, Any]] = []
    seen_assumed: set[str] = set()
    for (bus, fid), mt in resolved.items():
        msg = _cantools_message(mt)
        try:
            roles = message_roles(msg)
        except RoleError as exc:
            warnings.append(f"{mt.name}: integrity roles unreadable, not checked: {exc}")
            continue
        if roles.counter is None and roles.checksum is None and not roles.constants:
            continue
        assumed = False
        if roles.checksum is not None:
            sig = msg.get_signal_by_name(roles.checksum)
            comment = sig.comment or ""
            assumed = checksum_assumed(sig)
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
        if hasattr(streams, "integrity"):
            integrity[(bus, fid)] = streams.integrity(bus, fid, msg, int(mt.plan.length), roles, assumed)
        else:
            t, lens, payload = streams.stream(bus, fid)
            integrity[(bus, fid)] = _integrity(t, lens, payload, msg, int(mt.plan.length), roles, assumed)

    # per-(bus, id) timing: from the streams' own running statistics, or over tables of whole streams
    buses = streams.buses()
    table = (streams.timing_rows(keys) if hasattr(streams, "timing_rows")
             else _timing_rows(streams, keys, names, height))
    per_id: list[dict[str, Any]] = []
    for r in table:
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
    totals = _can_totals(height, per_id, unknown, parse, result)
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
        "frames_in_table": height,
        "decoded_frames": decoded_frames,
        "unknown_id_frames": totals["unknown_id_frames"],
        "short_frames_dropped": short_dropped,
        # frames in the table = decoded + unknown id + dropped as too short
        "balanced": decoded_frames + totals["unknown_id_frames"] + short_dropped == height,
    }
    return jsonable(
        {
            "frames": height,
            "buses": buses,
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
    height: int,
    per_id: list[dict[str, Any]],
    unknown: list[dict[str, Any]],
    parse: dict[str, Any],
    result: Any,
) -> dict[str, Any]:
    longest = [r["longest_gap_s"] for r in per_id if r["longest_gap_s"] is not None]
    return {
        "frames": height,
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
