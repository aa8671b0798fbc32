"""The embedded default: a simulated drive of the KIA Soul EV testbed written in the raw formats a real one produces.

Modules: `road` (track geometry), `vehicle` (dynamics), `camera` (front-camera renderer) and
`can_encode` (physical signal columns -> CAN frames table -> candump -L log, using the project's DBC).
Import the submodule you need; this package imports nothing heavy on its own.
"""
