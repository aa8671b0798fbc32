"""Load DBC files with cantools (strict first, lenient on failure) and map CAN buses to their DBCs.

This is the one DBC loading policy of n2c: `n2c decode`, `n2c inspect`, the vehicle maps
(pipeline.vehicle.signal_map), `n2c dbc check|show` and the dataset stages all load DBCs with `load_dbc`.

Real-world DBCs are often imperfect (overlapping signals, signals past the DLC, duplicate ids). We try
``strict=True`` first; if cantools rejects the file we reload it with ``strict=False`` and keep the strict
error as a warning (it names the overlapping signals and their message), so the CLI can show it and
decoding still goes ahead. Before either, the text of a .dbc file is normalised for the dialects public
DBCs are written in (pipeline.dbc.dialects: a warning per rewritten construct, with its line); a DBC that
needs no rewrite is parsed from its file exactly as before.

A loaded DBC is known to the decoder by its messages (`DbcMessage`: name, frame id, plan). Those come
from the compiled-DBC cache (pipeline.dbc.cache) when the same file was loaded before, and then the
cantools Database itself (`LoadedDbc.db`) is only parsed if something asks for it.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.core.startup import lazy_import
from pipeline.dbc import cache
from pipeline.dbc.dialects import Normalised, normalise_dbc
from pipeline.dbc.errors import DbcError
from pipeline.dbc.ids import EXT_FLAG, j1939_pgn

if TYPE_CHECKING:
    from cantools.database.can import Database, Message

    from pipeline.dbc.plan import MessagePlan

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

ALL_BUSES = "*"
_BUS_SPEC = re.compile(r"^(?P<bus>[A-Za-z0-9_.:\-]+)=(?P<path>.+)$")


class DbcMessage:
    """One DBC message as the decoder sees it: name, frame id, and its MessagePlan (compiled on first use).

    `message` is the cantools Message, or None for a message that came from the compiled-DBC cache (which
    holds the plan, or the error compiling it gave).
    """

    __slots__ = ("name", "frame_id", "is_extended_frame", "message", "_plan", "_error")

    def __init__(self, name: str, frame_id: int, is_extended_frame: bool, message: Message | None = None,
                 plan: MessagePlan | None = None, error: str | None = None) -> None:
        self.name, self.frame_id, self.is_extended_frame = name, int(frame_id), bool(is_extended_frame)
        self.message, self._plan, self._error = message, plan, error

    @classmethod
    def of(cls, msg: Message) -> DbcMessage:
        return cls(msg.name, msg.frame_id, msg.is_extended_frame, message=msg)

    def plan(self) -> MessagePlan:
        """The compiled plan; raises ValueError (DbcError) where the message cannot be decoded."""
        if self._plan is None and self._error is None:
            from pipeline.dbc.plan import compile_message

            try:
                self._plan = compile_message(self.message)
            except ValueError as e:
                self._error = str(e)
        if self._plan is None:
            raise DbcError(self._error)
        return self._plan

    def cached(self) -> tuple[str, int, bool, Any, str | None]:
        """The message as a compiled-DBC cache entry stores it: (name, id, extended, plan, error)."""
        with contextlib.suppress(ValueError):
            self.plan()
        return self.name, self.frame_id, self.is_extended_frame, self._plan, self._error

    def __repr__(self) -> str:
        return f"DbcMessage({self.name!r}, 0x{self.frame_id:X}, extended={self.is_extended_frame})"


@dataclass(frozen=True, eq=False)
class LoadedDbc:
    """A DBC with the file it came from, its sha256, the loader's warnings and its messages.

    `db` is the cantools Database; for a DBC that came from the compiled-DBC cache it is parsed on first
    access (with the same strictness and encoding). `messages` are what the decoder uses.
    """

    path: str
    sha256: str
    warnings: tuple[str, ...] = ()
    strict: bool = True
    encoding: str | None = None
    database: Database | None = field(default=None, repr=False)
    entries: tuple[DbcMessage, ...] | None = field(default=None, repr=False)

    @classmethod
    def of(cls, db: Database, path: str, sha256: str, **kw: Any) -> LoadedDbc:
        """Wrap a cantools Database that is already loaded."""
        return cls(path=path, sha256=sha256, database=db, **kw)

    @property
    def name(self) -> str:
        return Path(self.path).stem

    @property
    def db(self) -> Database:
        if self.database is None:
            object.__setattr__(self, "database", self._parse())
        return self.database

    @property
    def messages(self) -> tuple[DbcMessage, ...]:
        if self.entries is None:
            object.__setattr__(self, "entries", tuple(DbcMessage.of(m) for m in self.db.messages))
        return self.entries

    def _parse(self) -> Database:
        raw = Path(self.path).read_bytes()
        if hashlib.sha256(raw).hexdigest() != self.sha256:
            raise DbcError(f"DBC file {self.path!r} changed since it was loaded")
        p, norm = Path(self.path), _normalised(raw, self.encoding)
        try:
            return _cantools_load(p, self.encoding, norm, self.strict)
        except Exception:
            # as in _parse_dbc: the full scan where the quick test passed a file cantools rejects
            forced = _normalised(raw, self.encoding, force=True) if norm is None else None
            if forced is None:
                raise
            return _cantools_load(p, self.encoding, forced, self.strict)


class _Collect(logging.Handler):
    """Collects cantools' log warnings (e.g. 'Overwriting message ...') raised while a file loads."""

    def __init__(self) -> None:
        super().__init__(level=logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def load_dbc(path: str | os.PathLike[str]) -> LoadedDbc:
    """Load a DBC with cantools: strict, else lenient with the strict error as a warning; DbcError if neither.

    A DBC loaded before comes from the compiled-DBC cache (no cantools parse or import; see
    pipeline.dbc.cache).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise DbcError(f"DBC file {str(p)!r} not found") from None
    except OSError as e:
        raise DbcError(f"DBC file {str(p)!r} cannot be read: {e}") from None
    sha = hashlib.sha256(raw).hexdigest()

    # Vector tools write cp1252 (cantools' default for DBC); many public DBCs are UTF-8 ("°C"). Bytes that
    # decode as UTF-8 are read as UTF-8, anything else as cp1252.
    encoding: str | None = None
    if p.suffix.lower() == ".dbc":
        try:
            raw.decode("utf-8")
            encoding = "utf-8"
        except UnicodeDecodeError:
            encoding = "cp1252"
    norm = _normalised(raw, encoding)

    key = cache.cache_key(raw, str(p), encoding, norm.text if norm is not None else None)
    hit = cache.load(key) if key else None
    if hit is not None:
        entries = tuple(DbcMessage(n, i, e, plan=pl_, error=err) for n, i, e, pl_, err in hit.messages)
        return LoadedDbc(path=str(p), sha256=sha, warnings=hit.warnings, strict=hit.strict, encoding=encoding,
                         entries=entries)
    try:
        db, strict, warnings = _parse_dbc(p, encoding, norm)
    except DbcError:
        # The quick test of the dialect normaliser cleared the file but cantools rejects it: scan it in full
        # (a VAL_ for a signal its message lacks shows only there) and retry if that rewrote anything.
        forced = _normalised(raw, encoding, force=True) if norm is None else None
        if forced is None:
            raise
        db, strict, warnings = _parse_dbc(p, encoding, forced)
    loaded = LoadedDbc(path=str(p), sha256=sha, warnings=tuple(warnings), strict=strict, encoding=encoding,
                       database=db)
    if key:
        cache.store(key, cache.CachedDbc(strict, loaded.warnings, tuple(m.cached() for m in loaded.messages)))
    return loaded


def _normalised(raw: bytes, encoding: str | None, force: bool = False) -> Normalised | None:
    """The dialect-normalised text of a .dbc file (`encoding` set), or None where it needs no rewrite
    (`force`: scan even a text the quick test clears; see pipeline.dbc.dialects.normalise_dbc)."""
    if encoding is None:
        return None
    norm = normalise_dbc(raw.decode(encoding), force=force)
    return norm if norm.changed else None


def _cantools_load(p: Path, encoding: str | None, norm: Normalised | None, strict: bool) -> Database:
    """cantools' Database of the file, or of its normalised text where it has one."""
    import cantools

    if norm is not None:
        return cantools.database.load_string(norm.text, database_format="dbc", strict=strict)
    kw = {"encoding": encoding} if encoding else {}
    return cantools.database.load_file(str(p), strict=strict, **kw)


def _parse_dbc(p: Path, encoding: str | None,
               norm: Normalised | None = None) -> tuple[Database, bool, list[str]]:
    """cantools' Database of a DBC file, whether it loaded strictly, and the warnings (see load_dbc)."""
    from cantools.database.can import Database

    logger = logging.getLogger("cantools")
    handler = _Collect()
    logger.addHandler(handler)
    try:
        warnings: list[str] = norm.warnings(str(p)) if norm is not None else []
        strict = True
        try:
            db = _cantools_load(p, encoding, norm, True)
        except Exception as strict_error:  # cantools raises many types (ParseError, Error, UnicodeError, ...)
            strict = False
            try:
                db = _cantools_load(p, encoding, norm, False)
            except Exception as e:
                raise DbcError(f"DBC file {str(p)!r} cannot be parsed by cantools: {e}") from e
            warnings.append(
                f"{p}: not a strictly valid DBC ({strict_error}); loaded with strict=False, "
                "decoding follows cantools' lenient semantics"
            )
    finally:
        logger.removeHandler(handler)
    warnings.extend(f"{p}: cantools: {m}" for m in handler.messages)

    if not isinstance(db, Database):
        raise DbcError(f"DBC file {str(p)!r} is not a CAN database (cantools read a {type(db).__name__})")
    if not db.messages:
        warnings.append(f"{p}: the DBC defines no messages")
    return db, strict, warnings


def overlapping_signals(message: Message) -> dict[str, tuple[str, ...]]:
    """Signal -> the signals it shares payload bits with, where cantools' strict check rejects that (the
    same multiplexer branch; signals of different branches of one multiplexer may share bits). Every pair,
    not only the first one cantools names; empty for a message whose signals do not overlap."""
    from pipeline.dbc.rules import field_bits

    by_name = {s.name: s for s in message.signals}
    found: dict[str, set[str]] = {}

    def place(bits: dict[int, str], name: str) -> None:
        for b in (8 * byte + bit for byte, bit in field_bits(by_name[name])):
            other = bits.get(b)
            if other is None:
                bits[b] = name
            elif other != name:
                found.setdefault(name, set()).add(other)
                found.setdefault(other, set()).add(name)

    def walk(bits: dict[int, str], tree: Sequence[Any]) -> None:  # cantools' Message._check_signal_tree
        for node in tree:
            if isinstance(node, dict):
                ((mux, children),) = node.items()
                place(bits, mux)
                base = dict(bits)
                for mux_id in sorted(children):
                    child = dict(base)
                    walk(child, children[mux_id])
                    bits.update(child)
            else:
                place(bits, node)

    walk({}, message.signal_tree)
    return {name: tuple(sorted(others)) for name, others in found.items()}


@dataclass
class BusDbcs:
    """Which DBCs apply to which bus: bus name -> DBCs, where bus '*' applies to every bus.

    A bus uses its own DBCs first, then the '*' ones; when two DBCs define the same frame id the first wins.
    """

    by_bus: dict[str, tuple[LoadedDbc, ...]] = field(default_factory=dict)

    def for_bus(self, bus: str) -> tuple[LoadedDbc, ...]:
        """The DBCs that decode frames of `bus`, in priority order."""
        own = self.by_bus.get(bus, ())
        if bus == ALL_BUSES:
            return own
        return own + self.by_bus.get(ALL_BUSES, ())

    def __iter__(self) -> Iterator[LoadedDbc]:
        seen: set[int] = set()
        for dbcs in self.by_bus.values():
            for d in dbcs:
                if id(d) not in seen:
                    seen.add(id(d))
                    yield d

    @property
    def warnings(self) -> list[str]:
        return [w for d in self for w in d.warnings]

    @property
    def sha256(self) -> dict[str, str]:
        """`bus=path` -> sha256 of every DBC in use (what write_messages records as provenance)."""
        return {f"{bus}={d.path}": d.sha256 for bus, dbcs in self.by_bus.items() for d in dbcs}

    def names_for(self, keys: pl.DataFrame | Iterable[tuple[str, int]], *, j1939: bool = False
                  ) -> dict[tuple[str, int], str]:
        """(bus, id) -> DBC message name for the keys a DBC knows (ids above 0x7FF are extended; with
        `j1939`, extended ids also match by PGN). For `n2c inspect`; decode_frames resolves the same way."""
        pairs = keys.select("bus", "id").iter_rows() if isinstance(keys, pl.DataFrame) else keys
        out: dict[tuple[str, int], str] = {}
        lookups: dict[str, MessageLookup] = {}
        for bus, fid in pairs:
            if bus not in lookups:
                lookups[bus] = MessageLookup(self.for_bus(bus), j1939=j1939, bus=bus)
            hit = lookups[bus].find(int(fid), int(fid) > 0x7FF) or lookups[bus].find(int(fid), True)
            if hit is not None:
                out[(bus, int(fid))] = hit[1].name
        return out


class MessageLookup:
    """Frame id -> (DBC, DbcMessage) for one bus: exact id first, then (J1939) the PGN.

    Within one DBC the last definition of an id wins (as in cantools); across DBCs the first DBC wins.
    """

    def __init__(self, dbcs: Sequence[LoadedDbc], *, j1939: bool = False, bus: str = "") -> None:
        self.j1939 = j1939
        self.warnings: list[str] = []
        self.exact: dict[int, tuple[LoadedDbc, DbcMessage]] = {}
        self.by_pgn: dict[int, tuple[LoadedDbc, DbcMessage]] = {}
        for d in dbcs:
            own = {m.frame_id | (EXT_FLAG if m.is_extended_frame else 0): (d, m) for m in d.messages}
            for k, v in own.items():
                self.exact.setdefault(k, v)
                if j1939 and k & EXT_FLAG:
                    pgn = j1939_pgn(k & 0x1FFFFFFF)
                    if pgn in self.by_pgn and self.by_pgn[pgn][1] is not v[1]:
                        self.warnings.append(
                            f"bus {bus}: J1939 PGN 0x{pgn:X} defined by {self.by_pgn[pgn][1].name} and "
                            f"{v[1].name}; frames matched by PGN use {self.by_pgn[pgn][1].name}"
                        )
                    self.by_pgn.setdefault(pgn, v)

    def find(self, frame_id: int, extended: bool) -> tuple[LoadedDbc, DbcMessage] | None:
        """The DBC message for a frame id, or None."""
        hit = self.exact.get(frame_id | (EXT_FLAG if extended else 0))
        if hit is None and self.j1939 and extended:
            hit = self.by_pgn.get(j1939_pgn(frame_id))
        return hit


def parse_dbc_spec(spec: str) -> tuple[str, str]:
    """Split a CLI spec `path` or `bus=path` into (bus, path); a bare path applies to every bus ('*')."""
    spec = spec.strip()
    if not spec:
        raise DbcError("empty DBC spec (expected 'path.dbc' or 'bus=path.dbc')")
    m = _BUS_SPEC.match(spec)
    if m and not Path(spec).exists():
        return m.group("bus"), m.group("path")
    return ALL_BUSES, spec


def load_dbcs(specs: Sequence[str]) -> BusDbcs:
    """Load DBCs named by CLI specs like `dbc/a.dbc` or `can0=dbc/a.dbc` into a BusDbcs; each file once."""
    if not specs:
        raise DbcError("no DBC given (expected at least one 'path.dbc' or 'bus=path.dbc')")
    cache: dict[str, LoadedDbc] = {}
    by_bus: dict[str, list[LoadedDbc]] = {}
    for spec in specs:
        bus, path = parse_dbc_spec(spec)
        key = os.path.realpath(path)
        if key not in cache:
            cache[key] = load_dbc(path)
        dbcs = by_bus.setdefault(bus, [])
        if cache[key] not in dbcs:
            dbcs.append(cache[key])
    return BusDbcs({bus: tuple(d) for bus, d in by_bus.items()})


def as_bus_dbcs(dbcs: BusDbcs | LoadedDbc | Database | Mapping[str, object]) -> BusDbcs:
    """Accept a BusDbcs, one DBC (LoadedDbc or cantools Database, all buses) or a mapping bus -> DBC(s)."""
    if isinstance(dbcs, BusDbcs):
        return dbcs
    if isinstance(dbcs, LoadedDbc) or _is_database(dbcs):
        return BusDbcs({ALL_BUSES: (_as_loaded(dbcs),)})
    if isinstance(dbcs, Mapping):
        out: dict[str, tuple[LoadedDbc, ...]] = {}
        for bus, v in dbcs.items():
            items = v if isinstance(v, (list, tuple)) else [v]
            out[str(bus)] = tuple(_as_loaded(x) for x in items)
        return BusDbcs(out)
    raise TypeError(f"expected BusDbcs, LoadedDbc, cantools Database or a mapping bus -> DBC, "
                    f"got {type(dbcs)}")


def _is_database(x: object) -> bool:
    """Whether `x` is a cantools Database (without importing cantools: if not imported, x is not one)."""
    can = sys.modules.get("cantools.database.can")
    return can is not None and isinstance(x, can.Database)


def _as_loaded(x: object) -> LoadedDbc:
    if isinstance(x, LoadedDbc):
        return x
    if _is_database(x):
        # An in-memory database has no file: identify it by the sha256 of its DBC text.
        try:
            text = x.as_dbc_string()
        except Exception:  # some databases (e.g. from ARXML) cannot be rendered as DBC
            text = repr(x)
        return LoadedDbc.of(x, "<memory>", hashlib.sha256(text.encode()).hexdigest())
    if isinstance(x, (str, os.PathLike)):
        return load_dbc(x)
    raise TypeError(f"expected a LoadedDbc, cantools Database or DBC path, got {type(x)}")


def describe_dbc(dbc: LoadedDbc) -> dict[str, Any]:
    """A JSON-ready description of a loaded DBC and every message plan in it (for `n2c inspect`)."""
    messages = []
    for msg in dbc.messages:
        try:
            messages.append(msg.plan().describe())
        except ValueError as e:
            messages.append({"name": msg.name, "frame_id": int(msg.frame_id), "error": str(e)})
    return {"path": dbc.path, "sha256": dbc.sha256, "strict": dbc.strict, "warnings": list(dbc.warnings),
            "messages": messages}
