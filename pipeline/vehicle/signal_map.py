"""The signal map of a vehicle (`dbc/<vehicle>.yaml`): canonical channel <- source signal, unit, range, rules.

A vehicle is a DBC plus this map (contract: docs/vehicle-map.md), or, with `source: udacity_csv`, a map
whose signals are `<file stem>.<column>` of a udacity-driving-reader CSV export (no DBC). `load_vehicle`
parses the YAML and reports every structural problem at once. Checking a map against its DBC(s) or the
export format is `pipeline.project.vehicle_check` (what `n2c vehicle check` and `n2c dataset add` run).

`Channel.to_si`, `from_si`, `clip`, `normalise` and `denormalise` accept numpy arrays (and scalars),
polars Series and polars Expr alike and return the same kind, so they work inside lazy queries.
"""

from __future__ import annotations

import difflib
import functools
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import yaml

from pipeline.core.startup import lazy_import

if TYPE_CHECKING:  # cantools (with python-can, asammdf, pandas) is loaded only where a DBC is parsed
    import cantools

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

WHEEL_CHANNELS = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")
VEHICLE_SPEED_CHANNEL = "vehicle_speed"  # m/s; feeds speed_mps when the map has no wheel speeds

# ----------------------------------------------------------------------------------------------------
# Vocabulary
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CanonicalChannel:
    """One entry of the fixed channel vocabulary every stage relies on."""

    si_unit: str
    core: bool  # every vehicle map must provide it
    meaning: str
    alt_si_units: tuple[str, ...] = ()  # other accepted SI units (each with its normalise mode below)
    alt_normalise: str | None = None  # the normalise mode an alternative si_unit requires


CANONICAL_CHANNELS: dict[str, CanonicalChannel] = {
    "wheel_speed_fl": CanonicalChannel("m/s", True, "front-left wheel speed"),
    "wheel_speed_fr": CanonicalChannel("m/s", True, "front-right wheel speed"),
    "wheel_speed_rl": CanonicalChannel("m/s", True, "rear-left wheel speed"),
    "wheel_speed_rr": CanonicalChannel("m/s", True, "rear-right wheel speed"),
    "steering_wheel_angle": CanonicalChannel("rad", True, "steering wheel angle, ISO 8855: positive = left"),
    "throttle": CanonicalChannel("1", True, "accelerator pedal position 0..1"),
    "brake": CanonicalChannel("Pa", True, "brake (master-cylinder) pressure, or pedal position (si_unit 1)",
                              alt_si_units=("1",), alt_normalise="unit"),
    "steering_torque": CanonicalChannel("N.m", True, "driver steering column torque, positive = left"),
    "yaw_rate": CanonicalChannel("rad/s", False, "yaw rate, positive = counter-clockwise"),
    "accel_lon": CanonicalChannel("m/s^2", False, "longitudinal acceleration, positive = forward"),
    "accel_lat": CanonicalChannel("m/s^2", False, "lateral acceleration, positive = left"),
    "steering_rate": CanonicalChannel("rad/s", False, "steering wheel angular rate, positive = left"),
    "vehicle_speed": CanonicalChannel(
        "m/s", False, "vehicle speed; replaces the four wheel speeds for speed_mps"
    ),
}
CORE_CHANNELS: tuple[str, ...] = tuple(n for n, c in CANONICAL_CHANNELS.items() if c.core)
WHEEL_SPEED_CHANNELS: tuple[str, ...] = WHEEL_CHANNELS  # or VEHICLE_SPEED_CHANNEL in place of all four
CUSTOM_CHANNEL_PREFIX = "x_"  # vehicle-specific extra channels must carry this prefix

RESAMPLE_RULES: dict[str, str] = {
    "linear": "linear interpolation between samples (continuous signals)",
    "hold": "zero-order hold of the last sample (discrete signals)",
}
NORMALISE_MODES: dict[str, str] = {
    "none": "values unchanged",
    "unit": "[lo, hi] -> [0, 1], clipped",
    "symmetric": "x / max(|lo|, |hi|) -> [-1, 1], 0 stays 0, clipped",
}

