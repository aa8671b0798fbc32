"""The incremental layer runner (pipeline.scale.layer_runner, issue 23): which drives it recomputes, what a
failure or a SIGKILL leaves behind, the manifest's bytes, the recipe derived from dvc.yaml, the DVC
hashes it reads instead of re-hashing (checked against hashes DVC 3.67 itself wrote), and `n2c fleet
status`. Truth: a log of the drives each compute was called for, and outputs that are a known function of
their inputs."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from pipeline.scale.layer_runner import LayerFailed, layer_status, run_layer
from pipeline.scale.manifest import (
    JOURNAL,
    MANIFEST,
    DvcRecords,
    Recipe,
    dir_md5,
    input_hash,
    path_md5,
    read_manifest,
    stage_recipe,
    stage_spec,
)

ROOT = Path(__file__).resolve().parents[1]
RECIPE = Recipe(code={"stages/decode.py": "0" * 32}, params={"decode.chunk": 500}, vehicle="1" * 32 + ".dir")


class Upper:
    """A compute: part.txt = tag + the drive's raw log upper-cased; logs each call; may fail or hang."""

    def __init__(self, root: Path, tag: str = "v1", fail: str | None = None, hang: str | None = None):
        self.root, self.tag, self.fail, self.hang = str(root), tag, fail, hang

    def __call__(self, drive: str, tmp: Path) -> None:
        with open(Path(self.root, "calls.log"), "a") as f:
            f.write(drive + "\n")
        (tmp / "part.txt").write_text("partial")
        if drive == self.fail:
            raise ValueError(f"{drive}: bad log")
        if drive == self.hang:
            Path(self.root, "hanging").write_text(drive)
            while True:
                time.sleep(0.05)  # until killed
        raw = Path(self.root, "raw", drive, "can.log").read_text()
        (tmp / "part.txt").write_text(self.tag + raw.upper())


def _repo(tmp_path: Path, drives=("a", "b", "c")) -> Path:
    for d in drives:
        _write_raw(tmp_path, d, f"log of {d}\n")
    return tmp_path


def _write_raw(root: Path, drive: str, text: str) -> None:
    (root / "raw" / drive).mkdir(parents=True, exist_ok=True)
    (root / "raw" / drive / "can.log").write_text(text)


def _drives(root: Path) -> dict[str, list[str]]:
    return {p.name: [f"raw/{p.name}"] for p in sorted((root / "raw").iterdir())}


def _calls(root: Path) -> list[str]:
    log = root / "calls.log"
    out = sorted(log.read_text().split()) if log.exists() else []
    log.unlink(missing_ok=True)
    return out


def _outputs(out: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sorted(out.glob("drive=*/part.txt"))}


def _run(root: Path, recipe: Recipe = RECIPE, **kw):
    kw.setdefault("compute", Upper(root))
    return run_layer(root / "data/decoded/kia", _drives(root), recipe, root=root, **kw)


def test_first_run_computes_all_rerun_none_and_one_changed_input_exactly_one(tmp_path):
    root = _repo(tmp_path)
    out = root / "data/decoded/kia"
    run = _run(root)
    assert run.computed == ["a", "b", "c"] and _calls(root) == ["a", "b", "c"]
    assert _outputs(out) == {f"drive={d}": f"v1LOG OF {d.upper()}\n" for d in "abc"}
    manifest = (out / MANIFEST).read_bytes()
    mtime = (out / MANIFEST).stat().st_mtime_ns

    run = _run(root)
    assert run.computed == [] and _calls(root) == [] and run.up_to_date == ["a", "b", "c"]
    assert (out / MANIFEST).read_bytes() == manifest and (out / MANIFEST).stat().st_mtime_ns == mtime

    _write_raw(root, "b", "edited\n")
    assert layer_status(out, _drives(root), RECIPE, root=root) == {"a": "up-to-date", "b": "input",
                                                                    "c": "up-to-date"}
    run = _run(root)
    assert run.computed == ["b"] and _calls(root) == ["b"]
    assert _outputs(out)["drive=b"] == "v1EDITED\n"
    assert [h.source for h in run.inputs["b"]] == ["hashed (not tracked by DVC)"]


@pytest.mark.parametrize("part", ["code", "params", "vehicle"])
def test_a_recipe_change_recomputes_every_drive_and_says_which_part(tmp_path, part):
    root = _repo(tmp_path)
    _run(root)
    _calls(root)
    changed = {"code": Recipe({"stages/decode.py": "f" * 32}, RECIPE.params, RECIPE.vehicle),
               "params": Recipe(RECIPE.code, {"decode.chunk": 501}, RECIPE.vehicle),
               "vehicle": Recipe(RECIPE.code, RECIPE.params, "2" * 32 + ".dir")}[part]
    out = root / "data/decoded/kia"
    assert set(layer_status(out, _drives(root), changed, root=root).values()) == {part}
    assert _run(root, changed).computed == ["a", "b", "c"] and _calls(root) == ["a", "b", "c"]


