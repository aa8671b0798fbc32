"""A vehicle's signal map (`dbc/<vehicle>/vehicle.yaml`) and the DBCs it names, loaded per bus."""
