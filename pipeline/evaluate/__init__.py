"""Predictions as data, the open-loop tables' metrics, and the closed loop in the simulator."""
