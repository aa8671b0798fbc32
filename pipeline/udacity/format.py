"""The layout of a udacity-driving-reader CSV export: its files, their columns and the signal units.

Shared by the importer (udacity.bagdump), the simulator's export and the vehicle-map checks
(project.vehicle_check), none of which may import the importer (it pulls in the timeline).

The writers (`py2_float_str`, `pandas_datetime_str`, `csv_text`) produce the export's text exactly as
bagdump.py wrote it, for the simulator's export and the bag reader's CSV view.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipeline.core.startup import lazy_import

pl = lazy_import("polars")  # on first use: csv_text only

# file -> header exactly as the last bagdump.py writes it
UDACITY_COLUMNS: dict[str, tuple[str, ...]] = {
    "steering.csv": ("timestamp", "angle", "torque", "speed"),
    "throttle.csv": ("timestamp", "throttle_input"),
    "brake.csv": ("timestamp", "brake_input"),
    "gear.csv": ("timestamp", "gear_state", "gear_cmd"),
    "imu.csv": ("timestamp", "ax", "ay", "az"),
    "gps.csv": ("timestamp", "status", "service", "lat", "long", "alt"),
    "camera.csv": ("timestamp", "width", "height", "frame_id", "filename"),
    "interpolated.csv": ("index", "timestamp", "width", "height", "frame_id", "filename",
                         "angle", "torque", "speed", "lat", "long", "alt"),
}
COLUMN_ALIASES: dict[str, dict[str, str]] = {"gps.csv": {"latitude": "lat", "longitude": "long"}}
# file -> numeric signal column -> its unit: what a `source: udacity_csv` vehicle map may name as
# `<file stem>.<column>` (checked by pipeline.project.vehicle_check.check_vehicle).
# camera.csv holds image rows, not signals.
UDACITY_SIGNAL_UNITS: dict[str, dict[str, str]] = {
    "steering.csv": {"angle": "rad", "torque": "N.m", "speed": "m/s"},
    "throttle.csv": {"throttle_input": "1"},
    "brake.csv": {"brake_input": "1"},
    "gear.csv": {"gear_state": "1", "gear_cmd": "1"},
    "imu.csv": {"ax": "m/s^2", "ay": "m/s^2", "az": "m/s^2"},
    "gps.csv": {"status": "1", "service": "1", "lat": "deg", "long": "deg", "alt": "m"},
    "interpolated.csv": {"angle": "rad", "torque": "N.m", "speed": "m/s", "lat": "deg", "long": "deg",
                         "alt": "m"},
}
CAMERA_FRAME_IDS = ("left_camera", "center_camera", "right_camera")
SOURCE = "udacity_csv"  # the vehicle-map `source` this importer reads


# ------------------------------------------------------------------------------------ float formatting


def py2_float_str(values: np.ndarray) -> np.ndarray:
    """Floats as Python 2's str() wrote them (bagdump ran on Python 2 + pandas): '%.12g', '.0' added
    to integral values ('0.0', '25.0'); 'nan'/'inf' as is. Vectorised over the array."""
    s = np.char.mod("%.12g", np.asarray(values, dtype=np.float64))
    plain = (np.char.find(s, ".") < 0) & (np.char.find(s, "e") < 0) & (np.char.find(s, "n") < 0)
    return np.where(plain, np.char.add(s, ".0"), s)


def pandas_datetime_str(t_ns: np.ndarray) -> np.ndarray:
    """UTC epoch ns as pandas writes a DatetimeIndex to CSV: 'YYYY-MM-DD HH:MM:SS[.fff|.ffffff|.fffffffff]',
    the fraction digits chosen for the whole column by the finest non-zero unit (as pandas does)."""
    t = np.asarray(t_ns, dtype=np.int64)
    unit = "s"
    if t.size:
        if np.any(t % 1000):
            unit = "ns"
        elif np.any((t // 1000) % 1000):
            unit = "us"
        elif np.any((t // 1_000_000) % 1000):
            unit = "ms"
    s = np.datetime_as_string(t.astype("datetime64[ns]"), unit=unit)
    return np.char.replace(s, "T", " ")


def csv_text(header: Sequence[str], columns: Sequence[np.ndarray]) -> str:
    """A CSV document from a header and columns of preformatted strings ('\\n' line ends, final newline)."""
    if not columns or len(columns[0]) == 0:
        return ",".join(header) + "\n"
    df = pl.DataFrame({f"c{i}": np.asarray(c, dtype=str) for i, c in enumerate(columns)})
    lines = df.select(pl.concat_str(df.columns, separator=",")).to_series().to_list()
    return ",".join(header) + "\n" + "\n".join(lines) + "\n"
