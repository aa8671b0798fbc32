"""Reading a udacity-driving-reader `bagdump` CSV export: its CSV files (a bad row skipped and counted, or an
error naming file and line) and one camera's JPEGs as frame shards (`udacity_frames`: a missing or
undecodable JPEG is a dropped frame, counted). No timeline here: the `udacity_camera_frames@` stage and the
bag reader use this module alone; the timeline importer is `pipeline.udacity.bagdump`."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.udacity.format import COLUMN_ALIASES, UDACITY_COLUMNS
from pipeline.video.frame_store import ShardIndex, write_frame_shards

cv2 = lazy_import("cv2")  # on first use: a stage process imports this module before its work
pl = lazy_import("polars")

ColumnKind = Literal["int", "float", "str"]


NAVSAT_STATUS_NO_FIX = -1  # sensor_msgs/NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS


NS_PER_S = 1_000_000_000


class UdacityFormatError(ValueError):
    """A Udacity export folder or CSV that cannot be read; the message names the file (and line)."""


@dataclass
class FileReport:
    """What reading one CSV of the export found."""

    path: str
    rows: int = 0  # data rows in the file (lines after the header, empty lines included)
    rows_used: int = 0
    bad_rows: int = 0  # rows skipped because they did not parse
    bad_lines: list[int] = field(default_factory=list)  # 1-based line numbers (header = line 1), first 100
    columns: list[str] = field(default_factory=list)  # the header as found


MAX_BAD_LINES_SHOWN = 100


_POLARS_KIND = {"int": "Int64", "float": "Float64"}  # polars dtype names


def read_udacity_csv(
    path: str | Path,
    columns: Mapping[str, ColumnKind],
    *,
    optional: Sequence[str] = (),
    bad_rows: Literal["skip", "error"] = "skip",
    text: str | None = None,
) -> tuple[pl.DataFrame, FileReport]:
    """Read the named columns of one export CSV (typed int64 / float64 / str), vectorised.

    The header decides where each column is (extra columns are ignored; the file's aliases, e.g. gps
    `latitude`, are accepted; `optional` columns may be absent). Rows with the wrong number of fields or
    a value that does not parse are skipped and counted with their line numbers, or raise with
    `bad_rows="error"`. The result has a `_row` column: the data-row position (0-based) in the file.
    `text`: the file's content, already in memory (the export a drive folder of ROS bags would give,
    pipeline.udacity.rosbag_read); `path` then only names it.
    """
    path = Path(path)
    if bad_rows not in ("skip", "error"):
        raise ValueError(f"bad_rows must be 'skip' or 'error', got {bad_rows!r}")
    if text is None:
        try:
            text = path.read_bytes().decode("utf-8", errors="replace")
        except FileNotFoundError:
            raise UdacityFormatError(f"{path}: file does not exist") from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the final newline
    if not lines or not lines[0].strip():
        raise UdacityFormatError(f"{path}: empty file, expected a header line "
                                 f"{','.join(UDACITY_COLUMNS.get(path.name, tuple(columns)))}")
    header = [h.strip() for h in lines[0].rstrip("\r").split(",")]
    aliases = COLUMN_ALIASES.get(path.name, {})
    names = [aliases.get(h, h) for h in header]
    columns = {c: k for c, k in columns.items() if c in names or c not in optional}
    missing = [c for c in columns if c not in names]
    if missing:
        raise UdacityFormatError(f"{path}: header {lines[0].rstrip()!r} lacks column(s) {missing}; "
                                 "a udacity-driving-reader export has "
                                 f"{','.join(UDACITY_COLUMNS.get(path.name, ()))}")
    report = FileReport(path=str(path), rows=len(lines) - 1, columns=header)
    body = pl.Series("line", lines[1:], dtype=pl.String).str.strip_suffix("\r")
    parts = body.str.split(",")
    bad = (parts.list.len() != len(header)).to_numpy()
    out: dict[str, pl.Series] = {"_row": pl.Series("_row", np.arange(len(body), dtype=np.int64))}
    for col, kind in columns.items():
        raw = parts.list.get(names.index(col), null_on_oob=True).str.strip_chars()
        if kind == "str":
            vals = raw
        else:
            vals = raw.cast(getattr(pl, _POLARS_KIND[kind]), strict=False)
            bad |= vals.is_null().to_numpy()
        out[col] = vals
    bad_idx = np.flatnonzero(bad)
    if bad_idx.size and bad_rows == "error":
        i = int(bad_idx[0])
        raise UdacityFormatError(
            f"{path}:{i + 2}: cannot parse {lines[i + 1]!r}: expected {len(header)} comma-separated fields "
            f"({','.join(header)}) with an integer ns timestamp and numeric values "
            f"({bad_idx.size} bad row(s) in the file)")
    keep = ~bad
    df = pl.DataFrame(out).filter(pl.Series(keep)) if bad_idx.size else pl.DataFrame(out)
    report.bad_rows = int(bad_idx.size)
    report.bad_lines = (bad_idx[:MAX_BAD_LINES_SHOWN] + 2).tolist()
    report.rows_used = df.height
    return df, report


def camera_rows(
    camera_csv: str | Path, camera: str = "center_camera", *, bad_rows: Literal["skip", "error"] = "skip",
    text: str | None = None,
) -> tuple[pl.DataFrame, FileReport]:
    """The rows of one camera in camera.csv, in file order: index (the 0-based data-row position in the
    whole file, i.e. the frame number; skipped bad rows keep the others' positions), t_ns, width, height,
    frame_id, filename. `text`: the file's content if already in memory (read_udacity_csv)."""
    df, rep = read_udacity_csv(camera_csv, {"timestamp": "int", "width": "int", "height": "int",
                                            "frame_id": "str", "filename": "str"}, bad_rows=bad_rows,
                               text=text)
    frames = df.rename({"_row": "index", "timestamp": "t_ns"})
    return frames.filter(pl.col("frame_id") == camera).select(
        "index", "t_ns", "width", "height", "frame_id", "filename"), rep


MAX_DROPPED_SHOWN = 100


_JPEG_SOI, _JPEG_SOS, _JPEG_EOI = b"\xff\xd8", b"\xff\xda", b"\xff\xd9"


def load_jpeg(path: str | Path) -> tuple[np.ndarray | None, str]:
    """One export JPEG -> (BGR uint8 image, '') or (None, reason): 'missing', 'unreadable: ...',
    'not a JPEG', 'truncated' (no end-of-image marker after the last scan: some libjpeg/OpenCV builds
    return a grey-filled partial image for it without failing) or 'undecodable'."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return None, "missing"
    except OSError as e:
        return None, f"unreadable: {e.strerror or e}"
    return decode_jpeg_bytes(data)


def decode_jpeg_bytes(data: bytes) -> tuple[np.ndarray | None, str]:
    """JPEG bytes (a file, or a CompressedImage's data) -> (BGR uint8 image, '') or (None, reason) as
    `load_jpeg`."""
    if not data.startswith(_JPEG_SOI):
        return None, "not a JPEG"
    # 0xFF inside entropy-coded data is stuffed (FF 00), so FF DA / FF D9 there are always markers
    sos = data.rfind(_JPEG_SOS)
    if sos < 0 or data.find(_JPEG_EOI, sos) < 0:
        return None, "truncated"
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None, "undecodable"
    return img, ""


def _index_ranges(frames: np.ndarray, lost: np.ndarray) -> list[list[int]]:
    """Runs of consecutive lost positions (in the camera's own frame order) as inclusive [first, last]
    frame numbers."""
    pos = np.flatnonzero(lost)
    if not pos.size:
        return []
    brk = np.flatnonzero(np.diff(pos) != 1)
    starts, ends = np.concatenate([[0], brk + 1]), np.concatenate([brk, [pos.size - 1]])
    return [[int(frames[pos[a]]), int(frames[pos[b]])] for a, b in zip(starts, ends, strict=True)]


def udacity_frames(
    drive_dir: str | Path,
    out_dir: str | Path,
    *,
    size: tuple[int, int] | None = None,
    shard_frames: int = 2048,
    camera: str = "center_camera",
    bad_rows: Literal["skip", "error"] = "skip",
    workers: int = 1,
) -> tuple[ShardIndex, dict[str, Any]]:
    """The JPEGs of one camera of an export folder -> frame shards (pipeline.video.codec) + a video report.

    Frame number = the 0-based data row of camera.csv (the timeline's `frame`), t_ns = its timestamp.
    Images are resized to `size` = (W, H) (None: as stored). A missing, unreadable, truncated or
    undecodable JPEG is a dropped frame: counted, listed (first MAX_DROPPED_SHOWN with the reason) and
    its frame number left out of the shards, never an exception. The report has the keys of
    `VideoReport.to_dict` (what `pipeline.quality.video_quality` reads; `dropped_ranges` are runs of
    consecutive frames of this camera, as inclusive frame numbers) and is stored in the index metadata
    under "video". `workers` > 1 decodes in that many threads (cv2 releases the GIL), in order.
    (A folder of ROS bags: pipeline.udacity.rosbag_read.bag_udacity_frames, same frame numbers and keys.)
    """
    root = Path(drive_dir)
    cam_csv = root / "camera.csv"
    if not cam_csv.is_file():
        raise UdacityFormatError(f"{root}: missing camera.csv, needed for the {camera} frames")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    rows, csv_rep = camera_rows(cam_csv, camera, bad_rows=bad_rows)
    if rows.height == 0 and csv_rep.rows_used:
        ids = read_udacity_csv(cam_csv, {"frame_id": "str"})[0]["frame_id"].unique().sort()
        raise UdacityFormatError(f"{cam_csv}: no rows of camera {camera!r}; frame_id values present: "
                                 f"{ids.to_list()[:10]}")
    frames = rows["index"].to_numpy()
    t_ns = rows["t_ns"].to_numpy()
    files = rows["filename"].to_list()
    n = len(files)
    lost = np.zeros(n, dtype=bool)
    reasons: list[dict[str, Any]] = []
    size_mismatch = 0
    csv_w, csv_h = rows["width"].to_numpy(), rows["height"].to_numpy()

    def decoded() -> Iterator[tuple[int, np.ndarray]]:
        nonlocal size_mismatch
        chunk = 64 * workers  # bounded look-ahead: at most one chunk of decoded images in memory
        with ThreadPoolExecutor(max_workers=workers) if workers > 1 else nullcontext() as ex:
            for c0 in range(0, n, chunk):
                paths = [root / f for f in files[c0:c0 + chunk]]
                results = list(ex.map(load_jpeg, paths)) if ex is not None else [load_jpeg(p) for p in paths]
                for k, (img, why) in enumerate(results, start=c0):
                    if img is None:
                        lost[k] = True
                        if len(reasons) < MAX_DROPPED_SHOWN:
                            reasons.append({"frame": int(frames[k]), "file": files[k], "reason": why})
                        continue
                    if img.shape[1] != csv_w[k] or img.shape[0] != csv_h[k]:
                        size_mismatch += 1
                    yield int(frames[k]), img

    report: dict[str, Any] = {"path": str(cam_csv), "opened": True, "camera": camera}

    def finish() -> dict[str, Any]:
        dropped = int(lost.sum())
        span_s = (int(t_ns[-1]) - int(t_ns[0])) / NS_PER_S if n > 1 else 0.0
        notes = []
        if dropped:
            kinds = sorted({r["reason"].split(":")[0] for r in reasons})
            notes.append(f"{dropped} of {n} {camera} JPEG(s) dropped ({', '.join(kinds)})")
        if csv_rep.bad_rows:
            notes.append(f"camera.csv: skipped {csv_rep.bad_rows} unparsable row(s) at line(s) "
                         f"{csv_rep.bad_lines[:10]}{' ...' if csv_rep.bad_rows > 10 else ''}")
        if size_mismatch:
            notes.append(f"{size_mismatch} image(s) differ from camera.csv's width x height")
        report.update({
            "frames_decoded": n - dropped,
            "frames_expected": n,
            "container_frames": None,
            "fps": (n - 1) / span_s if span_s > 0 else None,
            "width": int(csv_w[0]) if n else None,
            "height": int(csv_h[0]) if n else None,
            "dropped": dropped,
            "dropped_ranges": _index_ranges(frames, lost),
            "dropped_frames": list(reasons),
            "out_of_order": int(np.count_nonzero(np.diff(t_ns) <= 0)) if n > 1 else 0,
            "beyond_expected": 0,
            "size_mismatch": size_mismatch,
            "camera_csv_bad_rows": csv_rep.bad_rows,
            "notes": notes,
        })
        return {"video": report, "source_drive": str(root), "camera": camera}

    times = pl.DataFrame({"frame": frames.astype(np.int64), "t_ns": t_ns.astype(np.int64)})
    index = write_frame_shards(decoded(), out_dir, size=size, shard_frames=shard_frames, frame_times=times,
                               extra_meta=finish)
    return index, report
