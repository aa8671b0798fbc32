"""Model files, and the registry that rebuilds a net from its saved name and config.

A model file is `torch.save` of {"format": "n2c-model", "format_version", "name", "config", "state_dict",
"meta"}: `build(name, **config)` rebuilds the net, the weights load strictly; config and meta are plain
JSON data, so `torch.load(weights_only=True)` can read it safely. Writes are atomic.
"""

from __future__ import annotations

import inspect
import io
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from pipeline.core.atomic import write_atomic
from pipeline.models import baselines
from pipeline.models.conv import ConvNet
from pipeline.models.conv_lstm import ConvLSTM
from pipeline.models.lstm5 import LSTM5
from pipeline.models.pilotnet import PilotNet
from pipeline.models.ridge import RidgeWindow
from pipeline.models.tracking import TrackingNet
from pipeline.models.vision import VisionNet, VisionNet2

FORMAT = "n2c-model"
FORMAT_VERSION = 1
CONTROLLER_NETS = ("lstm5", "conv_lstm", "conv")
IMAGE_NETS = ("vision", "pilotnet")  # one frame [B, 3, H, W]; "vision2" takes two (models.vision)
BASELINES = ("zero", "mean")
NETS: dict[str, Callable[..., nn.Module]] = {
    "lstm5": LSTM5,
    "conv_lstm": ConvLSTM,
    "conv": ConvNet,
    "vision": VisionNet,
    "pilotnet": PilotNet,
    "zero": baselines.zero,
    "mean": baselines.mean,
    "ridge": RidgeWindow,
    "vision2": VisionNet2,
    "tracking": TrackingNet,  # the tracking N2C (pipeline/models/tracking.py)
}


def build(name: str, **overrides: Any) -> nn.Module:
    """A new net `name` with its documented defaults, changed by `overrides` (JSON-able values).

    Unknown names and unknown parameters raise ValueError naming what is known.
    """
    if name not in NETS:
        raise ValueError(f"unknown net {name!r}; known nets: {', '.join(NETS)}")
    factory = NETS[name]
    sig = inspect.signature(factory)
    try:
        sig.bind(**overrides)
    except TypeError as exc:
        raise ValueError(f"net {name!r}: bad parameters {sorted(overrides)} ({exc}); it takes "
                         f"{', '.join(sig.parameters)}") from None
    return factory(**overrides)


def _plain_json(obj: Any, what: str) -> Any:
    """`obj` as plain JSON data (tuples become lists); ValueError if it is not JSON-able."""
    try:
        return json.loads(json.dumps(obj))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be JSON-able data: {exc}") from None


@dataclass
class LoadedModel:
    """A net read back from a model file, in eval mode, with what was saved beside it."""

    module: nn.Module
    name: str
    config: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None


def save(path: str | Path, module: nn.Module, *, name: str, config: Mapping[str, Any],
         meta: Mapping[str, Any]) -> Path:
    """Write `module`'s weights with the `name` and `config` that rebuild it, and JSON-able `meta`.

    Checks first that `build(name, **config)` takes these weights (a file that cannot be loaded is
    refused here, not found out later). Atomic: a crash leaves no partial file under `path`.
    """
    path = Path(path)
    config = _plain_json(dict(config), f"{path}: config")
    meta = _plain_json(dict(meta), f"{path}: meta")
    state = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
    try:
        build(name, **config).load_state_dict(state, strict=True)
    except (ValueError, RuntimeError) as exc:
        raise ValueError(f"{path}: the weights do not fit build({name!r}, **config): {exc}") from None
    obj = {"format": FORMAT, "format_version": FORMAT_VERSION, "name": name, "config": config,
           "state_dict": state, "meta": meta}
    buf = io.BytesIO()  # a file object, not the temp path: torch names the zip's root folder after a path
    torch.save(obj, buf)
    return write_atomic(path, lambda tmp: Path(tmp).write_bytes(buf.getvalue()))


def load(path: str | Path, map_location: Any = None) -> LoadedModel:
    """Read a model file safely (weights_only), rebuild its net, load the weights strictly, eval mode.

    FileNotFoundError for a missing file; ValueError (message starting with the path) for anything that
    is not a readable n2c model file of a known version, net and matching weights.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # corrupt, truncated, not a torch file, unsafe pickle: all "unreadable"
        raise ValueError(f"{path}: not a readable model file ({type(exc).__name__}: "
                         f"{str(exc).strip().splitlines()[0] if str(exc).strip() else exc!r})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise ValueError(f"{path}: not an n2c model file (no \"format\": {FORMAT!r})")
    version = obj.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ValueError(f"{path}: bad format_version {version!r}")
    if version > FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {version} is newer than this code reads "
                         f"({FORMAT_VERSION}); update n2c")
    name, config, meta, state = obj.get("name"), obj.get("config"), obj.get("meta"), obj.get("state_dict")
    if name not in NETS:
        raise ValueError(f"{path}: unknown net {name!r}; known nets: {', '.join(NETS)}")
    if not isinstance(config, dict) or not isinstance(meta, dict) or not isinstance(state, dict):
        raise ValueError(f"{path}: config, meta and state_dict must be dicts")
    try:
        module = build(name, **config)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: cannot build net {name!r} from its config: {exc}") from None
    try:
        module.load_state_dict(state, strict=True)
    except (RuntimeError, ValueError, TypeError) as exc:
        raise ValueError(f"{path}: the weights do not match net {name!r} with its config: {exc}") from None
    module.eval()
    return LoadedModel(module=module, name=name, config=config, meta=meta, path=path)
