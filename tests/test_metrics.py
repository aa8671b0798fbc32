"""RMSE / MAE from prediction tables against hand-computed values."""

import math

import polars as pl
import pytest

from pipeline.evaluate.metrics import error_metrics


def test_rmse_mae_per_target_and_mean():
    df = pl.DataFrame({"t_run_s": [0.0, 0.5, 1.0, 1.5], "throttle": [0.0, 0.0, 1.0, 1.0],
                       "throttle_pred": [0.0, 1.0, 1.0, 0.0], "torque": [0.0, None, 0.5, 0.5],
                       "torque_pred": [0.5, 0.0, 0.5, 0.5]})
    m = error_metrics(df, ["throttle", "torque"])
    assert m["throttle"] == {"rmse": pytest.approx(math.sqrt(0.5)), "mae": 0.5, "n": 4}
    assert m["torque"]["n"] == 3 and m["torque"]["rmse"] == pytest.approx(math.sqrt(0.25 / 3))
    assert m["mean"]["mae"] == pytest.approx((0.5 + 0.5 / 3) / 2)
    late = error_metrics(df, ["throttle"], skip_s=1.0)
    assert late["throttle"]["n"] == 2 and late["throttle"]["mae"] == 0.5
