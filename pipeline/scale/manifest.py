"""What a layer stage's per-drive keys are made of: DVC-compatible content hashes, the hashes DVC already
recorded (`.dvc` files, `dvc.lock` outs and the `.dir` objects in its cache), a stage's recipe (its code
and params, derived from its `dvc.yaml` entry) and the layer's `_manifest.json`.

Hashes are DVC 3's: a file is the md5 of its bytes; a folder is ``<md5>.dir``, the md5 of the JSON listing
``[{"md5": ..., "relpath": ...}, ...]`` (sorted by relpath, keys sorted) that DVC stores as the `.dir`
object in its cache. A sub-folder of a DVC-tracked folder gets the hash `dvc add` would give it, computed
from the parent's `.dir` object, so a digest is the same whether it came from DVC's records or from
hashing the files: only the cost differs, and `InputHash.source` says which was used.
"""

from __future__ import annotations

import configparser
import hashlib
import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MANIFEST = "_manifest.json"
JOURNAL = "_manifest.journal"  # per-drive lines appended during a run, folded into the manifest at its end
FORMAT = "n2c-layer-manifest/1"
PARTS = ("code", "params", "vehicle", "input")  # what a drive's key is made of, in the order reasons use
_CODE_SKIP = ("__pycache__",)
_ITEM = re.compile(r"\$\{item\.([A-Za-z0-9_]+)\}")


# --- DVC-compatible hashes ------------------------------------------------------------------------------

def file_md5(path: str | Path, chunk: int = 1 << 20) -> str:
    """The md5 of a file's bytes, as DVC 3 records it."""
    h = hashlib.md5()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def dir_md5(entries: Iterable[Mapping[str, str]]) -> str:
    """DVC's hash of a folder from its listing (relpath -> md5 entries): ``<md5 of the JSON>.dir``."""
    listing = sorted(({"md5": e["md5"], "relpath": e["relpath"]} for e in entries),
                     key=lambda e: e["relpath"])
    return hashlib.md5(json.dumps(listing, sort_keys=True).encode()).hexdigest() + ".dir"


def _files(path: Path, skip: Sequence[str] = ()) -> list[str]:
    """Relative posix paths of the files under `path`, sorted (folders named in `skip` left out)."""
    out = []
    for top, dirs, names in os.walk(path, followlinks=True):
        dirs[:] = [d for d in dirs if d not in skip]
        rel = Path(top).relative_to(path)
        out.extend((rel / n).as_posix() for n in names if not n.endswith(".pyc"))
    return sorted(out)


def path_md5(path: str | Path) -> str:
    """DVC's hash of a file or folder, by hashing its files."""
    path = Path(path)
    if path.is_dir():
        return dir_md5({"md5": file_md5(path / r), "relpath": r} for r in _files(path))
    return file_md5(path)


def sha256_json(obj: Any) -> str:
    """sha256 of canonical JSON (sorted keys, no spaces): the digest of a recipe part or of a key."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


# --- what DVC already recorded --------------------------------------------------------------------------

@dataclass(frozen=True)
class InputHash:
    """An input's DVC hash and where it came from: ``dvc:<record file>`` or ``hashed`` (with why)."""

    path: str
    md5: str
    source: str


