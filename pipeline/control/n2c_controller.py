"""The N2C controller at run time: physical-unit inputs (speed, steering angle) in, throttle, brake and
torque out, clipped to their ranges.

`run_sequence` runs a whole sequence (or a batch of them) from the zero state: batch prediction.
`N2CController.step` runs one time step at a time, carrying the net's recurrent/convolution state between
calls; its outputs equal run_sequence's over the same inputs. Both standardise inputs with the model's
norm statistics (pipeline.dataset.norm.apply_norm) in the input order of `meta["inputs"]`.

Bounded context: a recurrent net trained on windows of T steps from the zero state never saw its state
after thousands of steps, and carried over a whole drive it drifts (the study run: worse than the mean
predictor). So both run it with a context of at most `context` steps (by default the model's training
window, `meta["context_steps"]`): two runs from the zero state, staggered by h = context // 2 steps, each
restarted every 2h steps; the output at step t comes from the run that started h to 2h - 1 steps before
(the only run in the first 2h steps). Every output then depends on at most 2h inputs, all within what
training showed the net; streaming, the two runs step as one batch of two, and in batch prediction all
runs are one batch of 2h-step windows. `context=None` carries one state over the whole sequence (the
files of models trained before `context_steps` existed run this way).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.models import LoadedModel, load

TARGET_RANGES: dict[str, tuple[float, float]] = {"throttle": (0.0, 1.0), "brake": (0.0, 1.0),
                                                 "torque": (-1.0, 1.0)}


def _input_names(model: LoadedModel) -> list[str]:
    names = model.meta.get("inputs")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{model.path}: meta['inputs'] must be a list of input names, got {names!r}")
    return names


def _input_norm(model: LoadedModel) -> dict[str, Any]:
    """The model's norm statistics of its inputs, in meta["inputs"] order (apply_norm's order)."""
    norm = model.meta.get("norm")
    names = _input_names(model)
    if not isinstance(norm, Mapping) or not isinstance(norm.get("inputs"), Mapping):
        raise ValueError(f"{model.path}: meta['norm'] with input statistics is missing")
    missing = [n for n in names if n not in norm["inputs"]]
    if missing:
        raise ValueError(f"{model.path}: meta['norm'] has no statistics for inputs {missing}")
    return {"inputs": {n: norm["inputs"][n] for n in names}}


def _target_bounds(model: LoadedModel, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-output clip bounds from TARGET_RANGES by meta["targets"] name (unbounded for other names)."""
    names = model.meta.get("targets")
    if not isinstance(names, list) or len(names) != n_out:
        raise ValueError(f"{model.path}: meta['targets'] must name the {n_out} outputs, got {names!r}")
    lo = np.array([TARGET_RANGES.get(n, (-math.inf, math.inf))[0] for n in names], dtype=np.float32)
    hi = np.array([TARGET_RANGES.get(n, (-math.inf, math.inf))[1] for n in names], dtype=np.float32)
    return lo, hi


def _check_sequence_net(model: LoadedModel) -> torch.nn.Module:
    module = model.module
    if getattr(module, "kind", None) != "sequence":
        raise ValueError(f"{model.path}: net {model.name!r} is not a sequence (controller) net")
    return module


Context = int | str | None
MODEL_CONTEXT = "model"  # the context the model was trained for (meta["context_steps"])


def model_context(model: LoadedModel, context: Context = MODEL_CONTEXT) -> int | None:
    """The context (steps) to run `model` with: `context` itself, or for "model" its training window
    (`meta["context_steps"]`, None in older files: unbounded). A net without recurrent layers (conv) has
    its receptive field as its memory, bounded already: None, one run, the same outputs at half the cost."""
    if context == MODEL_CONTEXT:
        recurrent = any(isinstance(m, torch.nn.RNNBase) for m in model.module.modules())
        context = model.meta.get("context_steps") if recurrent else None
    if context is None:
        return None
    if isinstance(context, bool) or not isinstance(context, int) or context < 2:
        raise ValueError(f"{model.path}: context must be an int >= 2 steps, 'model' or None, got {context!r}")
    return context