REQUIRED_CONSTANTS: tuple[str, ...] = (
    "mass_kg",
    "wheelbase_m",
    "steering_ratio",
    "wheel_radius_m",
    "max_steering_wheel_angle_rad",
)

# Where a map's channels come from: `signal` is MESSAGE.SIGNAL of the DBC(s) under `buses` (can), or
# FILE.COLUMN of a udacity-driving-reader export folder, read by pipeline.udacity.bagdump (udacity_csv).
SOURCES: dict[str, str] = {
    "can": "CAN frames decoded with the DBC(s) under buses; signal = MESSAGE.SIGNAL",
    "udacity_csv": "udacity-driving-reader CSV export (udacity.bagdump); signal = FILE.COLUMN, no DBC",
}
DEFAULT_SOURCE = "can"

_TOP_KEYS = ("name", "description", "source", "buses", "constants", "channels")
_CHANNEL_REQUIRED_KEYS = ("signal", "unit", "si_unit", "range", "resample", "stale_s")
_CHANNEL_OPTIONAL_KEYS = ("bus", "scale", "offset", "required", "normalise")

# Unit spellings that mean the same thing (compared case-insensitively).
_UNIT_ALIASES: dict[str, str] = {
    "kph": "km/h",
    "km/hr": "km/h",
    "kmh": "km/h",
    "nm": "n.m",
    "n·m": "n.m",
    "n*m": "n.m",
    "n m": "n.m",
    "n-m": "n.m",
    "degree": "deg",
    "degrees": "deg",
    "°": "deg",
    "deg/sec": "deg/s",
    "°/s": "deg/s",
    "rad/sec": "rad/s",
    "m/s2": "m/s^2",
    "m/s²": "m/s^2",
    "m/s/s": "m/s^2",
    "mps": "m/s",
    "": "",
}

# Exact factors between decoded and SI units: |scale| of a channel converting `unit` -> `si_unit` must match.
UNIT_FACTORS: dict[tuple[str, str], float] = {
    ("km/h", "m/s"): 1 / 3.6,
    ("mph", "m/s"): 0.44704,
    ("m/s", "m/s"): 1.0,
    ("deg", "rad"): math.pi / 180,
    ("rad", "rad"): 1.0,
    ("deg/s", "rad/s"): math.pi / 180,
    ("rad/s", "rad/s"): 1.0,
    ("bar", "pa"): 1e5,
    ("mbar", "pa"): 100.0,
    ("hpa", "pa"): 100.0,
    ("kpa", "pa"): 1e3,
    ("psi", "pa"): 6894.757293168361,
    ("pa", "pa"): 1.0,
    ("g", "m/s^2"): 9.80665,
    ("m/s^2", "m/s^2"): 1.0,
    ("n.m", "n.m"): 1.0,
    ("%", "1"): 0.01,
    ("1", "1"): 1.0,
}


def normalise_unit(unit: str) -> str:
    """Canonical spelling of a unit for comparison ('Deg' == 'deg', 'Nm' == 'N.m', 'kph' == 'km/h')."""
    u = unit.strip().lower()
    return _UNIT_ALIASES.get(u, u)


# ----------------------------------------------------------------------------------------------------
# Channel and Vehicle
# ----------------------------------------------------------------------------------------------------

Values = TypeVar("Values", np.ndarray, "pl.Series", "pl.Expr", float)  # polars named: no import


def _is_polars(values: Any) -> bool:
    """A polars Series or Expr (never true while polars is not loaded: no import just to ask)."""
    return "polars" in sys.modules and isinstance(values, (pl.Series, pl.Expr))


def _as_float(values: Any) -> Any:
    if _is_polars(values):
        return values.cast(pl.Float64)
    return np.asarray(values, dtype=np.float64)


def _clip(values: Any, lo: float, hi: float) -> Any:
    if _is_polars(values):
        return values.clip(lo, hi)
    return np.clip(values, lo, hi)