@dataclass
class DvcRecords:
    """The hashes a DVC repository at `root` recorded (`.dvc` files beside their data, `dvc.lock` outs)
    and its `.dir` objects, read lazily and once per run."""

    root: Path
    _lock: dict[str, str] | None = None
    _objects: dict[str, list[dict] | None] = field(default_factory=dict)
    _subs: dict[str, dict[str, list[dict]]] = field(default_factory=dict)
    _dvcfiles: dict[Path, str | None] = field(default_factory=dict)

    def cache_dir(self) -> Path:
        """The DVC cache: `cache.dir` of .dvc/config.local or .dvc/config, else .dvc/cache."""
        for name in ("config.local", "config"):
            cfg = configparser.ConfigParser()
            try:
                cfg.read(self.root / ".dvc" / name, encoding="utf-8")
            except configparser.Error:
                continue
            if cfg.has_option("cache", "dir"):
                return (self.root / ".dvc" / cfg.get("cache", "dir").strip("'\"")).resolve()
        return self.root / ".dvc" / "cache"

    def lock_outs(self) -> dict[str, str]:
        """dvc.lock: out path -> md5, over every stage."""
        if self._lock is None:
            self._lock = {}
            lock = self.root / "dvc.lock"
            if lock.is_file():
                import yaml

                loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
                data = yaml.load(lock.read_text(encoding="utf-8"), Loader=loader) or {}
                for stage in (data.get("stages") or {}).values():
                    for out in stage.get("outs") or ():
                        if out.get("md5"):
                            self._lock[Path(out["path"]).as_posix()] = out["md5"]
        return self._lock

    def record(self, rel: str) -> tuple[str, str, Path] | None:
        """The nearest DVC-tracked path at or above `rel`: (that path, its md5, the file recording it)."""
        parts = Path(rel).parts
        for n in range(len(parts), 0, -1):
            tracked = Path(*parts[:n])
            dvcfile = self.root / tracked.parent / f"{tracked.name}.dvc"
            if dvcfile in self._dvcfiles or dvcfile.is_file():
                if dvcfile not in self._dvcfiles:
                    self._dvcfiles[dvcfile] = _dvcfile_md5(dvcfile, tracked.name)
                md5 = self._dvcfiles[dvcfile]
                if md5:
                    return tracked.as_posix(), md5, dvcfile
        outs = self.lock_outs()
        for n in range(len(parts), 0, -1):
            tracked = Path(*parts[:n]).as_posix()
            if tracked in outs:
                return tracked, outs[tracked], self.root / "dvc.lock"
        return None

    def dir_object(self, md5: str) -> list[dict] | None:
        """The listing a `.dir` hash names, from the DVC cache (DVC 3's files/md5/, else 2.x's layout)."""
        if md5 not in self._objects:
            cache, name = self.cache_dir(), md5
            self._objects[md5] = None
            for obj in (cache / "files" / "md5" / name[:2] / name[2:], cache / name[:2] / name[2:]):
                if obj.is_file():
                    self._objects[md5] = json.loads(obj.read_text(encoding="utf-8"))
                    break
        return self._objects[md5]

    def sub_listing(self, md5: str, prefix: str) -> list[dict] | None:
        """The entries of `.dir` object `md5` under folder `prefix` (relpaths made relative to it), from
        an index of every folder of the listing built once (a drive's lookup does not scan the dataset)."""
        listing = self.dir_object(md5)
        if listing is None:
            return None
        if not prefix:
            return listing
        if md5 not in self._subs:
            index: dict[str, list[dict]] = {}
            for e in listing:
                parts = e["relpath"].split("/")
                for n in range(1, len(parts)):
                    index.setdefault("/".join(parts[:n]), []).append(
                        {"md5": e["md5"], "relpath": "/".join(parts[n:])})
            self._subs[md5] = index
        return self._subs[md5].get(prefix, [])


def _dvcfile_md5(dvcfile: Path, name: str) -> str | None:
    import yaml

    data = yaml.safe_load(dvcfile.read_text(encoding="utf-8")) or {}
    for out in data.get("outs") or ():
        if Path(out.get("path", "")).as_posix() == name and out.get("md5"):
            return out["md5"]
    return None


def _unchanged_since(path: Path, files: Sequence[str], record: Path) -> bool:
    """No file of `path` was modified after `record` was written (a cheap stat, no reading)."""
    limit = record.stat().st_mtime_ns
    try:
        if not files:
            return path.stat().st_mtime_ns <= limit
        return all((path / f).stat().st_mtime_ns <= limit for f in files)
    except OSError:
        return False


