"""The DBCs a vehicle map names, loaded per bus for the decoder and the CAN quality checks."""

from __future__ import annotations

from pipeline.vehicle.signal_map import Vehicle


def vehicle_dbcs(vehicle: Vehicle):
    """The vehicle map's DBC per bus, loaded for the decoder (`pipeline.dbc.BusDbcs`)."""
    from pipeline.dbc import load_dbcs

    return load_dbcs([f"{bus}={path}" for bus, path in sorted(vehicle.bus_dbcs.items())])


