"""Running per-drive work on an engine (local processes or Ray) and the `n2c fleet` bookkeeping."""
