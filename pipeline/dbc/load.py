"""Load DBC files with cantools (strict first, lenient on failure) and map CAN buses to their DBCs.

Real-world DBCs are often imperfect (overlapping signals, signals past the DLC, duplicate ids). We try
``strict=True`` first; if cantools rejects the file we reload it with ``strict=False`` and keep the strict
error as a warning, so the CLI can show it and decoding still goes ahead.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from pipeline._startup import lazy_import

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

ALL_BUSES = "*"
_BUS_SPEC = re.compile(r"^(?P<bus>[A-Za-z0-9_.:\-]+)=(?P<path>.+)$")


class DbcError(ValueError):
    """A DBC that cannot be used at all (missing, unreadable, not a CAN database): names the file and why."""


@dataclass(frozen=True)
class LoadedDbc:
    """A cantools CAN database with the file it came from, its sha256 and the loader's warnings."""

    db: Database
    path: str
    sha256: str
    warnings: tuple[str, ...] = ()
    strict: bool = True

    @property
    def name(self) -> str:
        return Path(self.path).stem


class _Collect(logging.Handler):
    """Collects cantools' log warnings (e.g. 'Overwriting message ...') raised while a file loads."""

    def __init__(self) -> None:
        super().__init__(level=logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def load_dbc(path: str | os.PathLike[str]) -> LoadedDbc:
    """Load one DBC with cantools: strict, else lenient with the strict error as a warning; DbcError if neither."""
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
    kw: dict[str, str] = {}
    if p.suffix.lower() == ".dbc":
        try:
            raw.decode("utf-8")
            kw["encoding"] = "utf-8"
        except UnicodeDecodeError:
            kw["encoding"] = "cp1252"

    logger = logging.getLogger("cantools")
    handler = _Collect()
    logger.addHandler(handler)
    try:
        warnings: list[str] = []
        strict = True
        try:
            db = cantools.database.load_file(str(p), strict=True, **kw)
        except Exception as strict_error:  # cantools raises many types (ParseError, Error, UnicodeError, ...)
            strict = False
            try:
                db = cantools.database.load_file(str(p), strict=False, **kw)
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
    return LoadedDbc(db=db, path=str(p), sha256=sha, warnings=tuple(warnings), strict=strict)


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


EXT_FLAG = 0x80000000


class MessageLookup:
    """Frame id -> (DBC, cantools Message) for one bus: exact id first, then (J1939) the PGN.

    Within one DBC the last definition of an id wins (as in cantools); across DBCs the first DBC wins.
    """

    def __init__(self, dbcs: Sequence[LoadedDbc], *, j1939: bool = False, bus: str = "") -> None:
        self.j1939 = j1939
        self.warnings: list[str] = []
        self.exact: dict[int, tuple[LoadedDbc, Message]] = {}
        self.by_pgn: dict[int, tuple[LoadedDbc, Message]] = {}
        for d in dbcs:
            own = {int(m.frame_id) | (EXT_FLAG if m.is_extended_frame else 0): (d, m) for m in d.db.messages}
            for k, v in own.items():
                self.exact.setdefault(k, v)
                if j1939 and k & EXT_FLAG:
                    pgn = _pgn(k & 0x1FFFFFFF)
                    if pgn in self.by_pgn and self.by_pgn[pgn][1] is not v[1]:
                        self.warnings.append(
                            f"bus {bus}: J1939 PGN 0x{pgn:X} defined by {self.by_pgn[pgn][1].name} and "
                            f"{v[1].name}; frames matched by PGN use {self.by_pgn[pgn][1].name}"
                        )
                    self.by_pgn.setdefault(pgn, v)

    def find(self, frame_id: int, extended: bool) -> tuple[LoadedDbc, Message] | None:
        """The DBC message for a frame id, or None."""
        hit = self.exact.get(frame_id | (EXT_FLAG if extended else 0))
        if hit is None and self.j1939 and extended:
            hit = self.by_pgn.get(_pgn(frame_id))
        return hit


def _pgn(frame_id: int) -> int:
    pgn = (frame_id >> 8) & 0x3FFFF
    return pgn & 0x3FF00 if ((pgn >> 8) & 0xFF) < 240 else pgn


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
    """Load the DBCs named by CLI specs like `dbc/a.dbc` or `can0=dbc/a.dbc` into a BusDbcs; each file once."""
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
    """Accept a BusDbcs, one DBC (LoadedDbc or cantools Database, for every bus) or a mapping bus -> DBC(s)."""
    if isinstance(dbcs, BusDbcs):
        return dbcs
    if isinstance(dbcs, (LoadedDbc, Database)):
        return BusDbcs({ALL_BUSES: (_as_loaded(dbcs),)})
    if isinstance(dbcs, Mapping):
        out: dict[str, tuple[LoadedDbc, ...]] = {}
        for bus, v in dbcs.items():
            items = v if isinstance(v, (list, tuple)) else [v]
            out[str(bus)] = tuple(_as_loaded(x) for x in items)
        return BusDbcs(out)
    raise TypeError(f"expected BusDbcs, LoadedDbc, cantools Database or a mapping bus -> DBC, got {type(dbcs)}")


def _as_loaded(x: object) -> LoadedDbc:
    if isinstance(x, LoadedDbc):
        return x
    if isinstance(x, Database):
        # An in-memory database has no file: identify it by the sha256 of its DBC text.
        try:
            text = x.as_dbc_string()
        except Exception:  # some databases (e.g. from ARXML) cannot be rendered as DBC
            text = repr(x)
        return LoadedDbc(db=x, path="<memory>", sha256=hashlib.sha256(text.encode()).hexdigest())
    if isinstance(x, (str, os.PathLike)):
        return load_dbc(x)
    raise TypeError(f"expected a LoadedDbc, cantools Database or DBC path, got {type(x)}")