def test_removed_drive_loses_its_output_added_one_is_the_only_one_computed(tmp_path):
    root = _repo(tmp_path)
    out = root / "data/decoded/kia"
    _run(root)
    _calls(root)
    import shutil

    shutil.rmtree(root / "raw/b")
    for debris in (".drive=b.k1ll3d_x.tmp", ".drive=b.old"):  # what killed computes of b left
        (out / debris).mkdir()
        (out / debris / "part.txt").write_text("partial")
        os.utime(out / debris, ns=(0, 0))
    (out / ".clock.k1ll3d_x").write_text("")  # and a run killed as it began
    os.utime(out / ".clock.k1ll3d_x", ns=(0, 0))
    assert layer_status(out, _drives(root), RECIPE, root=root)["b"] == "removed"
    run = _run(root)
    assert run.removed == ["b"] and run.computed == [] and not (out / "drive=b").exists()
    assert sorted(os.listdir(out)) == [MANIFEST, "drive=a", "drive=c"]
    assert sorted(read_manifest(out)) == ["a", "c"]

    _write_raw(root, "d", "new drive\n")
    assert layer_status(out, _drives(root), RECIPE, root=root)["d"] == "new"
    assert _run(root).computed == ["d"] and _calls(root) == ["d"]

    shutil.rmtree(out / "drive=a")  # an output lost behind the manifest's back
    assert layer_status(out, _drives(root), RECIPE, root=root)["a"] == "missing-output"
    assert _run(root).computed == ["a"] and _outputs(out)["drive=a"] == "v1LOG OF A\n"


def test_manifest_bytes_are_the_same_across_runs_and_engines_and_keys_are_sha256_of_parts(tmp_path):
    root = _repo(tmp_path)
    a, b = root / "data/decoded/x", root / "data/decoded/y"
    run_layer(a, _drives(root), RECIPE, Upper(root), engine="inprocess", root=root)
    run_layer(b, _drives(root), RECIPE, Upper(root), engine="local", workers=2, root=root)
    assert (a / MANIFEST).read_bytes() == (b / MANIFEST).read_bytes()
    assert _outputs(a) == _outputs(b)
    text = (a / MANIFEST).read_text()
    assert os.uname().nodename not in text and "local" not in text and "inprocess" not in text
    for d, e in json.loads(text)["drives"].items():
        raw_md5 = hashlib.md5((root / "raw" / d / "can.log").read_bytes()).hexdigest()
        listing = json.dumps([{"md5": raw_md5, "relpath": "can.log"}], sort_keys=True)
        dvc_hash = hashlib.md5(listing.encode()).hexdigest() + ".dir"
        assert e["input"] == hashlib.sha256(json.dumps([[f"raw/{d}", dvc_hash]], separators=(",", ":"))
                                            .encode()).hexdigest()
        assert e["code"] == hashlib.sha256(b'{"stages/decode.py":"' + b"0" * 32 + b'"}').hexdigest()
        assert e["vehicle"] == RECIPE.vehicle
        parts = {k: e[k] for k in ("code", "input", "params", "vehicle")}
        assert e["key"] == hashlib.sha256(json.dumps(parts, sort_keys=True, separators=(",", ":"))
                                          .encode()).hexdigest()


def test_a_failing_drive_keeps_its_previous_output_the_others_are_recorded_the_rerun_redoes_it(tmp_path):
    root = _repo(tmp_path)
    out = root / "data/decoded/kia"
    _run(root)
    before = read_manifest(out)
    for d in "abc":
        _write_raw(root, d, f"second log of {d}\n")
    with pytest.raises(LayerFailed, match="b: ValueError: b: bad log") as exc:
        _run(root, compute=Upper(root, fail="b"))
    assert exc.value.run.computed == ["a", "c"] and list(exc.value.run.failed) == ["b"]
    assert _outputs(out) == {"drive=a": "v1SECOND LOG OF A\n", "drive=b": "v1LOG OF B\n",
                             "drive=c": "v1SECOND LOG OF C\n"}
    after = read_manifest(out)
    assert after["b"] == before["b"] and after["a"] != before["a"] and after["c"] != before["c"]
    assert not (out / JOURNAL).exists() and [n for n in os.listdir(out) if n.startswith(".")] == []
    assert layer_status(out, _drives(root), RECIPE, root=root) == {"a": "up-to-date", "b": "input",
                                                                    "c": "up-to-date"}
    _calls(root)
    assert _run(root).computed == ["b"] and _calls(root) == ["b"]
    assert _outputs(out)["drive=b"] == "v1SECOND LOG OF B\n"


