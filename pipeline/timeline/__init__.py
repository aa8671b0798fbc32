"""Decoded channels onto one uniform clock (`timeline@`): resampling, the column contract, usable runs."""