def input_hash(records: DvcRecords, rel: str | Path) -> InputHash:
    """An input's DVC hash, from DVC's records when they match the workspace, else by hashing its files.

    A record is used when the workspace holds exactly the files it lists and none was modified after the
    record was written; otherwise (edited without `dvc add`, not tracked, `.dir` object not in the cache)
    the files are hashed, and the source says so."""
    if Path(rel).is_absolute():
        rel = Path(rel).resolve().relative_to(records.root.resolve())
    rel = Path(rel).as_posix()
    path = records.root / rel
    if not path.exists():
        raise FileNotFoundError(f"{rel}: input does not exist")
    found = records.record(rel)
    if found is None:
        return InputHash(rel, path_md5(path), "hashed (not tracked by DVC)")
    tracked, md5, recfile = found
    source = f"dvc:{recfile.relative_to(records.root).as_posix()}"
    if not md5.endswith(".dir"):
        if tracked == rel and path.is_file() and _unchanged_since(path, [], recfile):
            return InputHash(rel, md5, source)
        return InputHash(rel, path_md5(path), "hashed (DVC record differs from the workspace)")
    prefix = "" if tracked == rel else rel[len(tracked) + 1:]
    if path.is_file():
        folder, _, name = prefix.rpartition("/")
        sub = records.sub_listing(md5, folder)
        entry = next((e for e in sub or () if e["relpath"] == name), None)
        if entry and _unchanged_since(path, [], recfile):
            return InputHash(rel, entry["md5"], source)
        return InputHash(rel, path_md5(path), "hashed (DVC record differs from the workspace)")
    sub = records.sub_listing(md5, prefix)
    if sub is None:
        return InputHash(rel, path_md5(path), "hashed (.dir object not in the DVC cache)")
    files = _files(path)
    if [e["relpath"] for e in sorted(sub, key=lambda e: e["relpath"])] != files or not _unchanged_since(
            path, files, recfile):
        return InputHash(rel, path_md5(path), "hashed (DVC record differs from the workspace)")
    return InputHash(rel, md5 if not prefix else dir_md5(sub), source)


def inputs_digest(hashes: Sequence[InputHash]) -> str:
    """A drive's input part: sha256 over its inputs' paths and DVC hashes."""
    return sha256_json(sorted([h.path, h.md5] for h in hashes))


# --- a stage's recipe -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class StageSpec:
    """What a stage's `dvc.yaml` entry declares, `${item.x}` filled: code deps, params, the vehicle folder
    (the dep `${item.vehicle}`) and the other item-templated deps (per-drive or per-dataset data)."""

    code: tuple[str, ...]
    params: tuple[str, ...]
    vehicle: str | None = None
    data: tuple[str, ...] = ()


@dataclass(frozen=True)
class Recipe:
    """A stage's code (file -> md5) and params (name -> value), and its vehicle folder's hash."""

    code: Mapping[str, str]
    params: Mapping[str, Any]
    vehicle: str = ""

    def parts(self) -> dict[str, str]:
        """The digests of the recipe's parts of a key: code, params, vehicle."""
        return {"code": sha256_json(dict(self.code)), "params": sha256_json(dict(self.params)),
                "vehicle": self.vehicle}


def fill_item(text: str, item: Mapping[str, Any]) -> str:
    """`${item.x}` replaced by item[x]; a key the item lacks is an error (never an empty path)."""
    def sub(m: re.Match) -> str:
        if m.group(1) not in item:
            raise KeyError(f"{text}: the item has no {m.group(1)!r} (it has {', '.join(sorted(item))})")
        return str(item[m.group(1)])

    return _ITEM.sub(sub, text)


def stage_spec(dvc_yaml: Mapping[str, Any] | str | Path, stage: str, item: Mapping[str, Any]) -> StageSpec:
    """Stage `stage` of a dvc.yaml (a path or its parsed content), its `${item.x}` filled from `item`:
    deps without a template are code, `${item.vehicle}` is the vehicle, other templated deps are data."""
    if not isinstance(dvc_yaml, Mapping):
        import yaml

        dvc_yaml = yaml.safe_load(Path(dvc_yaml).read_text(encoding="utf-8")) or {}
    try:
        entry = dvc_yaml["stages"][stage]
    except KeyError:
        raise KeyError(f"dvc.yaml has no stage {stage!r}") from None
    entry = entry.get("do", entry)
    code, data, vehicle = [], [], None
    for dep in entry.get("deps") or ():
        if dep == "${item.vehicle}":
            vehicle = fill_item(dep, item)
        elif "${" in dep:
            data.append(fill_item(dep, item))
        else:
            code.append(dep)
    params: list[str] = []
    for p in entry.get("params") or ():
        if isinstance(p, Mapping):  # {other.yaml: [keys]}
            for file, keys in p.items():
                params.extend(f"{fill_item(file, item)}:{fill_item(k, item)}" for k in keys or ())
        else:
            params.append(fill_item(p, item))
    return StageSpec(tuple(code), tuple(params), vehicle, tuple(data))


