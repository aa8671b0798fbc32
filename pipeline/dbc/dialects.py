"""Normalise the DBC dialects real files are written in (commaai/opendbc's) into text cantools parses.

Many public DBCs use constructs cantools' grammar rejects although their meaning is plain. Before cantools
parses a DBC, `normalise_dbc` rewrites exactly those constructs, each a small rewrite of a few tokens on one
line (no line is added or removed, so cantools' line numbers still point into the file):

* a message comment written ``CM_ SG_ <id> "...";`` (no signal name)  -> ``CM_ BO_ <id> "...";``
* a comment written ``CM_ <id> "...";`` (no ``BO_``)                   -> ``CM_ BO_ <id> "...";``
* a 29-bit id written without the extended flag (``BO_ 506855454 ...``, above 0x7FF, bit 31 clear) -> the
  id with bit 31 set (``id | 0x80000000``), in the ``BO_`` line and in every statement that refers to the
  message by its id (``CM_``, ``BA_``, ``VAL_``, ``SIG_VALTYPE_``, ``BO_TX_BU_``, ``SG_MUL_VAL_``, ...)
* an id above 29 bits of the form ``0x40000000 | byte << 16 | 11-bit id`` (bit 31 clear; opendbc's
  ``toyota_2017_ref_pt.dbc``: ``BO_ 1075840528 MET1S01_20`` is 0x40200610) -> the 11-bit standard id
  (0x610), in the ``BO_`` line and every reference. No CAN frame has such an id; the file is a Toyota
  reference DBC whose messages opendbc's own Toyota DBCs define with the same signals under the 11-bit id
  (0x610 BODY_CONTROL_STATE_2, 0x620 BODY_CONTROL_STATE: see `_tagged_standard_id`)
* a number without its leading zero (``(.25,-500)``, ``-.5``)         -> ``0.25``, ``-0.5``
* a message or signal name that starts with a digit (``4a7MFC``)       -> ``_4a7MFC`` wherever it is used
  (a message name of digits only, ``BO_ 854 356: ...``, in its ``BO_`` line: nothing else names a message)
* a ``VAL_`` / ``VAL_TABLE_`` statement without its closing ``;`` (the next statement would be rejected
  where it stands)                                                      -> the ``;`` is added
* a ``CM_`` statement without its closing ``;`` (``CM_ "Generated from ..."`` before the next statement)
  -> the ``;`` is added. A bus comment ``CM_ "..."`` that stands between two messages (``CM_ "Front
  target"`` right above ``BO_ 1664 CLUSTER_F``) stays what DBC makes of it, a comment of the bus (cantools
  joins those), not one of the message after it: its warning says so
* a ``VAL_`` / ``SIG_VALTYPE_`` for a signal its message does not have (cantools refuses the whole file)
  -> blanked out (spaces; its line breaks stay)

Text inside strings (comments may span lines) and ``//`` comments is never rewritten: the rewrites run on
a masked copy of the text in which those are blanked out (same length, same line breaks). Each rewrite
targets a construct cantools rejects, so a DBC cantools parses is returned unchanged (`Normalised.changed`
False) and loads exactly as before. `Normalised.warnings(path)` names every construct with its lines.
"""

from __future__ import annotations

import bisect
import re
from collections.abc import Callable
from dataclasses import dataclass

from pipeline.dbc.ids import EXT_FLAG, MAX_EXTENDED_ID, MAX_STANDARD_ID

# cantools' DBC tokenizer: strings (may span lines; \" escapes a quote) and // comments to the end of a line.
_STRING_OR_COMMENT = re.compile(r'"(?:\\"|[^"])*?"|//[^\n]*', re.DOTALL)
_NUMBER = re.compile(r"[-+]?\d+\.?\d*(?:[eE][+-]?\d+)?")  # cantools' NUMBER token
_WORD_CHARS = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_")

# Cheap tests on the raw text (each starts with a literal, so `re` scans fast): a DBC that matches none needs
# no rewrite and skips the masked scan. A false positive (e.g. in a comment's text) only costs that scan.
_MAYBE = (
    re.compile(r'CM_\s+SG_\s+\d+\s+"'),
    re.compile(r"CM_\s+\d"),
    re.compile(r"BO_\s+\d+\s+\d\w*\s*:"),
    re.compile(r"SG_\s+\d+[A-Za-z_]"),
    re.compile(r"VAL_[ \t][^;\n]*\n"),
    re.compile(r'CM_[ \t][^;\n]*"[ \t]*\r?(?:\n|$)'),  # a CM_ line that ends with its string, no ';'
)
_POINT_DIGIT = re.compile(r"\.\d")
_BO_ID = re.compile(r"BO_\s+(\d{4,10})\s")

