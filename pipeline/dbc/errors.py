"""The error of pipeline.dbc (its own module, so the loader and plan compiler share it without a cycle)."""


class DbcError(ValueError):
    """A DBC that cannot be used at all (missing, unreadable, not a CAN database): names the file and why."""
