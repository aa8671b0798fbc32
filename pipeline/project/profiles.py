"""Parameter profiles: `profiles/<name>.yaml` overrides params.yaml key by key (nested mappings merge,
lists and scalars replace).

`params.yaml` is the `smoke` profile (the default). Every other profile is an override file merged over
the smoke defaults, never over another profile: `n2c profile apply NAME` first puts back, from
`profiles/smoke.yaml`, every key that the profile named by params.yaml's `profile:` key set (a key it
added to a mapping smoke.yaml holds whole, e.g. a drive only `paper` has, is removed; a key smoke.yaml
cannot give back is an error naming it), then merges `profiles/NAME.yaml` and sets `profile: NAME`. So
`apply paper` then `apply tiny` equals `apply tiny`, and `apply smoke` returns to the default.
`profiles/smoke.yaml` holds the smoke value of every key any other profile sets (tests/test_profiles.py
checks it covers them and matches params.yaml).

params.yaml is edited in place (project.params_file, ruamel.yaml): its comments, key order and flow style
are kept, and only the keys the two profiles set change: user-added datasets and every other section
stay byte for byte, except the generated `dvc_foreach`, which is re-derived from `datasets` (a profile
such as `paper` sets a dataset's drives, and the stages refuse to run while it is out of step).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.project.params_file import to_plain

SMOKE = "smoke"  # the default profile: params.yaml as committed


class ProfileError(ValueError):
    """A profile cannot be applied (a key smoke.yaml does not cover, an unknown current profile)."""


def merge_params(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `override` applied: mappings merge recursively; lists and scalars replace."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_params(out[key], value)
        else:
            out[key] = value
    return out


# ---------------------------------------------------------------- listing


def profile_names(profiles_dir: str | Path) -> list[str]:
    """The profiles in a directory (`<name>.yaml`), sorted."""
    return sorted(p.stem for p in Path(profiles_dir).glob("*.yaml"))


_ABBREVIATIONS = ("e.g.", "i.e.", "cf.", "vs.", "etc.")


def profile_description(path: str | Path) -> str:
    """The first sentence of a profile's leading comment block, without the `#`s ("" if it has none);
    a sentence may run over several comment lines."""
    words: list[str] = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        text = line.strip()
        if not text.startswith("#"):
            if words or text:
                break
            continue
        words += text.lstrip("#").split()
        for i, w in enumerate(words):
            if w.endswith(".") and w.lower() not in _ABBREVIATIONS:
                return " ".join(words[: i + 1])
    return " ".join(words)


def list_profiles(profiles_dir: str | Path) -> list[tuple[str, str]]:
    """(name, description) of every profile in the directory, sorted by name."""
    return [(name, profile_description(Path(profiles_dir) / f"{name}.yaml"))
            for name in profile_names(profiles_dir)]


def current_profile(params_path: str | Path) -> str:
    """The profile params.yaml says it holds (its top-level `profile:` key; smoke if it has none)."""
    import yaml

    try:
        params = yaml.safe_load(Path(params_path).read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:
        raise ProfileError(f"{params_path}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    return str(params.get("profile") or SMOKE) if isinstance(params, Mapping) else SMOKE


def _profile_path(profiles_dir: Path, name: str) -> Path:
    path = profiles_dir / f"{name}.yaml"
    if not path.is_file():
        names = profile_names(profiles_dir)
        raise FileNotFoundError(f"no profile {name!r} in {profiles_dir}/ "
                                f"(available: {', '.join(names) or 'none'})")
    return path


# ---------------------------------------------------------------- in-place edits of the round-trip document


def _same(a: Any, b: Any) -> bool:
    """Equal as data, with bool, int and float kept apart (True is not 1, 1 is not 1.0)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def _is_flow(node: Any) -> bool | None:
    fa = getattr(node, "fa", None)
    return None if fa is None else bool(fa.flow_style())