# The rewrites, on the masked text (a match only counts where its keyword starts a token).
_SG_COMMENT = re.compile(r'CM_\s+(SG_)\s+\d+\s+"')
_BARE_COMMENT = re.compile(r'CM_\s+(\d+)(?![\w.])\s*"')
_NO_LEADING_ZERO = re.compile(r"([-+]?)\.\d+(?:[eE][+-]?\d+)?")
_MESSAGE_DEF = re.compile(r"BO_\s+(\d+)\s+(\w+)\s*:")
_SIGNAL_DEF = re.compile(r"SG_\s+(\w+)(?=[ \t\w]*:)")
# Statements that name a message by its id: the id is the number right after the keyword.
_ID_REFERENCE = re.compile(
    r"(?:BO_|SG_|CM_|VAL_|SIG_VALTYPE_|BO_TX_BU_|SG_MUL_VAL_|SIG_GROUP_|SIG_TYPE_REF_|BU_BO_REL_\s+\w+)"
    r"\s+(\d+)(?![\w.])"
)
_VALUE_STATEMENT = re.compile(r"(?m)^[ \t]*(VAL_TABLE_|VAL_|SIG_VALTYPE_)[ \t]+(\w+)(?:\s+(\w+))?")
_STATEMENT_START = re.compile(r"(?m)^[ \t]*(?:[A-Z][A-Z_]*_|VERSION)(?!\w)")
_KEYWORD = re.compile(r"(?:[A-Z][A-Z_]*_|VERSION)(?!\w)")
# A comment statement up to its string's opening quote (all on the CM_ line, as every DBC writer puts it).
_COMMENT = re.compile(r'CM_(?:[ \t]+(?:SG_|BO_|EV_|BU_)(?!\w))?(?:[ \t]+[-+\w]+){0,2}[ \t]*"')

# Vector's holder of the signals no message has; cantools skips it whatever its id (often 0x40000000).
_INDEPENDENT = "VECTOR__INDEPENDENT_SIG_MSG"
# Toyota's ids above 29 bits: 0x40000000 | a byte << 16 | an 11-bit id (see _tagged_standard_id).
TAG_FLAG = 0x40000000
_TAG_BITS = TAG_FLAG | 0xFF0000 | MAX_STANDARD_ID

KINDS: dict[str, str] = {
    "sg_comment": 'message comment written CM_ SG_ <id> "..." (no signal name), read as CM_ BO_ <id>',
    "bare_comment": 'comment written CM_ <id> "..." (no BO_), read as the message comment CM_ BO_ <id>',
    "extended_id": "29-bit id written without the extended flag",
    "tagged_id": "id above 29 bits (0x40000000 | byte << 16 | 11-bit id), read as the 11-bit id",
    "leading_zero": "number written without its leading zero",
    "digit_name": "name starts with a digit",
    "missing_semicolon": "statement without its closing ';'",
    "orphan": "statement for a signal the message does not have",
}


@dataclass(frozen=True)
class Rewrite:
    """One rewritten construct: its line (1-based, in the file), kind (a key of KINDS) and warning text."""

    line: int
    kind: str
    subject: str  # what the warnings group by: '' (the construct), a name or an id
    note: str
    replacement: str = ""  # the text put in its place (for a renamed name: the new name)


@dataclass(frozen=True)
class Normalised:
    """The text cantools should parse and the rewrites that made it from the file's text."""

    text: str
    rewrites: tuple[Rewrite, ...] = ()

    @property
    def changed(self) -> bool:
        return bool(self.rewrites)

    def renames(self) -> dict[str, str]:
        """Old name -> new name of every message or signal that was renamed."""
        return {r.subject: r.replacement for r in self.rewrites if r.kind == "digit_name"}

    def warnings(self, path: str) -> list[str]:
        """One warning per construct (per renamed name, per re-flagged id), naming the lines it is on."""
        groups: dict[tuple[str, str], list[Rewrite]] = {}
        for r in self.rewrites:
            groups.setdefault((r.kind, r.subject), []).append(r)
        out = []
        for rs in groups.values():
            lines = sorted({r.line for r in rs})
            where = f"line {lines[0]}" if len(lines) == 1 else f"lines {_line_list(lines)}"
            out.append(f"{path}: {where}: DBC dialect: {rs[0].note}")
        return out


