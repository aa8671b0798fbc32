"""Profiles override params.yaml key by key; every profile must only use keys the stages know."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from pipeline.project.dataset_config import check_in_step, derive_foreach
from pipeline.project.profiles import apply_profile, merge_params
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
        assert any(path[: len(k)] == k or k[: len(path)] == path for k in known), (
            f"{profile}: unknown key {path}"
        )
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
    assert again["camera_frames"]["width"] == 400 and again["timeline"] == BASE["timeline"]
    with pytest.raises(FileNotFoundError, match="available"):
        apply_profile(tmp_path / "params.yaml", ROOT / "profiles/nope.yaml")


# --------------------------------------------------------------- apply keeps params.yaml's text, never stacks

PROFILES = ROOT / "profiles"
SMOKE = yaml.safe_load((PROFILES / "smoke.yaml").read_text())
OTHERS = sorted(p.stem for p in PROFILES.glob("*.yaml") if p.stem != "smoke")


def _cli(*argv):
    from pipeline.cli import main

    return main(list(argv))


@pytest.fixture
def repo(tmp_path):
    """A copy of params.yaml and profiles/ to apply profiles to; returns (params path, profiles dir)."""
    import shutil

    (tmp_path / "params.yaml").write_text((ROOT / "params.yaml").read_text())
    shutil.copytree(PROFILES, tmp_path / "profiles")
    return tmp_path / "params.yaml", tmp_path / "profiles"


def _apply(repo, *names):
    params, profiles = repo
    for name in names:
        assert _cli("profile", "apply", name, "--params", str(params), "--profiles", str(profiles)) == 0
    return params.read_text()


def _comments(text):
    """Every comment of a YAML text (full-line and end-of-line), in order; no '#' is inside a value here."""
    return [m.group(1) for line in text.splitlines() for m in [re.search(r"(?:^|\s)(#.*)$", line)] if m]


def _get(d, path):
    for k in path:
        d = d[k]
    return d


def _has(d, path):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return False
        d = d[k]
    return True


def _set_paths(over, base, prefix=()):
    """(path, whether base has it) of every key a profile sets, as merge_params lays it over base."""
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            yield from _set_paths(v, base[k], (*prefix, k))
        else:
            yield (*prefix, k), k in base


def _all_leaves(d, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict) and v:
            yield from _all_leaves(v, (*prefix, k))
        else:
            yield (*prefix, k)


def test_paper_then_tiny_equals_tiny_on_fresh_smoke(repo, tmp_path_factory):
    fresh = tmp_path_factory.mktemp("fresh")
    (fresh / "params.yaml").write_text((ROOT / "params.yaml").read_text())
    only_tiny = _apply((fresh / "params.yaml", repo[1]), "tiny")
    stacked = _apply(repo, "paper", "tiny")
    tiny = yaml.safe_load((PROFILES / "tiny.yaml").read_text())
    expected = merge_params(BASE, tiny) | {"profile": "tiny"}
    assert yaml.safe_load(only_tiny) == expected
    assert yaml.safe_load(stacked) == expected  # paper's drives train_03.. and its sizes are gone
    assert "train_03:" not in stacked and "width: 1440" not in stacked and "road_seed: 3401" not in stacked
    assert stacked == only_tiny


@pytest.mark.parametrize("chain", [["paper"], ["tiny"], ["paper", "tiny"], ["tiny", "paper", "tiny"]])
def test_apply_then_smoke_gives_back_params_yaml_byte_for_byte(repo, chain):
    original = repo[0].read_text()
    assert _apply(repo, *chain) != original
    assert _apply(repo, "smoke") == original


def test_comments_order_and_other_sections_survive_an_apply(repo):
    original = repo[0].read_text()
    applied = _apply(repo, "paper")
    assert _comments(applied) == _comments(original)  # every comment, header included, in the same order
    top = [line.split(":")[0] for line in applied.splitlines() if line and not line.startswith((" ", "#"))]
    assert top == [
        line.split(":")[0] for line in original.splitlines() if line and not line.startswith((" ", "#"))
    ]
    for section in ("timeline:", "windows:"):  # untouched sections: the very same lines
        block = original[original.index(section):].split("\n\n")[0]
        assert block in applied
    assert (
        "    drives: [train_01, train_02, train_03, train_04, train_05, train_06, train_07, train_08, "
        "test_01, test_02, test_03]  # the drives to process" in applied
    )  # flow style kept, comment after the value
    # at the comment column
    assert "  width: 400                        # stored frame width (px)\n" in applied
    expected = (merge_params(BASE, yaml.safe_load((PROFILES / "paper.yaml").read_text()))
                | {"profile": "paper"})
    assert yaml.safe_load(applied) == expected | {"dvc_foreach": derive_foreach(expected)}


def test_apply_keeps_dvc_foreach_in_step_with_the_drives_it_sets(repo):
    original = yaml.safe_load(repo[0].read_text())
    assert "dvc_foreach" in original
    check_in_step(original)
    paper = yaml.safe_load(_apply(repo, "paper"))
    check_in_step(paper)  # the stages would refuse to run otherwise
    kia = [k for k in paper["dvc_foreach"]["can_drives"] if k.startswith("kia-")]
    assert kia == [f"kia-train_0{i}" for i in range(1, 9)] + ["kia-test_01", "kia-test_02", "kia-test_03"]
    assert yaml.safe_load(_apply(repo, "smoke"))["dvc_foreach"] == original["dvc_foreach"]


def test_user_edits_and_other_sections_stay_byte_for_byte(repo):
    params, _ = repo
    text = params.read_text().replace("  rate_hz: 50.0 ", "  rate_hz: 100.0")  # an edit outside the profiles
    text = text.replace("\nsimulate:\n", "\n  mycar:                           # a dataset a person added\n"
                        "    vehicle: dbc/my_car\n    drives: []  # none yet\n\nsimulate:\n")
    text += "\nstage_drives:                       # generated: one entry per stage\n" \
            "  decode: [kia/train_01, kia/test_01]  # flow list\n  frames: {kia: [train_01]}\n"
    params.write_text(text)
    applied = _apply(repo, "tiny")
    for kept in ("  rate_hz: 100.0",
                 "  mycar:                           # a dataset a person added\n"
                 "    vehicle: dbc/my_car\n    drives: []  # none yet\n",
                 text[text.index("\nstage_drives:"):]):
        assert kept in applied
    assert yaml.safe_load(applied)["datasets"]["mycar"] == {"vehicle": "dbc/my_car", "drives": []}
    assert _apply(repo, "paper", "smoke") == text


def test_smoke_yaml_covers_every_key_every_profile_sets():
    for name in OTHERS:
        over = yaml.safe_load((PROFILES / f"{name}.yaml").read_text())
        for path, in_base in _set_paths(over, BASE):
            dotted = ".".join(path)
            if in_base:  # overrides a smoke value: smoke.yaml must hold it
                assert _has(SMOKE, path), f"profiles/smoke.yaml lacks {dotted} (set by {name})"
            else:  # adds a key (a drive, a spec field): smoke.yaml holds the mapping it goes into, without it
                assert _has(SMOKE, path[:-1]) and isinstance(_get(SMOKE, path[:-1]), dict), (
                    f"{name}: {dotted}"
                )
                assert not _has(SMOKE, path), dotted


def test_smoke_yaml_equals_params_yaml():
    leaves = list(_all_leaves(SMOKE))
    assert leaves and "profile" not in SMOKE
    for path in leaves:
        assert _has(BASE, path), f"profiles/smoke.yaml has {'.'.join(path)}, params.yaml does not"
        assert _get(SMOKE, path) == _get(BASE, path), (
            f"profiles/smoke.yaml drifted from params.yaml at {path}"
        )
    for table in (("simulate", "kia"), ("simulate", "udacity")):  # drive tables are held whole
        assert _get(SMOKE, table) == _get(BASE, table)
    assert merge_params(BASE, SMOKE) == BASE


@pytest.mark.parametrize("previous, cut, named", [
    # a whole section
    ("paper", lambda s: s[: s.index("\ncamera_frames:")] + "\n", "camera_frames.width, camera_frames.height"),
    ("tiny", lambda s: s.replace("    render_workers: null\n", ""), "simulate.recording.render_workers"),
])
def test_restoring_a_key_smoke_yaml_lacks_is_an_error_naming_it(repo, capsys, previous, cut, named):
    params, profiles = repo
    _apply(repo, previous)
    (profiles / "smoke.yaml").write_text(cut((profiles / "smoke.yaml").read_text()))
    before = params.read_text()
    capsys.readouterr()
    assert _cli("profile", "apply", "smoke", "--params", str(params), "--profiles", str(profiles)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"n2c profile: error: {named}: set by profile "
                                                        f"'{previous}'"), err
    assert params.read_text() == before  # nothing written


def test_unknown_profile_is_a_one_line_error_listing_the_available(repo, capsys):
    params, profiles = repo
    before = params.read_text()
    assert _cli("profile", "apply", "nope", "--params", str(params), "--profiles", str(profiles)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nope" in err and "available: paper, smoke, study, tiny" in err, err
    assert params.read_text() == before
    params.write_text(before.replace("profile: smoke", "profile: custom"))  # a profile that is not there
    assert _cli("profile", "apply", "paper", "--params", str(params), "--profiles", str(profiles)) == 2
    assert "custom" in capsys.readouterr().err


def test_profile_list_marks_the_current_profile(tmp_path, capsys):
    params, tmp_path = tmp_path / "params.yaml", tmp_path / "profiles"
    tmp_path.mkdir()
    (tmp_path / "smoke.yaml").write_text("# The default.\nframes:\n  width: 200\n")
    (tmp_path / "big.yaml").write_text("\n# Big images (slow).\n# second line\nframes:\n  width: 999\n")
    (tmp_path / "bare.yaml").write_text("frames:\n  width: 1  # not a description\n")
    params.write_text("profile: big   # here\nframes:\n  width: 999\n")
    assert _cli("profile", "list", "--params", str(params), "--profiles", str(tmp_path)) == 0
    assert capsys.readouterr().out == "  bare\n* big    Big images (slow).\n  smoke  The default.\n"


def test_profile_list_of_the_repository(capsys):
    assert _cli("profile", "list", "--params", str(ROOT / "params.yaml"), "--profiles", str(PROFILES)) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line[:2] + line[2:].split()[0] for line in lines] == ["  paper", "* smoke", "  study", "  tiny"]
    assert "The `paper` profile:" in lines[0]
    # a sentence over two comment lines
    assert lines[2].endswith("(5 x 10 min of training drives, 2 x 5 min of test drives) and epochs for "
                             "LSTM-5 to learn more than the mean predictor.")


def test_profile_description_is_the_first_sentence_of_the_leading_comment(tmp_path):
    from pipeline.project.profiles import profile_description

    f = tmp_path / "p.yaml"
    f.write_text("# Long images, e.g. 400 x 400,\n#   for a GPU. Then more.\n# third\nkey: 1  # no\n")
    assert profile_description(f) == "Long images, e.g. 400 x 400, for a GPU."
    f.write_text("# No full stop\n# here\n\nkey: 1\n# after\n")
    assert profile_description(f) == "No full stop here"


def test_version(capsys, monkeypatch):
    import importlib.metadata
    import tomllib

    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    try:
        installed = importlib.metadata.version("n2c")
    except importlib.metadata.PackageNotFoundError:
        installed = pyproject
    with pytest.raises(SystemExit) as exit_:
        _cli("--version")
    assert exit_.value.code == 0 and capsys.readouterr().out == f"n2c {installed}\n"

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", missing)  # not installed: pyproject.toml's version
    with pytest.raises(SystemExit) as exit_:
        _cli("--version")
    assert exit_.value.code == 0 and capsys.readouterr().out == f"n2c {pyproject}\n"