def _copy(node: Any, flow: bool | None = None) -> Any:
    """A comment-free copy of a profile's value for params.yaml: mappings and lists keep the flow style they
    had in the profile file (or `flow`, the style of the value they replace); scalars keep their spelling."""
    from ruamel.yaml.comments import CommentedMap, CommentedSeq

    if isinstance(node, Mapping):
        out = CommentedMap((k, _copy(v)) for k, v in node.items())
    elif isinstance(node, (list, tuple)):
        out = CommentedSeq(_copy(v) for v in node)
    else:
        return node
    if (_is_flow(node) if flow is None else flow):
        out.fa.set_flow_style()
    else:
        out.fa.set_block_style()
    return out


def _set(doc: Any, key: str, value: Any, after: str | None = None) -> None:
    """doc[key] = value, leaving the text alone where the value is unchanged; a new key goes after `after`."""
    if key in doc:
        old = doc[key]
        if _same(to_plain(old), to_plain(value)):
            return
        same_kind = (isinstance(old, Mapping) == isinstance(value, Mapping)
                     and isinstance(old, list) == isinstance(value, list))
        doc[key] = _copy(value, _is_flow(old) if same_kind else None)
    elif after is not None and after in doc:
        doc.insert(list(doc).index(after) + 1, key, _copy(value))
    else:
        doc[key] = _copy(value)


def _merge_into(doc: Any, override: Mapping[str, Any]) -> None:
    """merge_params(doc, override), in place (comments and layout of everything it does not set kept)."""
    previous = None
    for key, value in override.items():
        if key == "profile":
            continue
        current = doc.get(key)
        if isinstance(value, Mapping) and isinstance(current, Mapping):
            _merge_into(current, value)
        else:
            _set(doc, key, value, after=previous)
        previous = key


def _covers(set_value: Any, current: Any) -> bool:
    """Whether `current` holds nothing beyond what a profile's `set_value` put there (no other keys)."""
    if not isinstance(current, Mapping):
        return True
    if not isinstance(set_value, Mapping):
        return False
    return all(k in set_value and _covers(set_value[k], v) for k, v in current.items())


def _leaf_paths(value: Any, path: tuple[str, ...]) -> list[str]:
    """The dotted keys a value sets: `frames.width, frames.height` for `frames: {width: .., height: ..}`."""
    if isinstance(value, Mapping) and value:
        return [p for k, v in value.items() for p in _leaf_paths(v, (*path, str(k)))]
    return [".".join(path)]


def _restore(doc: Any, previous: Mapping[str, Any], smoke: Mapping[str, Any], ctx: tuple[str, Path],
             path: tuple[str, ...] = ()) -> None:
    """Undo a profile in place: every key it set gets its smoke value back; a key it added to a mapping that
    smoke.yaml holds whole (a drive, a field of a drive spec) is removed. A key smoke.yaml cannot give back is
    a ProfileError naming it."""
    name, smoke_path = ctx
    for key, set_value in previous.items():
        if key == "profile":
            continue
        dotted = ".".join((*path, str(key)))
        current = doc.get(key)
        if key in smoke:
            default = smoke[key]
            if (isinstance(set_value, Mapping) and isinstance(default, Mapping)
                    and isinstance(current, Mapping)):
                _restore(current, set_value, default, ctx, (*path, str(key)))
            else:
                _set(doc, key, default)
        elif not path:
            keys = ", ".join(_leaf_paths(set_value, (str(key),)))
            raise ProfileError(f"{keys}: set by profile {name!r} but not in {smoke_path}, so the smoke value "
                               f"cannot be restored; add it to {smoke_path}")
        elif key in doc:
            # Removing it is right only if smoke.yaml holds this mapping whole (every other key params.yaml
            # has here is in smoke.yaml or was set by the profile): else smoke.yaml merely forgot the key.
            others = [k for k in doc if k not in smoke and k not in previous]
            if others or not _covers(set_value, current):
                parent = ".".join(path)
                raise ProfileError(f"{dotted}: set by profile {name!r} but not in {smoke_path}, which does "
                                   f"not hold {parent} whole, so the smoke value cannot be restored; "
                                   f"add it to {smoke_path}")
            del doc[key]