def _line_list(lines: list[int], most: int = 12) -> str:
    shown = ", ".join(str(n) for n in lines[:most])
    return shown + (f" (+{len(lines) - most} more)" if len(lines) > most else "")


def needs_normalising(text: str) -> bool:
    """Whether `text` may hold a construct `normalise_dbc` rewrites (False: it certainly holds none)."""
    if any(p.search(text) for p in _MAYBE):
        return True
    if any(_token_start(text, m.start()) for m in _POINT_DIGIT.finditer(text)):  # .5, not 0.5
        return True
    return any(MAX_STANDARD_ID < int(m.group(1)) < EXT_FLAG for m in _BO_ID.finditer(text))


def _tagged_standard_id(fid: int) -> int | None:
    """The 11-bit id of an id written ``0x40000000 | byte << 16 | 11-bit id`` (bit 31 clear), else None.

    opendbc's toyota_2017_ref_pt.dbc (a Toyota reference DBC) writes 32 messages so, e.g. ``BO_ 1075840528
    MET1S01_20`` (0x40200610, the byte 0x20 in the name) and ``BO_ 1074791968 BDB1S01_10`` (0x40100620).
    Such an id is no CAN id (standard ids have 11 bits, extended ones 29) nor the extended flag (bit 31, see
    pipeline.dbc.ids), and opendbc's parser keeps it as written, so no frame ever matches it there. What it
    means shows in opendbc's own Toyota DBCs (generator/toyota/_toyota_2017.dbc): they define the same
    messages with the same signals under the 11-bit id, 0x610 BODY_CONTROL_STATE_2 (UI_SPEED 23|8 = MET_SPD,
    METER_SLIDER_BRIGHTNESS_PCT 30|7 = RHEOSTAT, UNITS 63|3 = UNIT_0) and 0x620 BODY_CONTROL_STATE
    (PARKING_BRAKE 60|1 = PKB_BDB, DOOR_OPEN_FL 45|1 = DCTY). So the frame is the standard frame of the low
    11 bits; the byte above them is the value of the message's first byte (its ``*_ID`` signal), which n2c
    does not check. Only ids of exactly this form are read so; any other id above 29 bits stays an error.
    """
    if MAX_EXTENDED_ID < fid < EXT_FLAG and fid & TAG_FLAG and fid & ~_TAG_BITS == 0:
        return fid & MAX_STANDARD_ID
    return None


def _token_start(text: str, pos: int) -> bool:
    """Whether the keyword, name or number at `pos` starts a token (no word character or '.' right before)."""
    return pos == 0 or (text[pos - 1] not in _WORD_CHARS and text[pos - 1] != ".")


def _mask(text: str) -> str:
    """`text` with string contents and // comments blanked out (NUL), same length and line breaks."""
    parts: list[str] = []
    last = 0
    for m in _STRING_OR_COMMENT.finditer(text):
        parts.append(text[last:m.start()])
        s = m.group()
        if s[0] == '"':
            parts.append('"' + "\n".join("\0" * len(p) for p in s[1:-1].split("\n")) + '"')
        else:
            parts.append("\0" * len(s))
        last = m.end()
    parts.append(text[last:])
    return "".join(parts)


Edit = Callable[[int, int, str, str, str, str], None]


