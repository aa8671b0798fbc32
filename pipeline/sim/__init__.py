"""The embedded default: a simulated drive of the KIA Soul EV testbed in the raw formats a real one produces.

Road, human-like driver, vehicle dynamics and front-camera renderer live in their own submodules;
`can_encode` turns physical signal columns into the CAN frames table and candump -L log with the
project's DBC. Import the submodule you need; this package imports nothing on its own.
"""