def run_sequence(model: LoadedModel, X: np.ndarray, *, batch_size: int = 1024,
                 context: Context = MODEL_CONTEXT) -> np.ndarray:
    """Predict every time step of X ([T, n_in] or [B, T, n_in], physical units, meta["inputs"] order).

    Each sequence starts from the zero state, with a bounded `context` (module docstring; None: one state
    over the whole sequence); outputs ([T, n_out] / [B, T, n_out], float32) are clipped to TARGET_RANGES
    by meta["targets"] name. Sequences (or their staggered runs) are run `batch_size` at a time.
    """
    ctx = model_context(model, context)
    X = np.asarray(X)
    T = X.shape[-2] if X.ndim >= 2 else 0
    if ctx is not None and T > 2 * (ctx // 2):
        return _run_bounded(model, X, ctx // 2, batch_size)
    return _run_whole(model, X, batch_size)


def staggered_runs(T: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """(starts [K], offsets [T]): the bounded-context runs over T steps, each 2h steps from its start, and
    for every step t the offset of its output in run k = t // h (runs 0 and 1 both start at 0)."""
    k = np.arange(-(-T // h))
    starts = np.maximum(k - 1, 0) * h
    t = np.arange(T)
    return starts, t - starts[t // h]


def _run_bounded(model: LoadedModel, X: np.ndarray, h: int, batch_size: int) -> np.ndarray:
    """run_sequence with a context of 2h: every staggered run as one batch of windows."""
    single = X.ndim == 2
    Xb = X[None] if single else X
    T = Xb.shape[1]
    starts, offsets = staggered_runs(T, h)
    idx = np.minimum(starts[:, None] + np.arange(2 * h)[None, :], T - 1)  # past the end: causal, unused
    windows = Xb[:, idx]  # [B, K, 2h, n_in]
    B, K = windows.shape[:2]
    Y = _run_whole(model, windows.reshape(B * K, 2 * h, -1), batch_size).reshape(B, K, 2 * h, -1)
    t = np.arange(T)
    out = Y[:, t // h, offsets]  # [B, T, n_out]
    return out[0] if single else out


def _run_whole(model: LoadedModel, X: np.ndarray, batch_size: int) -> np.ndarray:
    from pipeline.dataset.norm import apply_norm  # polars comes with it: import only when used

    module = _check_sequence_net(model)
    norm = _input_norm(model)
    lo, hi = _target_bounds(model, module.n_out)
    single = X.ndim == 2
    if single:
        X = X[None]
    if X.ndim != 3 or X.shape[-1] != len(norm["inputs"]):
        raise ValueError(f"X must be [T, {len(norm['inputs'])}] or [B, T, {len(norm['inputs'])}], "
                         f"got {list(X.shape)}")
    device = next((t.device for t in (*module.parameters(), *module.buffers())), torch.device("cpu"))
    out = np.empty((*X.shape[:2], module.n_out), dtype=np.float32)
    with torch.no_grad():
        for i in range(0, X.shape[0], max(1, int(batch_size))):
            x = apply_norm(X[i:i + batch_size].astype(np.float64), norm, "inputs").astype(np.float32)
            y, _ = module(torch.from_numpy(x).to(device))
            out[i:i + batch_size] = y.cpu().numpy()
    np.clip(out, lo, hi, out=out)
    return out[0] if single else out


class N2CController:
    """Streaming controller: step(speed_mps, steer_rad) -> (throttle, brake, torque), one call per time step.

    Generic in the inputs: step(*inputs) takes one physical value per name of meta["inputs"] (by default
    speed_mps, steer_rad), positionally or by name; it returns one float per meta["targets"] name. The
    net's state is carried between calls, within a bounded `context` (module docstring: by default the
    model's training window, two staggered states); reset() starts a new drive. Runs on CPU unless
    `device` names another (e.g. "cuda"; a LoadedModel given is moved there). Per step it only fills
    preallocated buffers. A step is a chain
    of tiny tensor ops: run it with one intra-op thread (torch.set_num_threads(1)); more threads only add
    synchronisation (several ms per step on a busy machine).
    """

    def __init__(self, model: LoadedModel | str | Path, device: str | None = None,
                 context: Context = MODEL_CONTEXT):
        from pipeline.dataset.norm import apply_norm

        if not isinstance(model, LoadedModel):
            model = load(model, map_location="cpu")
        self.model = model
        self.device = torch.device(device or "cpu")
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device {device!r} asked for, but CUDA is not available")
        self.module = _check_sequence_net(model).to(self.device).eval()
        self.inputs: list[str] = _input_names(model)
        self.targets: list[str] = list(model.meta.get("targets") or [])
        self._norm = _input_norm(model)
        lo, hi = _target_bounds(model, self.module.n_out)
        self._bounds = list(zip(lo.tolist(), hi.tolist(), strict=True))
        self._apply_norm = apply_norm
        n = len(self.inputs)
        ctx = model_context(model, context)
        self._h = None if ctx is None else ctx // 2
        runs = 1 if ctx is None else 2  # the staggered runs step together, as a batch of two
        self._raw = np.zeros((1, 1, n), dtype=np.float64)  # physical inputs, normalised in place
        self._x_cpu = torch.zeros((runs, 1, n), dtype=torch.float32)
        self._x_np = self._x_cpu.numpy()  # shares memory with _x_cpu (each run gets the same input)
        self._x = self._x_cpu if self.device.type == "cpu" else torch.zeros((runs, 1, n), device=self.device)
        self._batch_dims = _state_batch_dims(self.module, n, self.device) if runs == 2 else ()
        self._state: tuple[torch.Tensor, ...] | None = None
        self._t = 0

    def reset(self) -> None:
        """Forget the carried state: the next step is the first of a new drive."""
        self._state = None
        self._t = 0

    def step(self, *inputs: float, **named: float) -> tuple[float, ...]:
        """One time step: inputs in meta["inputs"] order (speed_mps, steer_rad by default), physical units.

        Returns the clipped outputs in meta["targets"] order (throttle, brake, torque by default).
        """
        raw = self._raw[0, 0]
        if named:
            if inputs:
                raise TypeError("step() takes its inputs either by position or by name, not both")
            try:
                values: Sequence[float] = [named[n] for n in self.inputs]
            except KeyError as exc:
                raise TypeError(f"step() needs inputs {self.inputs}, got {sorted(named)}") from exc
            if len(named) != len(self.inputs):
                raise TypeError(f"step() needs inputs {self.inputs}, got {sorted(named)}")
        else:
            values = inputs
        if len(values) != raw.shape[0]:
            raise TypeError(f"step() needs {raw.shape[0]} inputs {self.inputs}, got {len(values)}")
        raw[:] = values
        self._apply_norm(self._raw, self._norm, "inputs", inplace=True)
        self._x_np[...] = self._raw
        with torch.inference_mode():
            if self._x is not self._x_cpu:
                self._x.copy_(self._x_cpu, non_blocking=False)
            y = self._advance()
            out = y.reshape(-1).tolist()
        return tuple(min(max(v, lo), hi) for v, (lo, hi) in zip(out, self._bounds, strict=True))

    def _advance(self) -> torch.Tensor:
        """One net step of every live run; the output of the run that answers this step.

        Unbounded: one run. Bounded (h): run k starts at max(k - 1, 0) h (as staggered_runs); the two
        runs are rows 0 and 1 of one batch, the run started at j h in row j % 2. At t = m h (m >= 1) row
        m % 2 restarts from the zero state (before 2h steps it only duplicated row 0); the answer comes
        from the run started at (m - 1) h, row (m - 1) % 2, and before h steps from row 0."""
        t, h = self._t, self._h
        self._t += 1
        if h is None:
            y, self._state = self.module(self._x, self._state)
            return y
        m = t // h
        if t % h == 0 and m >= 1 and self._state is not None:
            for tensor, dim in zip(self._state, self._batch_dims, strict=True):
                tensor.select(dim, m % 2).zero_()  # the zero state is every net's initial state
        y, self._state = self.module(self._x, self._state)
        return y[0 if m < 1 else (m - 1) % 2]


def _state_batch_dims(module: torch.nn.Module, n_in: int, device: torch.device) -> tuple[int, ...]:
    """The batch dimension of each tensor of `module`'s streaming state (they differ: [1, B, units] for
    an LSTM's (h, c), [B, C, k] for a causal convolution's), found from one step at two batch sizes."""
    with torch.inference_mode():
        _, s2 = module(torch.zeros(2, 1, n_in, device=device), None)
        _, s3 = module(torch.zeros(3, 1, n_in, device=device), None)
    dims = []
    for a, b in zip(s2, s3, strict=True):
        diff = [d for d in range(a.dim()) if a.shape[d] != b.shape[d]]
        if len(diff) != 1:
            raise ValueError(f"cannot tell the batch dimension of a state tensor {list(a.shape)}")
        dims.append(diff[0])
    return tuple(dims)
