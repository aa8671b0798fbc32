"""The paper's tables as flat metric files (reports/metrics/<table>.json), cut from the per-dataset
evaluation metrics (`evaluate.open_loop`, reports/evaluation/<dataset>.json), and the paper's own numbers
to print beside them (measured on the authors' KIA and Udacity data, not on ours).

Keys are `<row...>.<column>.<metric>.<target>`; a net trained on the paper's plain inputs (the ablation,
model `<net>-<loss>-plain`) is the row `<net>_plain`, one retrained from seed N (`<net>-<loss>-seed<N>`)
the row `<net>_seed<N>`, and the seeds' spread the row `<net>_seed_spread`; every cell is copied, never
recomputed, so a table cell and the evaluation metric it came from are the same number.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

NETS = ("lstm5", "conv_lstm", "conv")
LOSSES = ("mse", "huber")
PAIRS = ("pp_nn", "mpc_nn")
PID_PAIRS = ("pp_pid", "mpc_pid")
BASELINE_ROWS = ("zero", "mean", "noise_floor", "ridge_raw", "ridge_physics")
IMAGE_ROWS = ("vision", "pilotnet", "vision2", "zero", "mean")
RESULTS_PREFIX = "results_"  # reports/metrics/results_<dataset>.json: every dataset's own table
VARIANT = re.compile(r"^(plain|seed\d+|seed_spread)$")  # rows of a net besides its own (see _variants)

# the paper's Tables I-III and VI (mean over throttle, brake and torque), IV (speed and steering) and
# its noise table, keyed like ours
PAPER: dict[str, dict[str, float]] = {
    "table1": {
        "lstm5.human.rmse.mean": 0.05593, "lstm5.human.mae.mean": 0.032,
        "lstm5.pp_nn.rmse.mean": 0.0596, "lstm5.pp_nn.mae.mean": 0.0429,
        "lstm5.mpc_nn.rmse.mean": 0.057, "lstm5.mpc_nn.mae.mean": 0.0367,
        "conv_lstm.human.rmse.mean": 0.0643, "conv_lstm.human.mae.mean": 0.0381,
        "conv_lstm.pp_nn.rmse.mean": 0.0796, "conv_lstm.pp_nn.mae.mean": 0.0477,
        "conv_lstm.mpc_nn.rmse.mean": 0.065, "conv_lstm.mpc_nn.mae.mean": 0.0425,
        "conv.human.rmse.mean": 0.0683, "conv.human.mae.mean": 0.0421,
        "conv.pp_nn.rmse.mean": 0.0958, "conv.pp_nn.mae.mean": 0.0511,
        "conv.mpc_nn.rmse.mean": 0.0697, "conv.mpc_nn.mae.mean": 0.0493,
        "pid.pp_pid.rmse.mean": 0.1075, "pid.pp_pid.mae.mean": 0.0664,
        "pid.mpc_pid.rmse.mean": 0.0802, "pid.mpc_pid.mae.mean": 0.0492,
    },
    "table2": {
        "lstm5.human.rmse.mean": 0.04963, "lstm5.human.mae.mean": 0.03403,
        "lstm5.pp_nn.rmse.mean": 0.0547, "lstm5.pp_nn.mae.mean": 0.0419,
        "lstm5.mpc_nn.rmse.mean": 0.0515, "lstm5.mpc_nn.mae.mean": 0.0355,
        "conv_lstm.human.rmse.mean": 0.0558, "conv_lstm.human.mae.mean": 0.037,
        "conv_lstm.pp_nn.rmse.mean": 0.0789, "conv_lstm.pp_nn.mae.mean": 0.0461,
        "conv_lstm.mpc_nn.rmse.mean": 0.0598, "conv_lstm.mpc_nn.mae.mean": 0.0373,
        "conv.human.rmse.mean": 0.0624, "conv.human.mae.mean": 0.04,
        "conv.pp_nn.rmse.mean": 0.0854, "conv.pp_nn.mae.mean": 0.0491,
        "conv.mpc_nn.rmse.mean": 0.0653, "conv.mpc_nn.mae.mean": 0.0402,
        "pid.pp_pid.rmse.mean": 0.1075, "pid.pp_pid.mae.mean": 0.0664,
        "pid.mpc_pid.rmse.mean": 0.0802, "pid.mpc_pid.mae.mean": 0.0492,
    },
    "table3": {
        "lstm5.huber.rmse.mean": 0.05314, "lstm5.huber.mae.mean": 0.0315,
        "lstm5.mse.rmse.mean": 0.06253, "lstm5.mse.mae.mean": 0.0356,
        "conv_lstm.huber.rmse.mean": 0.05834, "conv_lstm.huber.mae.mean": 0.0325,
        "conv_lstm.mse.rmse.mean": 0.07153, "conv_lstm.mse.mae.mean": 0.0421,
        "conv.huber.rmse.mean": 0.06647, "conv.huber.mae.mean": 0.0424,
        "conv.mse.rmse.mean": 0.07541, "conv.mse.mae.mean": 0.0489,
    },
    "table4": {  # Table V of the paper: RMSE of steering angle and speed
        "kia.vision.rmse.steer_rad": 0.0249, "kia.vision.rmse.speed_mps": 0.036,
        "udacity.vision.rmse.steer_rad": 0.0298, "udacity.vision.rmse.speed_mps": 0.0387,
        "udacity.pilotnet.rmse.steer_rad": 0.1604, "udacity.zero.rmse.steer_rad": 0.2077,
        "udacity.mean.rmse.steer_rad": 0.2098,
    },
    "table6": {
        "kia.vision.lstm5.huber.rmse.mean": 0.05136, "kia.vision.lstm5.huber.mae.mean": 0.03097,
        "kia.vision.lstm5.mse.rmse.mean": 0.0567, "kia.vision.lstm5.mse.mae.mean": 0.035,
        "udacity.vision.lstm5.huber.rmse.mean": 0.05741, "udacity.vision.lstm5.huber.mae.mean": 0.0336,
        "udacity.vision.lstm5.mse.rmse.mean": 0.06874, "udacity.vision.lstm5.mse.mae.mean": 0.043,
    },
}


def _copy(src: Mapping[str, float], src_prefix: str, dst_prefix: str, out: dict[str, float]) -> None:
    """Every key `src_prefix.<rest>` of src as `dst_prefix.<rest>` in out."""
    head = src_prefix + "."
    for k, v in src.items():
        if k.startswith(head):
            out[f"{dst_prefix}.{k[len(head):]}"] = v


def _variants(m: Mapping[str, float], net: str, loss: str) -> list[str]:
    """The other rows of a net and loss in m: `plain` (the ablation without the derived inputs), `seed<N>`
    (retrained from seed N) and `seed_spread` (max - min over its seeds), in that order."""
    head = f"{net}.{loss}."
    found = {k[len(head):].split(".", 1)[0] for k in m if k.startswith(head)}
    return sorted((v for v in found if VARIANT.match(v)), key=lambda v: (v != "plain", v == "seed_spread", v))


def controller_table(m: Mapping[str, float], loss: str) -> dict[str, float]:
    """Tables I (mse) / II (huber) of one dataset: nets x (human, pp_nn, mpc_nn), the PID pairs, the
    baselines and the noise floor; a net's variants (`_variants`) as rows `<net>_<variant>`."""
    out: dict[str, float] = {}
    for net in NETS:
        for col in ("human", *PAIRS):
            _copy(m, f"{net}.{loss}.{col}", f"{net}.{col}", out)
            for v in _variants(m, net, loss):
                _copy(m, f"{net}.{loss}.{v}.{col}", f"{net}_{v}.{col}", out)
    for pair in PID_PAIRS:
        _copy(m, f"pid.{pair}", f"pid.{pair}", out)
    for row in BASELINE_ROWS:
        _copy(m, f"{row}.human", f"{row}.human", out)
    return out


