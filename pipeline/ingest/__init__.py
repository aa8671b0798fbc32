"""Raw CAN logs in: decode by the DBCs to per-message Parquet (`decode@`), and frame statistics."""
