"""`n2c dbc check|show`: how n2c loads a DBC (strict, lenient, dialect rewrites) and what is in it.

Both load each file exactly as the pipeline does (pipeline.dbc.load_dbc: strict first, then strict=False
with the overlapping signals as a warning; opendbc's dialects normalised with a warning per construct and
line). `check` reports per file and, when any file cannot be loaded, ends with one error line and exit 2;
`show` lists the messages, or one message's signals, as aligned text. Nothing heavy is imported until a
command runs (`n2c --help`).
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import sys
from pathlib import Path
from typing import Any

from pipeline.cli.common import EXIT_OK, HELP_FORMAT, CliError, examples

EXAMPLES = """
examples:
  n2c dbc check dbc/kia_soul_ev/kia_soul_ev.dbc ~/opendbc/opendbc/dbc/*.dbc
  n2c dbc check --json dbc/mycar/*.dbc          # a list of per-file objects, for scripts
  n2c dbc show dbc/kia_soul_ev/kia_soul_ev.dbc  # every message: id, extended, length, cycle time, senders
  n2c dbc show dbc/kia_soul_ev/kia_soul_ev.dbc ESP12   # one message's signals (also by id: 0x220)
"""

_LINE_PREFIX = re.compile(r"^(lines? [\d, ]+(?: \(\+\d+ more\))?): (.*)$", re.DOTALL)
_IN_MESSAGE = re.compile(r"in message (\w+)")
_MESSAGE_DEF = re.compile(r"(?m)^[ \t]*BO_\s+(\d+)\s+(\w+)\s*:")


def add_subparser(sub, add) -> None:
    """The `dbc` command, on the top-level parser's subparsers (`add` makes a command)."""
    epilog = examples(EXAMPLES)
    p = add("dbc", "DBC files as n2c loads them: check that they load (strict, lenient, dialects), show them",
            epilog)
    dsub = p.add_subparsers(dest="dbc_command", metavar="ACTION", required=True)
    c = dsub.add_parser("check", help="load each DBC as the pipeline does: messages, signals, strict or "
                        "lenient, every warning with its line; exit 2 if any cannot be loaded",
                        epilog=epilog, formatter_class=HELP_FORMAT)
    c.add_argument("files", nargs="+", metavar="FILE", help="DBC files")
    c.add_argument("--json", action="store_true", help="print a JSON list of per-file objects")
    c.set_defaults(func=cmd_dbc_check)
    c = dsub.add_parser("show", help="the messages of a DBC, or with MESSAGE (name or id such as 0x220) "
                        "its signals", epilog=epilog, formatter_class=HELP_FORMAT)
    c.add_argument("file", metavar="FILE", help="a DBC file")
    c.add_argument("message", nargs="?", metavar="MESSAGE", help="message name or frame id (0x220, 544)")
    c.set_defaults(func=cmd_dbc_show)


# ----------------------------------------------------------------------------------------------------
# check
# ----------------------------------------------------------------------------------------------------


def _source_text(path: str, encoding: str | None) -> str:
    """The text cantools parsed (normalised where the dialect rewrites applied; same lines as the file)."""
    from pipeline.dbc import normalise_dbc

    raw = Path(path).read_bytes()
    text = raw.decode(encoding or "cp1252")
    return normalise_dbc(text).text if encoding else text


def _message_lines(text: str) -> dict[str, int]:
    """Message name -> line of its BO_ definition."""
    out: dict[str, int] = {}
    for m in _MESSAGE_DEF.finditer(text):
        out.setdefault(m.group(2), text.count("\n", 0, m.start()) + 1)
    return out


def _split_warning(path: str, warning: str, lines: dict[str, int]) -> tuple[str | None, str]:
    """(its line(s) as 'line N' / 'lines N, M', or None; the text) of a loader warning about `path`."""
    text = warning[len(path) + 2:] if warning.startswith(f"{path}: ") else warning
    m = _LINE_PREFIX.match(text)
    if m:
        return m.group(1), m.group(2)
    m = _IN_MESSAGE.search(text)
    if m and m.group(1) in lines:
        return f"line {lines[m.group(1)]}", text
    return None, text


def check_file(path: str) -> dict[str, Any]:
    """Load one DBC as the pipeline would; a JSON-ready report (ok, strict, counts, warnings, overlaps)."""
    from pipeline.dbc import DbcError, load_dbc
    from pipeline.dbc.load import overlapping_signals

    report: dict[str, Any] = {"path": path, "ok": False, "strict": None, "messages": 0, "signals": 0,
                              "dialect_rewrites": 0, "warnings": [], "overlaps": [], "error": None}
    try:
        loaded = load_dbc(path)
        db = loaded.db
    except (DbcError, OSError) as exc:
        report["error"] = str(exc)
        return report
    except Exception as exc:  # noqa: BLE001 - whatever cantools raises for a file that changed meanwhile
        report["error"] = f"DBC file {path!r} cannot be loaded: {exc}"
        return report
    lines = _message_lines(_source_text(path, loaded.encoding))
    report.update(ok=True, strict=loaded.strict, sha256=loaded.sha256, messages=len(db.messages),
                  signals=sum(len(m.signals) for m in db.messages))
    for w in loaded.warnings:
        where, text = _split_warning(path, w, lines)
        report["warnings"].append({"line": where, "text": text})
        report["dialect_rewrites"] += text.startswith("DBC dialect:")
    if not loaded.strict:
        for msg in db.messages:
            pairs = sorted({tuple(sorted((a, b))) for a, bs in overlapping_signals(msg).items() for b in bs})
            if pairs:
                report["overlaps"].append({"message": msg.name, "line": lines.get(msg.name),
                                           "signals": [list(p) for p in pairs]})
    return report


def _format_check(rep: dict[str, Any]) -> list[str]:
    if not rep["ok"]:
        return [f"{rep['path']}: FAILED: {rep['error']}"]
    mode = "strict" if rep["strict"] else "lenient (strict=False)"
    if rep["dialect_rewrites"]:
        mode += ", dialect normalised"
    out = [f"{rep['path']}: OK: {rep['messages']} messages, {rep['signals']} signals, {mode}"]
    for w in rep["warnings"]:
        out.append(f"  warning: {w['line']}: {w['text']}" if w["line"] else f"  warning: {w['text']}")
    for o in rep["overlaps"]:
        where = f"line {o['line']}: " if o["line"] else ""
        pairs = ", ".join(f"{a} & {b}" for a, b in o["signals"])
        out.append(f"  overlap: {where}message {o['message']}: {pairs}")
    return out


def cmd_dbc_check(args: argparse.Namespace) -> int:
    reports = [check_file(f) for f in args.files]
    if args.json:
        print(json.dumps(reports, indent=2))
    else:
        for rep in reports:
            print("\n".join(_format_check(rep)))
        ok = [r for r in reports if r["ok"]]
        strict = sum(1 for r in ok if r["strict"])
        print(f"{len(reports)} file(s): {len(ok)} loaded ({strict} strict, {len(ok) - strict} lenient), "
              f"{len(reports) - len(ok)} failed")
    failed = [r for r in reports if not r["ok"]]
    if failed:  # after the report: one error line, exit 2
        raise CliError(f"{len(failed)} of {len(reports)} file(s) cannot be loaded: {failed[0]['error']}")
    return EXIT_OK


# ----------------------------------------------------------------------------------------------------
# show
# ----------------------------------------------------------------------------------------------------


def _num(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) < 1e15):
        return str(int(v))
    return repr(float(v))


def _table(header: list[str], rows: list[list[str]], right: set[int]) -> list[str]:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        parts = [c.rjust(w) if i in right else c.ljust(w)
                 for i, (c, w) in enumerate(zip(cells, widths, strict=True))]
        return "  ".join(parts).rstrip()

    return [line(header), *(line(r) for r in rows)]


def _find_message(db: Any, key: str) -> Any:
    for m in db.messages:
        if m.name == key:
            return m
    try:
        fid = int(key, 0)
    except ValueError:
        fid = None
    if fid is not None:
        hits = [m for m in db.messages if m.frame_id == (fid & 0x1FFFFFFF)]
        exact = [m for m in hits if m.is_extended_frame == bool(fid & 0x80000000 or fid > 0x7FF)]
        if exact or hits:
            return (exact or hits)[0]
        raise CliError(f"no message with id 0x{fid:X} in the DBC")
    close = difflib.get_close_matches(key, [m.name for m in db.messages], n=3, cutoff=0.6)
    hint = f" (did you mean {', '.join(close)}?)" if close else ""
    raise CliError(f"no message {key!r} in the DBC{hint}")


def _messages_table(db: Any) -> list[str]:
    rows = []
    for m in sorted(db.messages, key=lambda m: (m.is_extended_frame, m.frame_id)):
        rows.append([f"0x{m.frame_id:X}", "yes" if m.is_extended_frame else "no", str(m.length),
                     f"{m.cycle_time} ms" if m.cycle_time else "-", str(len(m.signals)), m.name,
                     ",".join(m.senders) or "-"])
    return _table(["ID", "EXTENDED", "LENGTH", "CYCLE", "SIGNALS", "NAME", "SENDERS"], rows, {2, 3, 4})


def _signals_table(msg: Any) -> list[str]:
    mux = any(s.is_multiplexer or s.multiplexer_ids for s in msg.signals)
    rows = []
    for s in sorted(msg.signals, key=lambda s: (s.start, s.name)):
        kind = "float" if s.is_float else ("signed" if s.is_signed else "unsigned")
        choices = " ".join(f"{int(k)}={v}" for k, v in (s.choices or {}).items())
        row = [s.name, str(s.start), str(s.length), "big" if s.byte_order == "big_endian" else "little", kind,
               _num(s.scale), _num(s.offset), _num(s.minimum), _num(s.maximum), s.unit or "-"]
        if mux:
            ids = ",".join(map(str, s.multiplexer_ids)) if s.multiplexer_ids else "-"
            row.append("M" if s.is_multiplexer else ids)
        rows.append([*row, choices or "-"])
    header = ["SIGNAL", "START", "LENGTH", "ORDER", "TYPE", "FACTOR", "OFFSET", "MIN", "MAX", "UNIT"]
    header += ["MUX"] if mux else []
    return _table([*header, "CHOICES"], rows, {1, 2, 5, 6, 7, 8})


def cmd_dbc_show(args: argparse.Namespace) -> int:
    try:
        return _show(args)
    except OSError as exc:  # one line, exit 2
        raise CliError(str(exc)) from exc


def _show(args: argparse.Namespace) -> int:
    from pipeline.dbc import DbcError, load_dbc

    try:
        loaded = load_dbc(args.file)
        db = loaded.db
    except DbcError as exc:
        raise CliError(str(exc)) from exc
    for w in loaded.warnings:
        print(f"warning: {w}", file=sys.stderr)
    mode = "strict" if loaded.strict else "lenient (strict=False)"
    if args.message is None:
        signals = sum(len(m.signals) for m in db.messages)
        print(f"{args.file}: {len(db.messages)} messages, {signals} signals, {mode}")
        print("\n".join(_messages_table(db)))
        return EXIT_OK
    msg = _find_message(db, args.message)
    senders = ",".join(msg.senders) or "-"
    cycle = f"{msg.cycle_time} ms" if msg.cycle_time else "-"
    print(f"{msg.name}: id 0x{msg.frame_id:X} ({'extended' if msg.is_extended_frame else 'standard'}), "
          f"{msg.length} bytes, cycle {cycle}, senders {senders}, {len(msg.signals)} signals")
    if msg.comment:
        print(f"comment: {msg.comment}")
    print("\n".join(_signals_table(msg)))
    return EXIT_OK
