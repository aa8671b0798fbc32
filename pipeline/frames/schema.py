"""The one frames table every reader yields, and the parse report that accounts for skipped input.

Contract (see README / docs/DESIGN.md):
  t_ns      int64   UTC epoch nanoseconds (or, for timestamp-less inputs, row index x declared period)
  bus       string  interface name or channel ("can0", "1", ...)
  id        uint32  arbitration id without the extended-flag bit
  extended  bool    29-bit id
  fd        bool    CAN FD frame
  dlc       uint8   number of data bytes (CAN FD: 0..64, the byte length, not the DLC code)
  data      binary  payload, 0..64 bytes
Remote and error frames are not data: readers drop them from the table and count them in the report.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.core.startup import lazy_import

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars


_FRAMES_COLUMNS = (("t_ns", "Int64"), ("bus", "String"), ("id", "UInt32"), ("extended", "Boolean"),
                   ("fd", "Boolean"), ("dlc", "UInt8"), ("data", "Binary"))
FRAMES_COLUMNS: tuple[str, ...] = tuple(c for c, _ in _FRAMES_COLUMNS)


def frames_schema() -> dict[str, pl.DataType]:
    """The frames table's polars schema (column -> dtype), in column order."""
    return {c: getattr(pl, t) for c, t in _FRAMES_COLUMNS}


def __getattr__(name: str):  # noqa: ANN202 - PEP 562: FRAMES_SCHEMA (polars dtypes) is built on first use
    if name == "FRAMES_SCHEMA":
        globals()["FRAMES_SCHEMA"] = schema = frames_schema()
        return schema
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


MAX_BAD_SHOWN = 5


def empty_frames() -> pl.DataFrame:
    """An empty frames table with the canonical schema."""
    return pl.DataFrame(schema=frames_schema())


def conform(df: pl.DataFrame) -> pl.DataFrame:
    """Cast and order a reader's output to the canonical frames schema (raises if a column is missing)."""
    missing = [c for c in FRAMES_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"frames table lacks columns {missing}")
    return df.select([pl.col(c).cast(t) for c, t in frames_schema().items()])


@dataclass
class ParseReport:
    """What a reader did with its input: lines/records read, frames kept, and everything skipped.

    `bad_lines` holds the 1-based line (or record) numbers of skipped input, `bad_examples` the first
    few offending lines verbatim, so the data-quality report can show them.
    """

    source: str
    records: int = 0
    frames: int = 0
    remote: int = 0
    error_frames: int = 0
    bad_lines: list[int] = field(default_factory=list)
    bad_examples: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def bad(self) -> int:
        return len(self.bad_lines)

    def add_bad(self, line_numbers: list[int], examples: list[str]) -> None:
        self.bad_lines.extend(line_numbers)
        room = MAX_BAD_SHOWN - len(self.bad_examples)
        if room > 0:
            self.bad_examples.extend(examples[:room])

    def merge(self, other: ParseReport) -> ParseReport:
        out = ParseReport(
            source=f"{self.source}+{other.source}",
            records=self.records + other.records,
            frames=self.frames + other.frames,
            remote=self.remote + other.remote,
            error_frames=self.error_frames + other.error_frames,
            notes=self.notes + other.notes,
        )
        out.bad_lines = self.bad_lines + other.bad_lines
        out.bad_examples = (self.bad_examples + other.bad_examples)[:MAX_BAD_SHOWN]
        return out

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "records": self.records,
            "frames": self.frames,
            "remote": self.remote,
            "error_frames": self.error_frames,
            "bad": self.bad,
            "bad_lines_first": self.bad_lines[:100],
            "bad_examples": self.bad_examples,
            "notes": self.notes,
        }


class FrameReadError(ValueError):
    """An input that cannot be read at all (nothing parses, unknown format): names the file and why."""
