"""A vehicle map checked against its DBC(s) or the Udacity export format: `check_vehicle` returns
human-readable problems (and warnings), `format_check_report` is what `n2c vehicle check` prints. Above the
signal map because only the CLI and `n2c dataset add` check maps; the stages only load them."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.vehicle.signal_map import (
    CANONICAL_CHANNELS,
    CORE_CHANNELS,
    CUSTOM_CHANNEL_PREFIX,
    DEFAULT_SOURCE,
    NORMALISE_MODES,
    REQUIRED_CONSTANTS,
    RESAMPLE_RULES,
    SOURCES,
    UNIT_FACTORS,
    VEHICLE_MAP,
    VEHICLE_SPEED_CHANNEL,
    WHEEL_SPEED_CHANNELS,
    Channel,
    Vehicle,
    load_vehicle_dbc,
    normalise_unit,
    suggest_names,
)

if TYPE_CHECKING:
    import cantools


def _signal_si_span(sig: Any, ch: Channel) -> tuple[float, float]:
    """The SI interval a DBC signal can carry: its [min|max] if given, else what its bits can hold."""
    lo, hi = sig.minimum, sig.maximum
    if lo is None or hi is None or lo == hi:
        if sig.is_float:
            return (-math.inf, math.inf)
        n = sig.length
        raw_lo, raw_hi = (-(2 ** (n - 1)), 2 ** (n - 1) - 1) if sig.is_signed else (0, 2**n - 1)
        lo, hi = sorted((raw_lo * sig.scale + sig.offset, raw_hi * sig.scale + sig.offset))
    a, b = lo * ch.scale + ch.offset, hi * ch.scale + ch.offset
    return (min(a, b), max(a, b))


def _check_constants(vehicle: Vehicle, problems: list[str]) -> None:
    for key in REQUIRED_CONSTANTS:
        if key not in vehicle.constants:
            problems.append(f"constant {key!r} is missing (the simulator, models and baselines need it)")
    for key, value in vehicle.constants.items():
        if not math.isfinite(value):
            problems.append(f"constant {key!r} is {value}, expected a finite number")
        elif key in REQUIRED_CONSTANTS and value <= 0:
            problems.append(f"constant {key!r} is {value:g}, expected a positive value")


def _check_channel_rules(ch: Channel, problems: list[str]) -> None:
    where = f"channel {ch.name!r}"
    canon = CANONICAL_CHANNELS.get(ch.name)
    if canon is None and not ch.name.startswith(CUSTOM_CHANNEL_PREFIX):
        problems.append(
            f"{where} is not a canonical channel{suggest_names(ch.name, CANONICAL_CHANNELS)}; "
            f"vehicle-specific channels must start with {CUSTOM_CHANNEL_PREFIX!r}"
        )
    if canon is not None:
        si = normalise_unit(ch.si_unit)
        alts = [normalise_unit(u) for u in canon.alt_si_units]
        if si != normalise_unit(canon.si_unit) and si not in alts:
            also = "".join(f" or {u!r}" for u in canon.alt_si_units)
            problems.append(
                f"{where} has si_unit {ch.si_unit!r} but the canonical unit is {canon.si_unit!r}{also}"
            )
        elif si in alts and canon.alt_normalise is not None and ch.normalisation != canon.alt_normalise:
            problems.append(f"{where}: si_unit {ch.si_unit!r} needs normalise {canon.alt_normalise!r} "
                            f"(got {ch.normalisation!r})")
    if ch.resample not in RESAMPLE_RULES:
        problems.append(
            f"{where}: unknown resample rule {ch.resample!r}{suggest_names(ch.resample, RESAMPLE_RULES)}; "
            f"expected one of {', '.join(RESAMPLE_RULES)}"
        )
    if ch.normalisation not in NORMALISE_MODES:
        problems.append(
            f"{where}: unknown normalise mode {ch.normalisation!r}"
            f"{suggest_names(ch.normalisation, NORMALISE_MODES)}; "
            f"expected one of {', '.join(NORMALISE_MODES)}"
        )
    if not (math.isfinite(ch.stale_s) and ch.stale_s > 0):
        problems.append(f"{where}: stale_s must be a positive number of seconds, got {ch.stale_s}")
    if not (math.isfinite(ch.scale) and ch.scale != 0):
        problems.append(f"{where}: scale must be a finite non-zero number, got {ch.scale}")
    if not math.isfinite(ch.offset):
        problems.append(f"{where}: offset must be a finite number, got {ch.offset}")
    lo, hi = ch.range
    if not (math.isfinite(lo) and math.isfinite(hi)):
        problems.append(f"{where}: range must hold two finite numbers, got [{lo}, {hi}]")
    elif lo >= hi:
        problems.append(f"{where}: range [{lo:g}, {hi:g}] is empty or reversed, expected lo < hi")
    elif ch.normalisation == "symmetric" and not (lo < 0 < hi):
        problems.append(f"{where}: normalise symmetric needs a range that contains 0, got [{lo:g}, {hi:g}]")
    factor = UNIT_FACTORS.get((normalise_unit(ch.unit), normalise_unit(ch.si_unit)))
    if (factor is not None and math.isfinite(ch.scale)
            and not math.isclose(abs(ch.scale), factor, rel_tol=1e-6)):
        problems.append(
            f"{where}: scale {ch.scale:g} does not convert {ch.unit} to {ch.si_unit}; "
            f"1 {ch.unit} = {factor:.12g} {ch.si_unit} (use a negative scale only to flip a sign convention)"
        )


def _check_channel_source(
    ch: Channel, vehicle: Vehicle, dbs: dict[str, cantools.database.Database], problems: list[str]
) -> None:
    where = f"channel {ch.name!r}"
    if ch.bus is not None and ch.bus not in vehicle.bus_dbcs:
        problems.append(
            f"{where}: bus {ch.bus!r} is not declared under buses{suggest_names(ch.bus, vehicle.bus_dbcs)}"
        )
        return
    buses = [ch.bus] if ch.bus is not None else list(vehicle.bus_dbcs)
    searched = [dbs[b] for b in buses if b in dbs]
    if not searched:
        return  # the DBC problem is already reported
    message = None
    for db in searched:
        try:
            message = db.get_message_by_name(ch.message)
            break
        except KeyError:
            continue
    on = f"bus {ch.bus}" if ch.bus is not None else "any bus"
    if message is None:
        names = sorted({m.name for db in searched for m in db.messages})
        problems.append(
            f"{where}: message {ch.message!r} is not in the DBC of {on}{suggest_names(ch.message, names)}"
        )
        return
    sig = next((s for s in message.signals if s.name == ch.signal), None)
    if sig is None:
        elsewhere = sorted(
            {m.name for db in searched for m in db.messages for s in m.signals if s.name == ch.signal}
        )
        hint = f"; signal {ch.signal!r} is in message(s) {', '.join(elsewhere)}" if elsewhere else ""
        problems.append(
            f"{where}: message {ch.message} has no signal {ch.signal!r}"
            f"{suggest_names(ch.signal, [s.name for s in message.signals])}{hint}"
        )
        return
    from pipeline.dbc.load import overlapping_signals

    others = overlapping_signals(message).get(sig.name)
    if others:
        problems.append(
            f"{where}: signal {sig.name} of message {message.name} overlaps {', '.join(others)} in the DBC "
            f"(which loads only with strict=False), so its decoded values are not its own: map a signal that "
            "does not overlap, or fix the DBC"
        )
    dbc_unit = sig.unit or ""
    if dbc_unit and normalise_unit(dbc_unit) != normalise_unit(ch.unit):
        problems.append(
            f"{where}: unit {ch.unit!r} does not match the DBC unit {dbc_unit!r} of {ch.dbc_signal}"
        )
    lo, hi = ch.range
    if math.isfinite(lo) and math.isfinite(hi) and lo < hi and math.isfinite(ch.scale) and ch.scale != 0:
        span_lo, span_hi = _signal_si_span(sig, ch)
        if hi < span_lo or lo > span_hi:
            problems.append(
                f"{where}: range [{lo:g}, {hi:g}] {ch.si_unit} lies outside what {ch.dbc_signal} can carry "
                f"([{span_lo:g}, {span_hi:g}] {ch.si_unit} after scale/offset)"
            )


def _check_csv_source(ch: Channel, problems: list[str]) -> None:
    """A udacity_csv channel: FILE.COLUMN must be a numeric column udacity.bagdump reads, in its unit."""
    from pipeline.udacity.format import UDACITY_SIGNAL_UNITS

    where = f"channel {ch.name!r}"
    fname = f"{ch.message}.csv"
    cols = UDACITY_SIGNAL_UNITS.get(fname)
    if cols is None:
        stems = [f[:-4] for f in UDACITY_SIGNAL_UNITS]
        problems.append(f"{where}: {ch.dbc_signal}: {fname} is not a signal file of the udacity export"
                        f"{suggest_names(ch.message, stems)}; expected one of {', '.join(stems)}")
        return
    unit = cols.get(ch.signal)
    if unit is None:
        problems.append(f"{where}: {fname} has no signal column {ch.signal!r}"
                        f"{suggest_names(ch.signal, cols)}; its signal columns are {', '.join(cols)}")
        return
    if normalise_unit(unit) != normalise_unit(ch.unit):
        problems.append(
            f"{where}: unit {ch.unit!r} does not match the export's unit {unit!r} of {ch.dbc_signal}"
        )


def _check_speed_channels(vehicle: Vehicle, problems: list[str]) -> None:
    """Core speed: all four wheel speeds, or `vehicle_speed` instead (never a partial set with it)."""
    mapped = [w for w in WHEEL_SPEED_CHANNELS if w in vehicle.channels]
    if VEHICLE_SPEED_CHANNEL in vehicle.channels and not mapped:
        return
    for name in WHEEL_SPEED_CHANNELS:
        if name not in vehicle.channels:
            hint = (f" (with {VEHICLE_SPEED_CHANNEL!r} mapped, map all four wheel speeds or none)"
                    if VEHICLE_SPEED_CHANNEL in vehicle.channels
                    else "" if mapped else f"; nor is {VEHICLE_SPEED_CHANNEL!r}, which may replace all four")
            problems.append(
                f"canonical channel {name!r} ({CANONICAL_CHANNELS[name].meaning}) is not mapped{hint}"
            )


def check_vehicle(vehicle: Vehicle, warnings: list[str] | None = None) -> list[str]:
    """Validate a vehicle map against its DBC(s) or its CSV export format; every problem is one clear
    sentence (empty list = valid). The DBC loader's warnings (a DBC loaded with strict=False, a dialect
    normalised) are appended to `warnings` when given: they do not fail the check."""
    problems: list[str] = []
    dbs: dict[str, cantools.database.Database] = {}
    if vehicle.source not in SOURCES:
        return [f"source {vehicle.source!r} is not one of {', '.join(SOURCES)}"]
    for bus, dbc_path in vehicle.bus_dbcs.items():
        if not dbc_path.is_file():
            problems.append(f"bus {bus!r}: DBC file {dbc_path} does not exist")
            continue
        if (vehicle.path.name == VEHICLE_MAP
                and not dbc_path.resolve().is_relative_to(vehicle.path.parent.resolve())):
            problems.append(
                f"bus {bus!r}: DBC file {dbc_path} lies outside the vehicle folder {vehicle.path.parent}/; "
                "copy it in (the stages depend on that folder, so an edit outside it would go unseen)"
            )
        try:
            loaded = load_vehicle_dbc(dbc_path)
            dbs[bus] = loaded.db
        except ValueError as e:  # pipeline.dbc.DbcError: names the file and why
            problems.append(f"bus {bus!r}: {e}")
            continue
        except Exception as e:  # what cantools raises where the file changed while it was read
            problems.append(f"bus {bus!r}: DBC file {dbc_path} cannot be loaded: {e}")
            continue
        if warnings is not None:
            warnings.extend(f"bus {bus!r}: {w}" for w in loaded.warnings)
    _check_constants(vehicle, problems)
    _check_speed_channels(vehicle, problems)
    for name in CORE_CHANNELS:
        if name not in vehicle.channels and name not in WHEEL_SPEED_CHANNELS:
            problems.append(f"canonical channel {name!r} ({CANONICAL_CHANNELS[name].meaning}) is not mapped")
    for ch in vehicle.channels.values():
        _check_channel_rules(ch, problems)
        if vehicle.source == "udacity_csv":
            _check_csv_source(ch, problems)
        else:
            _check_channel_source(ch, vehicle, dbs, problems)
    return problems


# ----------------------------------------------------------------------------------------------------
# Report (printed by `n2c vehicle check`, pipeline/cli/vehicle.py)
# ----------------------------------------------------------------------------------------------------


def format_check_report(vehicle: Vehicle | None, problems: list[str], path: str | Path | None = None,
                        warnings: list[str] | tuple[str, ...] = ()) -> str:
    """The text `n2c vehicle check` prints: the map as understood, the DBC loader's warnings, then OK or the
    numbered problems."""
    lines: list[str] = []
    title = path if path is not None else (vehicle.path if vehicle is not None else "?")
    lines.append(f"n2c vehicle check: {title}")
    if vehicle is not None:
        lines.append(f"vehicle  {vehicle.name}: {vehicle.description}")
        if vehicle.source != DEFAULT_SOURCE:
            lines.append(f"source   {vehicle.source}: {SOURCES.get(vehicle.source, '?')}")
        for bus, dbc in vehicle.bus_dbcs.items():
            lines.append(f"bus      {bus} -> {dbc}")
        consts = ", ".join(f"{k}={v:g}" for k, v in vehicle.constants.items())
        wrapped = textwrap.wrap(consts, width=106, initial_indent="  ", subsequent_indent="  ")
        lines.append(f"constants {len(vehicle.constants)}:")
        lines.extend(wrapped)
        lines.append(f"channels {len(vehicle.channels)}:")
        width = max((len(n) for n in vehicle.channels), default=0)
        for ch in vehicle.channels.values():
            flags = "required" if ch.required else "optional"
            lines.append(
                f"  {ch.name:<{width}} <- {ch.dbc_signal} "
                f"[{ch.unit} -> {ch.si_unit}, x{ch.scale:g}{ch.offset:+g}]"
                f" range [{ch.range[0]:g}, {ch.range[1]:g}] {ch.resample}, stale {ch.stale_s:g} s,"
                f" normalise {ch.normalisation}, {flags}" + (f", bus {ch.bus}" if ch.bus else "")
            )
    lines.extend(f"warning: {w}" for w in warnings)
    if problems:
        lines.append(f"FAILED: {len(problems)} problem(s):")
        lines.extend(f"  {i}. {p}" for i, p in enumerate(problems, 1))
    else:
        against = (
            "its DBC(s)" if vehicle is None or vehicle.source == "can" else f"the {vehicle.source} format"
        )
        lines.append(f"OK: the map is consistent with {against}.")
    return "\n".join(lines) + "\n"
