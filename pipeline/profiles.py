"""Parameter profiles: `profiles/<name>.yaml` overrides params.yaml key by key (nested mappings merge).

`params.yaml` is the `smoke` profile. `n2c profile apply paper` writes params.yaml merged with
profiles/paper.yaml (comments are not kept: `git checkout params.yaml` returns to smoke).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml


def merge_params(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `override` applied: mappings merge recursively; lists and scalars replace."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_params(out[key], value)
        else:
            out[key] = value
    return out


def apply_profile(params_path: Path, profile_path: Path) -> dict[str, Any]:
    """Rewrite params_path as itself merged with the profile (atomically); returns the merged params."""
    from pipeline.atomic import write_text_atomic

    if not profile_path.exists():
        names = sorted(p.stem for p in profile_path.parent.glob("*.yaml"))
        raise FileNotFoundError(f"{profile_path}: no such profile (available: {', '.join(names) or 'none'})")
    base = yaml.safe_load(params_path.read_text())
    merged = merge_params(base, yaml.safe_load(profile_path.read_text()) or {})
    merged["profile"] = profile_path.stem
    write_text_atomic(f"# params.yaml = smoke merged with {profile_path} (n2c profile apply)\n"
                      + yaml.safe_dump(merged, sort_keys=False, width=110), params_path)
    return merged