def normalise_dbc(text: str, *, force: bool = False) -> Normalised:
    """The DBC text with the dialect constructs rewritten (see the module docstring) and the rewrites made.

    Without `force`, a text that `needs_normalising` clears is returned as is without a scan. That test
    cannot see a VAL_ / SIG_VALTYPE_ for a signal its message lacks: the loader scans with `force` when
    cantools rejects a file the quick test cleared (pipeline.dbc.load)."""
    if not force and not needs_normalising(text):
        return Normalised(text)
    masked = _mask(text)
    line_starts = [0] + [m.end() for m in re.finditer("\n", masked)]
    edits: list[tuple[int, int, str]] = []
    rewrites: list[Rewrite] = []

    def edit(start: int, end: int, new: str, kind: str, subject: str, note: str) -> None:
        edits.append((start, end, new))
        rewrites.append(Rewrite(bisect.bisect_right(line_starts, start), kind, subject, note, new))

    def matches(pattern: re.Pattern[str]):  # noqa: ANN202 - an iterator of re.Match
        return (m for m in pattern.finditer(masked) if _token_start(masked, m.start()))

    for m in matches(_SG_COMMENT):
        edit(m.start(1), m.end(1), "BO_", "sg_comment", "", KINDS["sg_comment"])
    for m in matches(_BARE_COMMENT):
        edit(m.start(1), m.start(1), "BO_ ", "bare_comment", "", KINDS["bare_comment"])
    for m in _NO_LEADING_ZERO.finditer(masked):
        point = m.start() + len(m.group(1))
        if _token_start(masked, point):  # the char before the '.' is a sign, a space, '(', ',', '[' or '|'
            fixed = m.group(1) + "0" + m.group()[len(m.group(1)):]
            edit(point, point, "0", "leading_zero", "",
                 f"{KINDS['leading_zero']}, e.g. {m.group()} read as {fixed}")
    _value_statements(masked, matches, edit)
    _comment_semicolons(masked, matches, edit)
    _message_ids(masked, matches, edit)
    _digit_names(masked, matches, edit)
    if not edits:
        return Normalised(text)

    edits.sort(key=lambda e: (e[0], e[1]))  # an insertion before a replacement at the same place
    out: list[str] = []
    last = 0
    for start, end, new in edits:
        if start < last:  # inside a statement that was blanked out
            continue
        out.append(text[last:start])
        out.append(new)
        last = end
    out.append(text[last:])
    return Normalised("".join(out), tuple(sorted(rewrites, key=lambda r: r.line)))


def _value_statements(masked: str, matches, edit: Edit) -> None:  # noqa: ANN001 - normalise_dbc's `matches`
    """VAL_ / VAL_TABLE_ statements that reach the next statement (or the end) without ';': add it. VAL_ and
    SIG_VALTYPE_ statements for a signal its message lacks (cantools refuses the whole file): blank them
    out."""
    signals: dict[str, set[str]] = {}  # message id (as written) -> its signals
    defs = sorted([(m.start(), "BO_", m.group(1)) for m in matches(_MESSAGE_DEF)]
                  + [(m.start(), "SG_", m.group(1)) for m in matches(_SIGNAL_DEF)])
    current: set[str] | None = None
    for _, kind, value in defs:
        if kind == "BO_":
            current = signals.setdefault(str(int(value)), set())
        elif current is not None:
            current.add(value)
    for m in _VALUE_STATEMENT.finditer(masked):
        keyword = m.group(1)
        line_end = masked.find("\n", m.end())
        nxt = _STATEMENT_START.search(masked, line_end + 1) if line_end != -1 else None
        stop = nxt.start() if nxt else len(masked)
        semi = masked.find(";", m.end(), stop)
        end = semi + 1
        if semi == -1:  # after the statement's last token: not after a // comment or the line break
            end = stop
            while end > m.end() and masked[end - 1] in " \t\r\n\0":
                end -= 1
        start = m.start(1)
        if keyword != "VAL_TABLE_" and m.group(2).isdigit() and m.group(3):
            fid, sig = str(int(m.group(2))), m.group(3)
            if sig not in signals.get(fid, ()):
                blank = "".join(c if c == "\n" else " " for c in masked[start:end])
                why = (f"message {fid} has no signal {sig}" if fid in signals
                       else f"no message has the id {fid}")
                edit(start, end, blank, "orphan", f"{keyword} {fid} {sig}",
                     f"{keyword} {fid} {sig}: {why}; the statement is ignored")
                continue
        if keyword != "SIG_VALTYPE_" and semi == -1:
            edit(end, end, ";", "missing_semicolon", keyword,
                 f"{keyword} {KINDS['missing_semicolon']} (the next statement, or the file's end, follows), "
                 "';' added")


def _comment_semicolons(masked: str, matches, edit: Edit) -> None:  # noqa: ANN001 - see normalise_dbc
    """CM_ statements whose string the next statement (or the file's end) follows without ';': add it."""
    messages = [m.start() for m in matches(_MESSAGE_DEF)]
    for m in matches(_COMMENT):
        close = masked.find('"', m.end())
        if close == -1 or masked[m.end():close].strip("\0\n"):  # not a string _mask blanked out
            continue
        after = close + 1
        nxt = after
        while nxt < len(masked) and masked[nxt] in " \t\r\n\0":
            nxt += 1
        if nxt < len(masked) and ("\n" not in masked[after:nxt] or not _KEYWORD.match(masked, nxt)):
            continue  # its ';' (maybe after a // comment or line break), or something cantools rejects anyway
        note = f"CM_ {KINDS['missing_semicolon']} (the next statement, or the file's end, follows), ';' added"
        subject = "CM_"
        i = bisect.bisect_left(messages, m.start())
        if re.fullmatch(r'CM_[ \t]*"', masked[m.start():m.end()]) and 0 < i < len(messages):
            subject = "CM_ between messages"
            note += ("; it stands between two messages, but CM_ \"...\" is the comment of the bus, as DBC "
                     "reads it (cantools joins them), not of the message after it")
        edit(after, after, ";", "missing_semicolon", subject, note)


