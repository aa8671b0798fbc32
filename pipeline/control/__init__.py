"""Running trained controllers: batch prediction over whole sequences and the streaming N2C controller."""

from pipeline.control.n2c_controller import TARGET_RANGES, N2CController, run_sequence

__all__ = ["TARGET_RANGES", "N2CController", "run_sequence"]
