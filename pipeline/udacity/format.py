"""The layout of a udacity-driving-reader CSV export: its files, their columns and the signal units.

Shared by the importer (udacity.bagdump), the simulator's export and the vehicle-map checks
(project.vehicle_check), none of which may import the importer (it pulls in the timeline).
"""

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