def _param_value(root: Path, name: str, loaded: dict[str, Any], default_file: str) -> Any:
    file, _, key = name.rpartition(":") if ":" in name else (default_file, "", name)
    if file not in loaded:
        import yaml

        loaded[file] = yaml.safe_load((root / file).read_text(encoding="utf-8")) or {}
    value: Any = loaded[file]
    for part in key.split("."):
        if not isinstance(value, Mapping) or part not in value:
            raise KeyError(f"{file}: no param {key!r} (a stage declares it)")
        value = value[part]
    return value


def code_hashes(root: str | Path, code: Iterable[str]) -> dict[str, str]:
    """file -> md5 for every declared code dep (a folder: each file in it, bytecode caches left out)."""
    root = Path(root)
    out: dict[str, str] = {}
    for dep in code:
        path = root / dep
        if path.is_dir():
            for r in _files(path, _CODE_SKIP):
                out[(Path(dep) / r).as_posix()] = file_md5(path / r)
        elif path.is_file():
            out[Path(dep).as_posix()] = file_md5(path)
        else:
            raise FileNotFoundError(f"{dep}: a declared code dependency does not exist")
    return out


def stage_recipe(root: str | Path, spec: StageSpec, params_file: str = "params.yaml") -> Recipe:
    """The recipe of a stage as declared: its code files hashed, its params' values, its vehicle's hash."""
    root = Path(root)
    loaded: dict[str, Any] = {}
    params = {p: _param_value(root, p, loaded, params_file) for p in spec.params}
    vehicle = path_md5(root / spec.vehicle) if spec.vehicle else ""
    return Recipe(code_hashes(root, spec.code), params, vehicle)


# --- the manifest ---------------------------------------------------------------------------------------

def drive_entry(recipe_parts: Mapping[str, str], input_digest: str) -> dict[str, str]:
    """A drive's manifest entry: its key's parts and the key (sha256 over them)."""
    parts = {**recipe_parts, "input": input_digest}
    return {**parts, "key": sha256_json(parts)}


def read_manifest(out_dir: str | Path) -> dict[str, dict[str, str]] | None:
    """drive -> entry from `<out_dir>/_manifest.json` with a killed run's journal folded in (None: no
    manifest and no journal). Journal lines are written after their drive's output was renamed into place;
    a torn last line is ignored."""
    out_dir = Path(out_dir)
    path, journal = out_dir / MANIFEST, out_dir / JOURNAL
    if not path.is_file() and not journal.is_file():
        return None
    drives: dict[str, dict[str, str]] = {}
    if path.is_file():
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != FORMAT:
            raise ValueError(f"{path}: format {data.get('format')!r}, expected {FORMAT!r}")
        drives = dict(data.get("drives") or {})
    if journal.is_file():
        for line in journal.read_text(encoding="utf-8").splitlines():
            try:
                rec = json.loads(line)
                drives[rec["drive"]] = rec["entry"]
            except (ValueError, KeyError, TypeError):
                continue  # torn by a kill
    return drives


def manifest_text(drives: Mapping[str, Mapping[str, str]]) -> str:
    """The manifest's bytes: sorted keys, one drive a line; nothing about host, time or engine."""
    lines = [f"  {json.dumps(d)}: {json.dumps(dict(drives[d]), sort_keys=True)}" for d in sorted(drives)]
    body = "{\n" + ",\n".join(lines) + "\n}" if lines else "{}"
    return f'{{"drives": {body}, "format": "{FORMAT}"}}\n'


def append_journal(out_dir: Path, drive: str, entry: Mapping[str, str]) -> None:
    """Record one finished drive at once (its output is in place), so a kill keeps it."""
    with open(out_dir / JOURNAL, "a", encoding="utf-8") as f:
        f.write(json.dumps({"drive": drive, "entry": dict(entry)}, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())