KILLED = """import sys
sys.path[:0] = [{root!r}]
from tests.test_layer_runner import Upper, RECIPE, _drives
from pipeline.scale.layer_runner import run_layer
from pathlib import Path
root = Path({tmp!r})
run_layer(root / "data/decoded/kia", _drives(root), RECIPE, Upper(root, hang="c"), root=root)
"""


def test_sigkill_mid_layer_keeps_previous_outputs_and_the_rerun_does_only_the_unfinished(tmp_path):
    root = _repo(tmp_path, drives="abcde")
    out = root / "data/decoded/kia"
    _run(root)
    for d in "abcde":
        _write_raw(root, d, f"second log of {d}\n")
    _calls(root)
    child = subprocess.Popen([sys.executable, "-c", KILLED.format(root=str(ROOT), tmp=str(root))],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120  # a guard against a hang, not a timing
    while not (root / "hanging").exists():
        assert child.poll() is None, child.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert _calls(root) == ["a", "b", "c"]  # a and b finished, c was killed mid-compute
    assert _outputs(out) == {"drive=a": "v1SECOND LOG OF A\n", "drive=b": "v1SECOND LOG OF B\n",
                             **{f"drive={d}": f"v1LOG OF {d.upper()}\n" for d in "cde"}}
    assert [n for n in os.listdir(out) if n.startswith(".drive=c.")], "the killed compute left its temp"
    assert layer_status(out, _drives(root), RECIPE, root=root) == {
        "a": "up-to-date", "b": "up-to-date", "c": "input", "d": "input", "e": "input"}

    assert _run(root).computed == ["c", "d", "e"] and _calls(root) == ["c", "d", "e"]
    assert _outputs(out) == {f"drive={d}": f"v1SECOND LOG OF {d.upper()}\n" for d in "abcde"}
    assert sorted(os.listdir(out)) == [MANIFEST] + [f"drive={d}" for d in "abcde"]


DVC_YAML = """
stages:
  decode:
    foreach: ${dvc_foreach.can_drives}
    do:
      cmd: python stages/decode.py ${item.dataset} ${item.drive}
      deps:
        - stages/decode.py
        - pipeline/dbc
        - ${item.vehicle}
        - ${item.raw}
      params:
        - decode
        - datasets.${item.dataset}.vehicle
        - other.yaml:
            - seed
      outs:
        - data/decoded/${item.dataset}/drive=${item.drive}
"""
PARAMS = {"decode": {"chunk_frames": 500}, "datasets": {"kia": {"vehicle": "dbc/kia"}},
          "dvc_foreach": {"can_drives": {
              f"kia-{d}": {"dataset": "kia", "drive": d, "vehicle": "dbc/kia", "raw": f"raw/{d}"}
              for d in "ab"}}}


def _stage_repo(root: Path) -> Path:
    (root / "dvc.yaml").write_text(DVC_YAML)
    (root / "params.yaml").write_text(yaml.safe_dump(PARAMS))
    (root / "other.yaml").write_text("seed: 7\n")
    for rel, text in {"stages/decode.py": "print(1)\n", "pipeline/dbc/load.py": "x = 1\n",
                      "pipeline/dbc/sub/plan.py": "y = 2\n",
                      "pipeline/dbc/__pycache__/load.cpython-311.pyc": "b",
                      "dbc/kia/vehicle.yaml": "name: kia\n"}.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    _repo(root, "ab")
    return root


def test_recipe_from_a_dvc_yaml_entry_equals_its_declared_deps_and_params(tmp_path):
    root = _stage_repo(tmp_path)
    item = PARAMS["dvc_foreach"]["can_drives"]["kia-a"]
    spec = stage_spec(root / "dvc.yaml", "decode", item)
    assert spec.code == ("stages/decode.py", "pipeline/dbc")
    assert spec.params == ("decode", "datasets.kia.vehicle", "other.yaml:seed")
    assert spec.vehicle == "dbc/kia" and spec.data == ("raw/a",)
    recipe = stage_recipe(root, spec)
    md5 = {r: hashlib.md5((root / r).read_bytes()).hexdigest()
           for r in ("stages/decode.py", "pipeline/dbc/load.py", "pipeline/dbc/sub/plan.py")}
    assert dict(recipe.code) == md5  # every file of a folder dep, bytecode left out
    assert dict(recipe.params) == {"decode": {"chunk_frames": 500}, "datasets.kia.vehicle": "dbc/kia",
                                   "other.yaml:seed": 7}
    vehicle_md5 = hashlib.md5(b"name: kia\n").hexdigest()
    assert recipe.vehicle == dir_md5([{"md5": vehicle_md5, "relpath": "vehicle.yaml"}])
    with pytest.raises(KeyError, match="raw"):
        stage_spec(root / "dvc.yaml", "decode", {"dataset": "kia", "drive": "a", "vehicle": "dbc/kia"})
    (root / "other.yaml").write_text("other: 1\n")
    with pytest.raises(KeyError, match="seed"):
        stage_recipe(root, spec)


def test_the_real_decode_stage_recipe_lists_every_untemplated_dep():
    entry = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["decode"]["do"]
    item = {"dataset": "kia", "drive": "train_01", "vehicle": "dbc/kia_soul_ev",
            "raw": "data/sim/kia/train_01"}
    spec = stage_spec(ROOT / "dvc.yaml", "decode", item)
    assert spec.code == tuple(d for d in entry["deps"] if d not in ("${item.vehicle}", "${item.raw}"))
    assert spec.params == tuple(p.replace("${item.dataset}", "kia") for p in entry["params"])
    assert spec.vehicle == "dbc/kia_soul_ev" and spec.data == ("data/sim/kia/train_01",)


# What `dvc add drives` wrote (DVC 3.67.1) for drives/{d1/a.log: "hello\n", d1/sub/b.csv: "1,2\n",
# d2/a.log: "world\n"}, and `dvc add d1` of d1 alone in another repo:
DVC_DRIVES = "796140c69060e28515dc3677b2acd5cc.dir"
DVC_D1 = "9d24989c9cfb0ad0a008466a46f037df.dir"
DVC_LISTING = [{"md5": "b1946ac92492d2347c6235b4d2611184", "relpath": "d1/a.log"},
               {"md5": "3ecfad755fa825f7a17c5526ec44e651", "relpath": "d1/sub/b.csv"},
               {"md5": "591785b794601e212b260e25925636fd", "relpath": "d2/a.log"}]


def _tracked(root: Path, listing=DVC_LISTING) -> Path:
    for rel, text in {"d1/a.log": "hello\n", "d1/sub/b.csv": "1,2\n", "d2/a.log": "world\n"}.items():
        (root / "drives" / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / "drives" / rel).write_text(text)
    obj = root / ".dvc/cache/files/md5" / DVC_DRIVES[:2] / DVC_DRIVES[2:]
    obj.parent.mkdir(parents=True)
    obj.write_text(json.dumps(listing, sort_keys=True))
    (root / "drives.dvc").write_text(f"outs:\n- md5: {DVC_DRIVES}\n  size: 16\n  nfiles: 3\n  hash: md5\n"
                                     "  path: drives\n")
    t = time.time_ns()
    for p in (root / "drives").rglob("*"):
        os.utime(p, ns=(t - 10**9, t - 10**9))
    os.utime(root / "drives.dvc", ns=(t, t))
    return root


def test_hashes_equal_dvcs_and_a_drive_hash_comes_from_the_dir_object_not_from_rehashing(tmp_path):
    root = _tracked(tmp_path)
    assert path_md5(root / "drives") == DVC_DRIVES and path_md5(root / "drives/d1") == DVC_D1
    records = DvcRecords(root)
    h = input_hash(records, "drives/d1")
    assert (h.md5, h.source) == (DVC_D1, "dvc:drives.dvc")
    assert input_hash(records, "drives").md5 == DVC_DRIVES

    # a listing whose md5s differ from the files: used as it is, so nothing was re-hashed
    other = tmp_path / "other"
    fake = [dict(e, md5="0" * 32) if e["relpath"] == "d1/a.log" else e for e in DVC_LISTING]
    _tracked(other, fake)
    h = input_hash(DvcRecords(other), "drives/d1")
    assert h.source == "dvc:drives.dvc" and h.md5 == dir_md5([{"md5": "0" * 32, "relpath": "a.log"},
                                                              fake[1] | {"relpath": "sub/b.csv"}])
    # edited after DVC recorded it: hashed, and the hash is the workspace's
    (other / "drives/d1/a.log").write_text("HELLO\n")
    os.utime(other / "drives/d1/a.log", ns=(time.time_ns() + 10**9,) * 2)
    h = input_hash(DvcRecords(other), "drives/d1")
    assert h.source == "hashed (DVC record differs from the workspace)"
    assert h.md5 == path_md5(other / "drives/d1") != DVC_D1
    (other / "drives/d1/extra.log").write_text("x")  # a file DVC does not list
    os.utime(other / "drives/d1/extra.log", ns=(0, 0))
    assert input_hash(DvcRecords(other), "drives/d1").source.startswith("hashed")


def test_fleet_status_on_a_small_layer(tmp_path, capsys):
    from pipeline.cli import main
    from pipeline.scale.layer_runner import layer_inputs

    root = _stage_repo(tmp_path)
    recipe, drives = layer_inputs(root, "decode", "kia")
    assert drives == {"a": ["raw/a"], "b": ["raw/b"]}
    run_layer(root / "data/decoded/kia", drives, recipe, Upper(root), root=root)
    (root / "data/timeline/kia").mkdir(parents=True)
    _write_raw(root, "b", "edited\n")
    assert main(["fleet", "status", "--root", str(root)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "decoded/kia: 1 of 2 drive(s) stale" and out[1] == "  b: input"
    assert out[2].startswith("timeline/kia: no manifest") and "per-drive DVC stages" in out[2]
    (root / "params.yaml").write_text(yaml.safe_dump({**PARAMS, "decode": {"chunk_frames": 1}}))
    assert main(["fleet", "status", "--root", str(root), "--layer", "decoded", "--dataset", "kia"]) == 0
    assert capsys.readouterr().out.splitlines() == ["decoded/kia: 2 of 2 drive(s) stale", "  a: params",
                                                    "  b: params"]


def test_the_engine_starts_only_when_a_drive_is_stale(tmp_path, monkeypatch):
    root = _repo(tmp_path)
    _run(root)
    monkeypatch.setitem(sys.modules, "ray", None)  # any attempt to start Ray fails loudly
    assert _run(root, engine="ray").computed == []
    _write_raw(root, "a", "edited\n")
    with pytest.raises(RuntimeError, match="optional extra"):
        _run(root, engine="ray")
    monkeypatch.setenv("N2C_LAYER_ENGINE", "ray")  # the engine comes from outside the recipe
    with pytest.raises(RuntimeError, match="optional extra"):
        _run(root)
    assert _run(root, engine="inprocess").computed == ["a"]


def test_inputs_recorded_in_dvc_lock_or_per_drive_dvc_files_and_a_missing_dir_object(tmp_path):
    root = _tracked(tmp_path)  # drives/ as DVC listed it, now an upstream stage's out in dvc.lock
    (root / "drives.dvc").unlink()
    obj = root / ".dvc/cache/files/md5" / DVC_DRIVES[:2] / DVC_DRIVES[2:]
    legacy = root / ".dvc/cache" / DVC_DRIVES[:2] / DVC_DRIVES[2:]  # DVC 2's cache layout
    legacy.parent.mkdir(parents=True)
    obj.rename(legacy)
    (root / "dvc.lock").write_text(yaml.safe_dump({"schema": "2.0", "stages": {"decode@kia": {
        "cmd": "x", "outs": [{"path": "drives", "hash": "md5", "md5": DVC_DRIVES, "nfiles": 3}]}}}))
    h = input_hash(DvcRecords(root), "drives/d2")
    assert (h.md5, h.source) == (dir_md5([DVC_LISTING[2] | {"relpath": "a.log"}]), "dvc:dvc.lock")
    assert input_hash(DvcRecords(root), "drives/d1/sub/b.csv").md5 == DVC_LISTING[1]["md5"]
    legacy.unlink()
    h = input_hash(DvcRecords(root), "drives/d2")
    assert h.source == "hashed (.dir object not in the DVC cache)" and h.md5 == path_md5(root / "drives/d2")

    (root / "dvc.lock").unlink()  # one .dvc per drive (n2c drive add today): the record names the drive
    (root / "drives/d1.dvc").write_text(f"outs:\n- md5: {DVC_D1}\n  hash: md5\n  path: d1\n")
    sub = root / ".dvc/cache/files/md5" / DVC_D1[:2] / DVC_D1[2:]
    sub.parent.mkdir(parents=True)
    sub.write_text(json.dumps([DVC_LISTING[0] | {"relpath": "a.log"},
                               DVC_LISTING[1] | {"relpath": "sub/b.csv"}]))
    assert input_hash(DvcRecords(root), "drives/d1") == input_hash(DvcRecords(root), root / "drives/d1")
    assert input_hash(DvcRecords(root), "drives/d1").source == "dvc:drives/d1.dvc"
    assert input_hash(DvcRecords(root), "drives/d2").source == "hashed (not tracked by DVC)"