@dataclass(frozen=True)
class Channel:
    """One canonical channel: where it comes from in the DBC and how it becomes SI and normalised."""

    name: str
    message: str
    signal: str
    bus: str | None
    unit: str
    si_unit: str
    scale: float
    offset: float
    range: tuple[float, float]
    resample: str
    stale_s: float
    required: bool
    normalisation: str  # YAML key `normalise`; named apart from the `normalise()` method

    @property
    def dbc_signal(self) -> str:
        """The source as written in the map: MESSAGE.SIGNAL."""
        return f"{self.message}.{self.signal}"

    def to_si(self, values: Values) -> Values:
        """Decoded DBC value -> SI: `values * scale + offset` (float64)."""
        return _as_float(values) * self.scale + self.offset

    def from_si(self, values_si: Values) -> Values:
        """SI -> decoded DBC value, the inverse of `to_si` (the simulator encodes with it)."""
        return (_as_float(values_si) - self.offset) / self.scale

    def clip(self, values_si: Values) -> Values:
        """Clip SI values to `range` (NaN/null stay NaN/null)."""
        lo, hi = self.range
        return _clip(_as_float(values_si), lo, hi)

    def count_out_of_range(self, values_si: np.ndarray | pl.Series) -> int:
        """How many SI values lie outside `range` (NaN/null are not counted)."""
        lo, hi = self.range
        if isinstance(values_si, pl.Series):
            s = values_si.cast(pl.Float64)
            return int((((s < lo) | (s > hi)) & s.is_not_nan()).sum() or 0)  # polars orders NaN above all
        a = np.asarray(values_si, dtype=np.float64)
        return int(np.count_nonzero((a < lo) | (a > hi)))

    def _half_span(self) -> float:
        return max(abs(self.range[0]), abs(self.range[1]))

    def normalise(self, values_si: Values) -> Values:
        """SI -> normalised per `normalisation`: unit [lo,hi]->[0,1], symmetric x/max|range| -> [-1,1],
        both clipped; `none` returns the values unchanged (as float64)."""
        lo, hi = self.range
        x = _as_float(values_si)
        if self.normalisation == "unit":
            return (_clip(x, lo, hi) - lo) / (hi - lo)
        if self.normalisation == "symmetric":
            return _clip(x, lo, hi) / self._half_span()
        if self.normalisation == "none":
            return x
        raise ValueError(f"channel {self.name}: unknown normalise mode {self.normalisation!r}")

    def denormalise(self, values_norm: Values) -> Values:
        """Normalised -> SI, the inverse of `normalise` (model outputs back to physical commands)."""
        lo, hi = self.range
        y = _as_float(values_norm)
        if self.normalisation == "unit":
            return y * (hi - lo) + lo
        if self.normalisation == "symmetric":
            return y * self._half_span()
        if self.normalisation == "none":
            return y
        raise ValueError(f"channel {self.name}: unknown normalise mode {self.normalisation!r}")


@dataclass(frozen=True)
class Vehicle:
    """A vehicle: its DBC per bus (none for a CSV source), its constants (SI) and its canonical channels."""

    name: str
    description: str
    path: Path
    bus_dbcs: dict[str, Path]
    constants: dict[str, float]
    channels: dict[str, Channel] = field(default_factory=dict)
    source: str = DEFAULT_SOURCE  # a key of SOURCES

    @property
    def required_channels(self) -> list[str]:
        """Channels whose gaps split the timeline into segments."""
        return [n for n, c in self.channels.items() if c.required]

    def databases(self) -> dict[str, cantools.database.Database]:
        """The cantools database of every bus, loaded as every n2c stage loads DBCs (pipeline.dbc.load_dbc:
        strict, else lenient; dialects normalised), cached per file."""
        return {bus: load_vehicle_dbc(p).db for bus, p in self.bus_dbcs.items()}

    def channels_by_message(self) -> dict[tuple[str | None, str], list[Channel]]:
        """Channels grouped by (bus or None, message): what a decoder must decode to fill the timeline."""
        out: dict[tuple[str | None, str], list[Channel]] = {}
        for ch in self.channels.values():
            out.setdefault((ch.bus, ch.message), []).append(ch)
        return out


class VehicleMapError(ValueError):
    """A vehicle map that cannot be read into a `Vehicle`; `problems` lists every reason."""

    def __init__(self, path: str | Path, problems: list[str]):
        self.path = Path(path)
        self.problems = list(problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"{self.path}: invalid vehicle map ({len(self.problems)} problem(s)):\n{lines}")


