"""Read and rewrite params.yaml without losing what a person wrote in it (comments, order, flow style).

`n2c profile apply`, `n2c dataset add` and `n2c drive add` edit params.yaml in place; a plain
`yaml.safe_dump` would drop every comment. ruamel.yaml (already installed with DVC) round-trips them.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def _yaml():
    from ruamel.yaml import YAML

    y = YAML(typ="rt")
    y.preserve_quotes = True
    y.width = 4096  # never re-wrap a line the person wrote on one line
    y.indent(mapping=2, sequence=4, offset=2)
    y.representer.add_representer(type(None),
                                  lambda rep, _: rep.represent_scalar("tag:yaml.org,2002:null", "null"))
    return y


def load_roundtrip(path: str | Path) -> Any:
    """params.yaml as a ruamel CommentedMap: edit it like a dict, then `save_roundtrip`."""
    with open(path, encoding="utf-8") as fh:
        return _yaml().load(fh)


def dumps_roundtrip(doc: Any) -> str:
    """The document as YAML text, comments and layout kept."""
    buf = io.StringIO()
    _yaml().dump(doc, buf)
    return buf.getvalue()


def save_roundtrip(doc: Any, path: str | Path) -> None:
    """Write the document atomically (temp file beside it, then rename), comments and layout kept."""
    from pipeline.core.atomic import write_text_atomic

    write_text_atomic(dumps_roundtrip(doc), Path(path))


def flow(value: Any) -> Any:
    """A list or mapping that is written on one line (`[a, b]`, `{k: v}`), as params.yaml writes them."""
    from ruamel.yaml.comments import CommentedMap, CommentedSeq

    if isinstance(value, dict):
        out = CommentedMap(value)
    elif isinstance(value, (list, tuple)):
        out = CommentedSeq(value)
    else:
        return value
    out.fa.set_flow_style()
    return out


def to_plain(node: Any) -> Any:
    """A ruamel node as plain Python data (dict, list, bool, int, float, str, None): what the stages see
    through yaml.safe_load, so a round-trip document compares equal to it."""
    if isinstance(node, Mapping):
        return {str(k): to_plain(v) for k, v in node.items()}
    if isinstance(node, (list, tuple)):
        return [to_plain(v) for v in node]
    for kind in (bool, int, float, str):
        if isinstance(node, kind):
            return kind(node)
    return node