def _comment_at(line: str) -> int | None:
    """Where a YAML line's end-of-line comment starts (None: no comment after code); quotes are skipped."""
    quote, prev = None, ""
    i = 0
    while i < len(line):
        ch = line[i]
        if quote == '"' and ch == "\\":
            i += 2
            continue
        if quote and ch == quote:
            if quote == "'" and line[i + 1 : i + 2] == "'":
                i += 2
                continue
            quote = None
        elif not quote and ch in "\"'" and prev in ("", ":", "[", "{", ",", "-"):
            quote = ch
        elif not quote and ch == "#" and i > 0 and line[i - 1] in " \t":
            return i if line[:i].strip() else None
        if not ch.isspace():
            prev = ch
        i += 1
    return None


def _realign_comments(old: str, new: str) -> str:
    """The lines a profile changed get their end-of-line comment where params.yaml puts them: at the file's
    comment column, or two spaces after the value when it is longer (ruamel keeps the column the old value
    had, so an apply and its undo would not give the same text back). Unchanged lines are not touched."""
    import difflib
    from collections import Counter

    old_lines, new_lines = old.splitlines(keepends=True), new.splitlines(keepends=True)
    columns = Counter()
    for line in old_lines:
        at = _comment_at(line)
        # padded to the column, not pushed by its value
        if at is not None and len(line[:at].rstrip()) + 2 < at:
            columns[at] += 1
    if not columns:
        return new
    column = columns.most_common(1)[0][0]
    out = list(new_lines)
    matcher = difflib.SequenceMatcher(None, old_lines, new_lines, autojunk=False)
    for tag, _, _, j1, j2 in matcher.get_opcodes():
        if tag == "equal":
            continue
        for j in range(j1, j2):
            at = _comment_at(out[j])
            if at is not None:
                code = out[j][:at].rstrip()
                out[j] = code + " " * max(column - len(code), 2) + out[j][at:]
    return "".join(out)


def _load(path: Path, what: str = "a profile is a mapping of parameter overrides") -> Any:
    """A YAML file as a ruamel round-trip mapping ({} when empty); a ProfileError when it is not one."""
    from ruamel.yaml.error import YAMLError

    from pipeline.project.params_file import load_roundtrip

    try:
        data = load_roundtrip(path)
    except YAMLError as exc:
        raise ProfileError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ProfileError(f"{path}: {what}")
    return data


def apply_profile(params_path: str | Path, profile_path: str | Path) -> dict[str, Any]:
    """Rewrite params_path in place (atomically, comments kept) as the smoke defaults merged with the profile;
    returns the new params as plain data. The profile params.yaml held before is undone first, from
    smoke.yaml beside `profile_path`, so profiles never stack."""
    from pipeline.core.atomic import write_text_atomic
    from pipeline.project.params_file import dumps_roundtrip

    params_path, profile_path = Path(params_path), Path(profile_path)
    profiles_dir = profile_path.parent
    target = _load(_profile_path(profiles_dir, profile_path.stem))
    smoke_path = profiles_dir / f"{SMOKE}.yaml"
    if not smoke_path.is_file():
        raise FileNotFoundError(f"{smoke_path}: missing (the smoke value of every key the profiles set)")
    before = params_path.read_text(encoding="utf-8")
    doc = _load(params_path, "not a mapping of parameters")
    if not doc:
        raise ProfileError(f"{params_path}: empty")
    was = str(doc.get("profile") or SMOKE)
    if was != SMOKE:  # params.yaml holds smoke + the edits of a person: nothing to undo
        previous_path = profiles_dir / f"{was}.yaml"
        if not previous_path.is_file():
            raise ProfileError(f"{params_path} says `profile: {was}` but {previous_path} does not exist, "
                               "so its keys cannot be restored to smoke "
                               f"(available: {', '.join(profile_names(profiles_dir))})")
        _restore(doc, _load(previous_path), _load(smoke_path), (was, smoke_path))
    _merge_into(doc, target)
    if "dvc_foreach" in doc:  # derived from `datasets` (a profile may set their drives): keep it in step
        from pipeline.project.dataset_edit import sync_foreach

        sync_foreach(doc)
    if "profile" in doc:
        doc["profile"] = profile_path.stem
    else:
        doc.insert(0, "profile", profile_path.stem)
    write_text_atomic(_realign_comments(before, dumps_roundtrip(doc)), params_path)
    return to_plain(doc)
