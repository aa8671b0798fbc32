"""Training: the fit loop, what the training stages run, and data-parallel launchers."""