@functools.lru_cache(maxsize=32)
def _load_dbc_cached(path: str, mtime_ns: int, size: int) -> Any:
    from pipeline.dbc import load_dbc  # lazy: stages that only read the map need no DBC loader

    return load_dbc(path)


def load_vehicle_dbc(path: str | Path) -> Any:
    """The `pipeline.dbc.LoadedDbc` of a DBC file (n2c's one loading policy: strict, else lenient with the
    overlapping signals as a warning; dialects normalised; the compiled-DBC cache), cached per file content
    stamp (path, mtime, size). Raises pipeline.dbc.DbcError (a ValueError) for a DBC that cannot be used."""
    p = Path(path).resolve()
    st = p.stat()
    return _load_dbc_cached(str(p), st.st_mtime_ns, st.st_size)


# ----------------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------------


def suggest_names(word: str, candidates: Any, n: int = 3) -> str:
    close = difflib.get_close_matches(word, list(candidates), n=n, cutoff=0.6)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


def _number(value: Any) -> float | None:
    """A YAML number, also accepting strings like '1e5' that PyYAML (YAML 1.1) leaves as text."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def _parse_channel(name: str, raw: Any, problems: list[str], source: str = DEFAULT_SOURCE) -> Channel | None:
    where = f"channel {name!r}"
    if not isinstance(raw, Mapping):
        problems.append(f"{where}: expected a mapping of keys (signal, unit, ...), got {type(raw).__name__}")
        return None
    n_before = len(problems)
    known = _CHANNEL_REQUIRED_KEYS + _CHANNEL_OPTIONAL_KEYS
    for key in raw:
        if key not in known:
            problems.append(f"{where}: unknown key {key!r}{suggest_names(str(key), known)}")
    for key in _CHANNEL_REQUIRED_KEYS:
        if key not in raw:
            problems.append(f"{where}: missing required key {key!r}")
    if len(problems) > n_before and any("missing required key" in p for p in problems[n_before:]):
        return None

    signal_ref = raw["signal"]
    message = signal = ""
    if not isinstance(signal_ref, str) or signal_ref.count(".") != 1 or "" in signal_ref.split("."):
        form = ("'FILE.COLUMN' of the CSV export (e.g. steering.speed)" if source == "udacity_csv"
                else "'MESSAGE.SIGNAL' as in the DBC")
        problems.append(f"{where}: signal must be {form}, got {signal_ref!r}")
    else:
        message, signal = signal_ref.split(".")

    def num(key: str, default: float | None = None) -> float:
        if key not in raw:
            return float(default) if default is not None else math.nan
        v = _number(raw[key])
        if v is None:
            problems.append(f"{where}: {key} must be a number, got {raw[key]!r}")
            return math.nan
        return v

    scale = num("scale", 1.0)
    offset = num("offset", 0.0)
    stale_s = num("stale_s")
    rng_raw = raw["range"]
    rng = (math.nan, math.nan)
    if not isinstance(rng_raw, (list, tuple)) or len(rng_raw) != 2:
        problems.append(f"{where}: range must be a list [lo, hi] in SI units, got {rng_raw!r}")
    else:
        lo, hi = _number(rng_raw[0]), _number(rng_raw[1])
        if lo is None or hi is None:
            problems.append(f"{where}: range must hold two numbers, got {rng_raw!r}")
        else:
            rng = (lo, hi)
    bus = raw.get("bus")
    if bus is not None and source != "can":
        problems.append(f"{where}: bus is only for source can; a {source} map has no buses")
    elif bus is not None and not isinstance(bus, str):
        problems.append(f"{where}: bus must be an interface name such as 'can0', got {bus!r}")
        bus = str(bus)
    required = raw.get("required", False)
    if not isinstance(required, bool):
        problems.append(f"{where}: required must be true or false, got {required!r}")
        required = bool(required)
    return Channel(
        name=name,
        message=message,
        signal=signal,
        bus=bus,
        unit=str(raw["unit"]),
        si_unit=str(raw["si_unit"]),
        scale=scale,
        offset=offset,
        range=rng,
        resample=str(raw["resample"]),
        stale_s=stale_s,
        required=required,
        normalisation=str(raw.get("normalise", "none")),
    )


VEHICLE_MAP = "vehicle.yaml"  # the signal map's name inside a vehicle folder dbc/<vehicle>/


def vehicle_map_path(path: str | Path) -> Path:
    """The signal map of a vehicle: `dbc/<vehicle>/` (its folder) means `dbc/<vehicle>/vehicle.yaml`."""
    p = Path(path)
    return p / VEHICLE_MAP if p.is_dir() else p


def load_vehicle(path: str | Path) -> Vehicle:
    """Read a vehicle map YAML (or a vehicle folder holding `vehicle.yaml`) into a `Vehicle`; raise
    `VehicleMapError` listing every structural problem.

    DBC paths are resolved relative to the YAML file. Semantic checks against the DBC are in
    `check_vehicle`, so a map that loads may still have problems.
    """
    p = vehicle_map_path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise VehicleMapError(p, [f"file {p} does not exist"]) from None
    except OSError as e:
        raise VehicleMapError(p, [f"file {p} cannot be read: {e}"]) from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise VehicleMapError(p, [f"not valid YAML{at}: {getattr(e, 'problem', None) or e}"]) from None

    problems: list[str] = []
    if not isinstance(doc, Mapping):
        raise VehicleMapError(
            p, [f"expected a mapping with keys {', '.join(_TOP_KEYS)}, got {type(doc).__name__}"]
        )
    for key in doc:
        if key not in _TOP_KEYS:
            problems.append(f"unknown top-level key {key!r}{suggest_names(str(key), _TOP_KEYS)}")
    source = doc.get("source", DEFAULT_SOURCE)
    if source not in SOURCES:
        problems.append(f"source must be one of {', '.join(SOURCES)}, got {source!r}"
                        f"{suggest_names(str(source), SOURCES)}")
        source = DEFAULT_SOURCE
    for key in ("name", "buses", "channels") if source == "can" else ("name", "channels"):
        if key not in doc:
            problems.append(f"missing top-level key {key!r}")
    if source != "can" and "buses" in doc:
        problems.append(f"buses: a source {source} map reads {SOURCES[source].split(';')[0]}, not CAN; "
                        "remove buses (there is no DBC)")

    name = doc.get("name")
    if "name" in doc and (not isinstance(name, str) or not name):
        problems.append(f"name must be a non-empty string, got {name!r}")

    bus_dbcs: dict[str, Path] = {}
    buses = doc.get("buses", {})
    if source != "can":
        pass
    elif not isinstance(buses, Mapping) or not buses:
        problems.append("buses must map each log interface name (e.g. can0) to a DBC file")
    else:
        for bus, dbc in buses.items():
            if not isinstance(dbc, str) or not dbc:
                problems.append(f"bus {bus!r}: expected a DBC file name, got {dbc!r}")
                continue
            dbc_path = Path(dbc)
            bus_dbcs[str(bus)] = dbc_path if dbc_path.is_absolute() else p.parent / dbc_path

    constants: dict[str, float] = {}
    raw_constants = doc.get("constants", {}) or {}
    if not isinstance(raw_constants, Mapping):
        problems.append("constants must be a mapping name_unit: number")
    else:
        for key, value in raw_constants.items():
            v = _number(value)
            if v is None:
                problems.append(f"constant {key!r} must be a number, got {value!r}")
            else:
                constants[str(key)] = v

    channels: dict[str, Channel] = {}
    raw_channels = doc.get("channels", {})
    if not isinstance(raw_channels, Mapping):
        problems.append("channels must be a mapping canonical_name: {signal, unit, ...}")
    else:
        for ch_name, raw in raw_channels.items():
            ch = _parse_channel(str(ch_name), raw, problems, source)
            if ch is not None:
                channels[ch.name] = ch

    if problems:
        raise VehicleMapError(p, problems)
    return Vehicle(
        name=str(name),
        description=str(doc.get("description", "") or ""),
        path=p,
        bus_dbcs=bus_dbcs,
        constants=constants,
        channels=channels,
        source=str(source),
    )
