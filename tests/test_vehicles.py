"""Vehicle map (dbc/kia_soul_ev/vehicle.yaml + vehicle/signal_map.py): load, check, convert, normalise.

Truth is independent of the code under test: cantools encodes/decodes the frames, conversions are checked
against analytic values (36 km/h = 10 m/s, 90 deg = pi/2 rad, 1 bar = 1e5 Pa), and every check_vehicle
problem is provoked by a deliberate mutation of the real map.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import cantools
import numpy as np
import polars as pl
import pytest
import yaml

from pipeline.cli.vehicle import vehicle_check
from pipeline.project.vehicle_check import check_vehicle, format_check_report
from pipeline.vehicle.signal_map import (
    CANONICAL_CHANNELS,
    CORE_CHANNELS,
    VehicleMapError,
    load_vehicle,
)

ROOT = Path(__file__).resolve().parents[1]
YAML_PATH = ROOT / "dbc" / "kia_soul_ev" / "vehicle.yaml"
DBC_PATH = ROOT / "dbc" / "kia_soul_ev" / "kia_soul_ev.dbc"
MKZ_PATH = ROOT / "dbc" / "lincoln_mkz" / "vehicle.yaml"


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(YAML_PATH)


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC_PATH, strict=True)


def _write_map(tmp_path: Path, mutate, source: Path = YAML_PATH) -> Path:
    """Copy a real map into tmp_path (DBC paths made absolute), apply `mutate(doc)`, return the file."""
    doc = yaml.safe_load(source.read_text())
    if "buses" in doc:
        doc["buses"] = {bus: str(DBC_PATH) for bus in doc["buses"]}
    mutate(doc)
    out = tmp_path / "veh.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def _problems(tmp_path: Path, mutate, source: Path = YAML_PATH) -> list[str]:
    return check_vehicle(load_vehicle(_write_map(tmp_path, mutate, source)))


# ---------------------------------------------------------------------------------------------------
# the shipped map
# ---------------------------------------------------------------------------------------------------


def test_shipped_map_is_valid(vehicle):
    assert check_vehicle(vehicle) == []
    assert vehicle.name == "kia_soul_ev"
    assert set(vehicle.bus_dbcs) == {"can0", "can1"}
    assert all(p.resolve() == DBC_PATH.resolve() for p in vehicle.bus_dbcs.values())
    for name in CORE_CHANNELS:
        assert name in vehicle.channels and vehicle.channels[name].required
    c = vehicle.constants
    assert c["wheelbase_m"] == 2.57
    assert c["motor_peak_power_w"] == 81400.0 and c["motor_peak_torque_nm"] == 285.0
    assert 1490 < c["mass_kg"] < 1700
    # 205/60R16 geometry, computed here independently of the YAML comment
    assert c["tyre_radius_unloaded_m"] == pytest.approx((16 * 25.4 + 2 * 0.60 * 205) / 2000, abs=1e-4)
    assert c["max_road_wheel_angle_rad"] == pytest.approx(
        c["max_steering_wheel_angle_rad"] / c["steering_ratio"], rel=1e-3
    )


def test_every_channel_source_exists_in_dbc_with_same_unit(vehicle, db):
    for ch in vehicle.channels.values():
        sig = db.get_message_by_name(ch.message).get_signal_by_name(ch.signal)
        if sig.unit:
            assert sig.unit.lower() == ch.unit.lower()
        assert ch.si_unit == CANONICAL_CHANNELS[ch.name].si_unit


def _decode(db, message: str, values: dict) -> dict:
    m = db.get_message_by_name(message)
    full = {s.name: values.get(s.name, s.minimum if s.minimum is not None else 0) for s in m.signals}
    return m.decode(m.encode(full, strict=True), decode_choices=False)


def test_conversions_against_cantools_and_physics(vehicle, db):
    d = _decode(db, "WHEEL_SPEEDS", {"WHEEL_SPEED_FL": 36.0, "WHEEL_SPEED_RR": 72.0})
    assert vehicle.channels["wheel_speed_fl"].to_si(d["WHEEL_SPEED_FL"]) == pytest.approx(10.0)
    assert vehicle.channels["wheel_speed_rr"].to_si(d["WHEEL_SPEED_RR"]) == pytest.approx(20.0)

    d = _decode(db, "SAS11", {"SAS_Angle": 90.0})  # 90 deg counter-clockwise (left)
    assert vehicle.channels["steering_wheel_angle"].to_si(d["SAS_Angle"]) == pytest.approx(math.pi / 2)
    d = _decode(db, "SAS11", {"SAS_Angle": -45.5})
    assert vehicle.channels["steering_wheel_angle"].to_si(d["SAS_Angle"]) == pytest.approx(
        -45.5 * math.pi / 180
    )

    d = _decode(db, "ESP12", {"CYL_PRES": 10.0, "YAW_RATE": 10.0, "LAT_ACCEL": 0.0, "LONG_ACCEL": -1.5})
    brake = vehicle.channels["brake"]
    assert brake.to_si(d["CYL_PRES"]) == pytest.approx(1.0e6)
    assert brake.normalise(brake.to_si(d["CYL_PRES"])) == pytest.approx(1.0e6 / 1.5e7)
    assert vehicle.channels["yaw_rate"].to_si(d["YAW_RATE"]) == pytest.approx(math.radians(10.0))
    assert vehicle.channels["accel_lon"].to_si(d["LONG_ACCEL"]) == pytest.approx(-1.5)

    d = _decode(db, "E_EMS11", {"Accel_Pedal_Pos": 127})
    assert vehicle.channels["throttle"].to_si(d["Accel_Pedal_Pos"]) == pytest.approx(0.5)
    # the floored pedal as it comes off the bus: raw 254 counts in bits 31..38 (little-endian, laid out here
    # from the DBC's documented layout), decoded by cantools; physics: floored is full throttle
    d = db.decode_message("E_EMS11", (254 << 31).to_bytes(8, "little"), decode_choices=False)
    throttle = vehicle.channels["throttle"]
    assert throttle.to_si(d["Accel_Pedal_Pos"]) == pytest.approx(1.0)
    assert throttle.normalise(throttle.to_si(d["Accel_Pedal_Pos"])) == pytest.approx(1.0)

    d = _decode(db, "MDPS12", {"CR_Mdps_StrColTq": 2.5})
    tq = vehicle.channels["steering_torque"]
    assert tq.to_si(d["CR_Mdps_StrColTq"]) == pytest.approx(2.5)
    assert tq.normalise(tq.to_si(d["CR_Mdps_StrColTq"])) == pytest.approx(2.5 / 8.0)


def test_numpy_series_and_expr_agree(vehicle):
    ch = vehicle.channels["steering_wheel_angle"]
    raw = np.array([-600.0, -90.0, 0.0, 45.0, 520.0, np.nan])
    si_np = ch.to_si(raw)
    si_series = ch.to_si(pl.Series("a", raw))
    si_expr = pl.DataFrame({"a": raw}).select(ch.to_si(pl.col("a"))).to_series()
    assert isinstance(si_np, np.ndarray) and isinstance(si_series, pl.Series)
    np.testing.assert_allclose(si_series.to_numpy(), si_np, equal_nan=True)
    np.testing.assert_allclose(si_expr.to_numpy(), si_np, equal_nan=True)
    n_np = ch.normalise(si_np)
    n_series = ch.normalise(si_series)
    n_expr = pl.DataFrame({"a": si_np}).select(ch.normalise(pl.col("a"))).to_series()
    np.testing.assert_allclose(n_series.to_numpy(), n_np, equal_nan=True)
    np.testing.assert_allclose(n_expr.to_numpy(), n_np, equal_nan=True)
    # symmetric: 0 -> 0, full lock -> +-1, beyond lock clipped, NaN stays NaN
    assert n_np[2] == 0.0 and n_np[0] == -1.0 and n_np[4] == 1.0 and math.isnan(n_np[5])
    assert n_np[1] == pytest.approx(math.radians(-90) / 8.3776)
    assert ch.count_out_of_range(si_np) == 2 and ch.count_out_of_range(si_series) == 2


def test_unit_normalise_inverse_and_from_si(vehicle):
    brake = vehicle.channels["brake"]
    pa = np.array([-1e5, 0.0, 7.5e6, 1.5e7, 3.0e7])
    norm = brake.normalise(pa)
    np.testing.assert_allclose(norm, [0.0, 0.0, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(brake.denormalise(norm[1:4]), pa[1:4])
    np.testing.assert_allclose(brake.clip(pa), [0.0, 0.0, 7.5e6, 1.5e7, 1.5e7])
    bar = np.array([0.0, 12.3, 150.0])
    np.testing.assert_allclose(brake.from_si(brake.to_si(bar)), bar)
    ws = vehicle.channels["wheel_speed_fl"]  # normalise none: unchanged, not clipped
    np.testing.assert_array_equal(ws.normalise(np.array([-1.0, 50.0])), [-1.0, 50.0])


# ---------------------------------------------------------------------------------------------------
# check_vehicle finds each class of problem
# ---------------------------------------------------------------------------------------------------


def _set(channel: str, key: str, value):
    def mutate(doc):
        doc["channels"][channel][key] = value

    return mutate


def test_unknown_message_suggests_close_names(tmp_path):
    problems = _problems(tmp_path, _set("wheel_speed_fl", "signal", "WHEEL_SPEED.WHEEL_SPEED_FL"))
    assert len(problems) == 1
    assert "message 'WHEEL_SPEED' is not in the DBC" in problems[0] and "'WHEEL_SPEEDS'" in problems[0]


def test_unknown_signal_suggests_close_names_and_other_message(tmp_path):
    problems = _problems(tmp_path, _set("brake", "signal", "ESP12.CYL_PRESS"))
    assert len(problems) == 1 and "no signal 'CYL_PRESS'" in problems[0] and "'CYL_PRES'" in problems[0]
    problems = _problems(tmp_path, _set("brake", "signal", "SAS11.CYL_PRES"))
    assert len(problems) == 1 and "is in message(s) ESP12" in problems[0]


def test_unit_mismatch_with_dbc(tmp_path):
    def mutate(doc):
        doc["channels"]["brake"].update(unit="kPa", scale=1000.0)

    problems = _problems(tmp_path, mutate)
    assert len(problems) == 1 and "does not match the DBC unit 'bar'" in problems[0]


def test_wrong_conversion_factor(tmp_path):
    problems = _problems(tmp_path, _set("wheel_speed_rr", "scale", 0.27))
    assert len(problems) == 1 and "does not convert km/h to m/s" in problems[0]
    # a negative scale flips a sign convention and is allowed
    assert _problems(tmp_path, _set("steering_wheel_angle", "scale", -math.pi / 180)) == []


def test_bad_ranges(tmp_path):
    problems = _problems(tmp_path, _set("throttle", "range", [1.0, 0.0]))
    assert len(problems) == 1 and "empty or reversed" in problems[0]
    problems = _problems(tmp_path, _set("steering_torque", "range", [0.5, 8.0]))
    assert len(problems) == 1 and "symmetric needs a range that contains 0" in problems[0]
    problems = _problems(tmp_path, _set("wheel_speed_fl", "range", [200.0, 300.0]))
    assert len(problems) == 1 and "lies outside what WHEEL_SPEEDS.WHEEL_SPEED_FL can carry" in problems[0]


def test_unknown_rules(tmp_path):
    problems = _problems(tmp_path, _set("throttle", "resample", "liner"))
    assert len(problems) == 1 and "unknown resample rule 'liner'" in problems[0] and "'linear'" in problems[0]
    problems = _problems(tmp_path, _set("throttle", "normalise", "unity"))
    assert len(problems) == 1 and "unknown normalise mode 'unity'" in problems[0] and "'unit'" in problems[0]
    problems = _problems(tmp_path, _set("throttle", "stale_s", 0))
    assert len(problems) == 1 and "stale_s must be a positive number" in problems[0]


def test_missing_core_channel_and_unknown_channel(tmp_path):
    def mutate(doc):
        doc["channels"]["steering_torq"] = doc["channels"].pop("steering_torque")

    problems = _problems(tmp_path, mutate)
    assert any("canonical channel 'steering_torque'" in p and "is not mapped" in p for p in problems)
    assert any(
        "'steering_torq' is not a canonical channel" in p and "'steering_torque'" in p for p in problems
    )

    def custom(doc):
        doc["channels"]["x_brake_light"] = dict(doc["channels"]["brake"])

    assert _problems(tmp_path, custom) == []


def test_canonical_si_unit_enforced(tmp_path):
    def mutate(doc):
        doc["channels"]["steering_wheel_angle"].update(si_unit="deg", scale=1.0, range=[-480.0, 480.0])

    problems = _problems(tmp_path, mutate)
    assert len(problems) == 1 and "canonical unit is 'rad'" in problems[0]


def test_missing_dbc_and_undeclared_bus(tmp_path):
    def mutate(doc):
        doc["buses"]["can0"] = str(tmp_path / "nope.dbc")

    problems = _problems(tmp_path, mutate)
    assert any("DBC file" in p and "nope.dbc does not exist" in p for p in problems)
    problems = _problems(tmp_path, _set("yaw_rate", "bus", "can2"))
    assert len(problems) == 1 and "bus 'can2' is not declared" in problems[0]


def test_missing_and_bad_constants(tmp_path):
    def mutate(doc):
        del doc["constants"]["wheelbase_m"]
        doc["constants"]["mass_kg"] = -5.0

    problems = _problems(tmp_path, mutate)
    assert any("'wheelbase_m' is missing" in p for p in problems)
    assert any("'mass_kg' is -5" in p and "positive" in p for p in problems)


# ---------------------------------------------------------------------------------------------------
# load_vehicle structural errors and the CLI entry
# ---------------------------------------------------------------------------------------------------


def test_structural_errors_are_all_listed(tmp_path):
    def mutate(doc):
        doc["channels"]["throttle"]["scal"] = 2.0
        del doc["channels"]["brake"]["unit"]
        doc["channels"]["yaw_rate"]["signal"] = "YAW_RATE"
        doc["chanels"] = {}

    path = _write_map(tmp_path, mutate)
    with pytest.raises(VehicleMapError) as err:
        load_vehicle(path)
    probs = err.value.problems
    assert any("unknown key 'scal'" in p and "'scale'" in p for p in probs)
    assert any("channel 'brake': missing required key 'unit'" in p for p in probs)
    assert any("'MESSAGE.SIGNAL'" in p and "'YAW_RATE'" in p for p in probs)
    assert any("unknown top-level key 'chanels'" in p and "'channels'" in p for p in probs)
    assert str(path) in str(err.value)


def test_yaml_syntax_error_names_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nbuses:\n  can0: [unclosed\nchannels: {}\n")
    with pytest.raises(VehicleMapError) as err:
        load_vehicle(bad)
    assert re.search(r"line \d+", err.value.problems[0])
    with pytest.raises(VehicleMapError, match="does not exist"):
        load_vehicle(tmp_path / "missing.yaml")


def test_numbers_written_as_yaml11_strings_are_accepted(tmp_path):
    path = _write_map(tmp_path, _set("brake", "scale", "1e5"))  # PyYAML reads 1e5 as a string
    veh = load_vehicle(path)
    assert veh.channels["brake"].scale == 1e5 and check_vehicle(veh) == []


def test_vehicle_check(tmp_path, capsys):
    assert vehicle_check(YAML_PATH) == 0
    out = capsys.readouterr().out
    assert "OK:" in out and "steering_wheel_angle" in out and "SAS11.SAS_Angle" in out
    assert vehicle_check(_write_map(tmp_path, _set("throttle", "resample", "cubic"))) == 2
    out = capsys.readouterr().out
    assert "FAILED: 1 problem(s)" in out and "1. channel 'throttle': unknown resample rule 'cubic'" in out
    bad = tmp_path / "bad.yaml"
    bad.write_text("- not a mapping\n")
    assert vehicle_check(bad) == 2
    assert "FAILED" in capsys.readouterr().out


def test_format_report_without_vehicle():
    text = format_check_report(None, ["file x does not exist"], "x.yaml")
    assert text.startswith("n2c vehicle check: x.yaml") and "1. file x does not exist" in text


# ---------------------------------------------------------------------------------------------------
# vehicle_speed in place of the wheel speeds, brake as a pedal position, and `source: udacity_csv`
# ---------------------------------------------------------------------------------------------------

WHEELS = ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")


def _drop_wheels(keep: tuple[str, ...] = (), vehicle_speed: bool = True):
    def mutate(doc):
        fl = dict(doc["channels"]["wheel_speed_fl"])
        for w in WHEELS:
            if w not in keep:
                del doc["channels"][w]
        if vehicle_speed:
            doc["channels"]["vehicle_speed"] = fl  # a km/h DBC signal converted to m/s, like the wheels

    return mutate


def test_vehicle_speed_may_replace_all_four_wheel_speeds(tmp_path):
    assert _problems(tmp_path, _drop_wheels()) == []
    problems = _problems(tmp_path, _drop_wheels(vehicle_speed=False))
    assert len(problems) == 4 and all("is not mapped" in p and "'vehicle_speed'" in p for p in problems)
    problems = _problems(tmp_path, _drop_wheels(keep=("wheel_speed_fl", "wheel_speed_fr")))
    assert len(problems) == 2 and all("map all four wheel speeds or none" in p for p in problems)
    assert {p.split("'")[1] for p in problems} == {"wheel_speed_rl", "wheel_speed_rr"}
    both = _problems(
        tmp_path, lambda doc: doc["channels"].update(vehicle_speed=dict(doc["channels"]["wheel_speed_fl"]))
    )
    assert both == []
    problems = _problems(tmp_path, lambda doc: doc["channels"].update(
        vehicle_speed={**doc["channels"]["wheel_speed_fl"], "scale": 1.0}))  # km/h taken as m/s
    assert len(problems) == 1 and "does not convert km/h to m/s" in problems[0]


def _write_mkz(tmp_path: Path, mutate) -> Path:
    return _write_map(tmp_path, mutate, MKZ_PATH)


def _mkz_problems(tmp_path: Path, mutate) -> list[str]:
    return _problems(tmp_path, mutate, MKZ_PATH)


def test_shipped_udacity_map_is_valid(capsys):
    veh = load_vehicle(MKZ_PATH)
    assert veh.source == "udacity_csv" and veh.bus_dbcs == {} and veh.databases() == {}
    assert check_vehicle(veh) == []
    assert "vehicle_speed" in veh.channels and not any(w in veh.channels for w in WHEELS)
    assert veh.channels["vehicle_speed"].dbc_signal == "steering.speed"
    assert veh.channels["brake"].si_unit == "1" and veh.channels["brake"].normalisation == "unit"
    assert vehicle_check(MKZ_PATH) == 0
    out = capsys.readouterr().out
    assert "source   udacity_csv" in out and "OK: the map is consistent with the udacity_csv format." in out
    assert load_vehicle(YAML_PATH).source == "can"  # the default


def test_udacity_csv_sources_are_checked_against_the_export_format(tmp_path):
    def setsig(ch, sig, **kw):
        return lambda doc: doc["channels"][ch].update(signal=sig, **kw)

    p = _mkz_problems(tmp_path, setsig("steering_wheel_angle", "steerin.angle"))
    assert len(p) == 1 and "steerin.csv is not a signal file" in p[0] and "'steering'" in p[0]
    p = _mkz_problems(tmp_path, setsig("vehicle_speed", "steering.sped"))
    assert len(p) == 1 and "steering.csv has no signal column 'sped'" in p[0] and "'speed'" in p[0]
    p = _mkz_problems(tmp_path, setsig("throttle", "camera.width"))
    assert len(p) == 1 and "camera.csv is not a signal file" in p[0]
    p = _mkz_problems(tmp_path, setsig("vehicle_speed", "steering.speed", unit="km/h", scale=1 / 3.6))
    assert len(p) == 1 and "unit 'km/h' does not match the export's unit 'm/s' of steering.speed" in p[0]
    assert _mkz_problems(tmp_path, setsig("steering_wheel_angle", "interpolated.angle")) == []
    p = _mkz_problems(tmp_path, lambda doc: doc["channels"].pop("steering_torque"))
    assert len(p) == 1 and "canonical channel 'steering_torque'" in p[0]


def test_udacity_csv_structure_errors(tmp_path):
    def mutate(doc):
        doc["buses"] = {"can0": "x.dbc"}
        doc["channels"]["throttle"]["bus"] = "can0"
        doc["channels"]["brake"]["signal"] = "brake_input"

    with pytest.raises(VehicleMapError) as err:
        load_vehicle(_write_mkz(tmp_path, mutate))
    probs = err.value.problems
    assert any(p.startswith("buses: a source udacity_csv map") for p in probs)
    assert any("channel 'throttle': bus is only for source can" in p for p in probs)
    assert any("'FILE.COLUMN'" in p and "'brake_input'" in p for p in probs)
    with pytest.raises(VehicleMapError, match=r"source must be one of can, udacity_csv, got 'udacity'"):
        load_vehicle(_write_mkz(tmp_path, lambda doc: doc.update(source="udacity")))


def test_brake_as_pedal_position_needs_normalise_unit(tmp_path):
    p = _mkz_problems(tmp_path, lambda doc: doc["channels"]["brake"].update(normalise="none"))
    assert len(p) == 1 and "si_unit '1' needs normalise 'unit'" in p[0]
    p = _mkz_problems(tmp_path, lambda doc: doc["channels"]["brake"].update(si_unit="bar"))
    assert any("canonical unit is 'Pa' or '1'" in x for x in p)
    p = _mkz_problems(tmp_path, lambda doc: doc["channels"]["throttle"].update(si_unit="Pa"))
    assert any(x.endswith("has si_unit 'Pa' but the canonical unit is '1'") for x in p)
