"""Profiles override params.yaml key by key; every profile must only use keys the stages know."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pipeline.profiles import apply_profile, merge_params
from pipeline.sim.recorder import DriveSpec, RecordingParams

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "params.yaml").read_text())


DRIVE_TABLES = {("simulate", "kia"), ("simulate", "udacity")}  # drive name -> spec: any drive names allowed


def _paths(d, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict) and (*prefix, k) not in DRIVE_TABLES:
            yield from _paths(v, (*prefix, k))
        else:
            yield (*prefix, k)


def test_merge_is_recursive_and_replaces_lists():
    base = {"a": {"b": 1, "c": [1, 2]}, "d": 3}
    assert merge_params(base, {"a": {"c": [9]}}) == {"a": {"b": 1, "c": [9]}, "d": 3}
    assert base == {"a": {"b": 1, "c": [1, 2]}, "d": 3}  # not modified


@pytest.mark.parametrize("profile", sorted(p.stem for p in (ROOT / "profiles").glob("*.yaml")))
def test_profile_only_overrides_known_keys_and_is_valid(profile):
    over = yaml.safe_load((ROOT / "profiles" / f"{profile}.yaml").read_text())
    known = set(_paths(BASE))
    for path in _paths(over):
        assert any(path[: len(k)] == k or k[: len(path)] == path for k in known), f"{profile}: unknown key {path}"
    merged = merge_params(BASE, over)
    RecordingParams.from_dict(merged["simulate"]["recording"])
    for table in ("kia", "udacity"):
        for name, spec in merged["simulate"][table].items():
            DriveSpec.from_dict(name, spec)
        assert set(merged["datasets"][table]["drives"]) <= set(merged["simulate"][table]), profile


def test_apply_profile_writes_merged_params(tmp_path):
    (tmp_path / "params.yaml").write_text((ROOT / "params.yaml").read_text())
    merged = apply_profile(tmp_path / "params.yaml", ROOT / "profiles/paper.yaml")
    again = yaml.safe_load((tmp_path / "params.yaml").read_text())
    assert again == merged and again["profile"] == "paper"
    assert again["frames"]["width"] == 400 and again["timeline"] == BASE["timeline"]
    with pytest.raises(FileNotFoundError, match="available"):
        apply_profile(tmp_path / "params.yaml", ROOT / "profiles/nope.yaml")
