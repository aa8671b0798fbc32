"""The project around the pipeline: params.yaml and its datasets, profiles, queries, vehicle-map checks."""
