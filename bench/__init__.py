"""Benchmarks (`make bench`): ratios against a peer in one run, printed; never timed tests."""
