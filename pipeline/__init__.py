"""n2c: raw drive recordings to versioned Parquet datasets and behavioural-cloning controllers."""

__version__ = "0.1.0"