def loss_table(m: Mapping[str, float]) -> dict[str, float]:
    """Table III of one dataset (and every dataset's results table): nets x losses, human driving, with
    the baselines; a net's variants as rows `<net>_<variant>`."""
    out: dict[str, float] = {}
    for net in NETS:
        for loss in LOSSES:
            _copy(m, f"{net}.{loss}.human", f"{net}.{loss}", out)
            for v in _variants(m, net, loss):
                _copy(m, f"{net}.{loss}.{v}.human", f"{net}_{v}.{loss}", out)
    for row in BASELINE_ROWS:
        _copy(m, f"{row}.human", f"{row}.human", out)
    return out


def build_tables(per_dataset: Mapping[str, Mapping[str, float]], *, controller_dataset: str = "kia",
                 loss_dataset: str = "udacity") -> dict[str, dict[str, float]]:
    """{table name: flat metrics} for table1, table2 (controller_dataset), table3 (loss_dataset), noise,
    table4 (image models) and table6 (unified), over every dataset present, and results_<dataset> for each
    dataset (a user's own too): its nets against every baseline."""
    tables: dict[str, dict[str, float]] = {}
    if controller_dataset in per_dataset:
        tables["table1"] = controller_table(per_dataset[controller_dataset], "mse")
        tables["table2"] = controller_table(per_dataset[controller_dataset], "huber")
    if loss_dataset in per_dataset:
        tables["table3"] = loss_table(per_dataset[loss_dataset])
    for ds, m in sorted(per_dataset.items()):
        tables[f"{RESULTS_PREFIX}{ds}"] = loss_table(m)
    noise: dict[str, float] = {}
    images: dict[str, float] = {}
    unified: dict[str, float] = {}
    for ds, m in sorted(per_dataset.items()):
        for net in NETS:
            for loss in LOSSES:
                _copy(m, f"{net}.{loss}.noise", f"{ds}.{net}.{loss}", noise)
                for img in ("vision", "pilotnet", "vision2"):
                    _copy(m, f"{img}.{net}.{loss}.unified", f"{ds}.{img}.{net}.{loss}", unified)
        for row in IMAGE_ROWS:
            _copy(m, f"{row}.image", f"{ds}.{row}", images)
    for name, t in (("noise", noise), ("table4", images), ("table6", unified)):
        if t:
            tables[name] = t
    return tables


def paper_values(table: str) -> dict[str, Any]:
    """The paper's numbers for a table, keyed as ours (empty where the paper has none)."""
    return dict(PAPER.get(table, {}))
