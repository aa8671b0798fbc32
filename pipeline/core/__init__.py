"""Bottom layer: start-up control and lazy imports, the Arrow capsule, atomic writes (every stage uses it)."""