def _message_ids(masked: str, matches, edit: Edit) -> None:  # noqa: ANN001 - normalise_dbc's `matches`
    """BO_ ids cantools rejects whose meaning is plain, and every reference to them: ids above 0x7FF without
    the extended flag get it; Toyota's ids above 29 bits become their 11-bit id (`_tagged_standard_id`,
    unless another message of the file has that id: then cantools' error stands)."""
    defs = [(int(m.group(1)), m.group(2)) for m in matches(_MESSAGE_DEF)]
    standard = {fid for fid, _ in defs if fid <= MAX_STANDARD_ID}
    new_ids: dict[int, tuple[int, str, str]] = {}  # id as written -> (id read, kind, warning)
    for fid, name in defs:
        if fid in new_ids or name == _INDEPENDENT:
            continue
        if MAX_STANDARD_ID < fid <= MAX_EXTENDED_ID:
            new = fid | EXT_FLAG
            new_ids[fid] = (new, "extended_id",
                            f"message {name}: {KINDS['extended_id']}: {fid} (0x{fid:X}) read as the extended "
                            f"id {new} (0x{fid:X} | 0x80000000), here and where it is referred to")
        elif (std := _tagged_standard_id(fid)) is not None and std not in standard:
            standard.add(std)
            new_ids[fid] = (std, "tagged_id",
                            f"message {name}: id above 29 bits: {fid} (0x{fid:X} = 0x40000000 | "
                            f"0x{(fid >> 16) & 0xFF:02X} << 16 | 0x{std:X}) read as the standard id {std} "
                            f"(0x{std:X}), here and where it is referred to (no CAN id has more than 29 "
                            "bits; opendbc's Toyota DBCs define these messages under the 11-bit id)")
    if not new_ids:
        return
    for m in matches(_ID_REFERENCE):
        fid = int(m.group(1))
        if fid in new_ids:
            new, kind, note = new_ids[fid]
            edit(m.start(1), m.end(1), str(new), kind, str(fid), note)


def _digit_names(masked: str, matches, edit: Edit) -> None:  # noqa: ANN001 - normalise_dbc's `matches`
    """Message and signal names that start with a digit: prefix '_' (more if taken) in every code token."""
    defined: dict[str, str] = {}
    digits_only: list[re.Match[str]] = []
    for m in matches(_MESSAGE_DEF):
        name = m.group(2)
        if name[:1].isdigit():
            if _NUMBER.fullmatch(name):
                digits_only.append(m)  # a name like 356: renamed in its BO_ line only
            else:
                defined.setdefault(name, "message")
    for m in matches(_SIGNAL_DEF):
        if m.group(1)[:1].isdigit() and not _NUMBER.fullmatch(m.group(1)):
            defined.setdefault(m.group(1), "signal")
    if not defined and not digits_only:
        return
    words = set(re.findall(r"\w+", masked))

    def fresh(name: str) -> str:
        new = "_" + name
        while new in words:
            new = "_" + new
        words.add(new)
        return new

    for m in digits_only:
        new = fresh(m.group(2))
        edit(m.start(2), m.end(2), new, "digit_name", m.group(2),
             f"message name {m.group(2)} starts with a digit, renamed {new}")
    if not defined:
        return
    new_names = {name: fresh(name) for name in defined}
    token = re.compile("|".join(re.escape(n) for n in sorted(defined, key=len, reverse=True)))
    for m in token.finditer(masked):
        end_ok = m.end() == len(masked) or (masked[m.end()] not in _WORD_CHARS and masked[m.end()] != ".")
        if _token_start(masked, m.start()) and end_ok:
            name = m.group()
            edit(m.start(), m.end(), new_names[name], "digit_name", name,
                 f"{defined[name]} name {name} starts with a digit, renamed {new_names[name]}")
