"""CAN frame readers: every log format (candump, ASC, BLF, TRC, MF4, GVRET, MCAP) into one frames table."""
