"""RMSE and MAE of a steering prediction in the Udacity challenge 2 CSV layout (what `n2c score` prints).

Both files are `frame_id,steering_angle` with a header (extra columns are ignored). The truth file may
carry a `public` column of 0/1, as the released evaluation file does (the leaderboard's public and
private frames): then the scores come for the public rows, the private rows and all rows apart. Every
truth frame needs a prediction; frames the prediction has beyond the truth are counted, not scored.
Bad input is a ScoreError naming the file and the line: a missing column, a duplicate frame_id, an
unparsable, NaN or infinite value, truth frames missing from the prediction (the count and a few ids).
Only the standard library is used (a few thousand rows).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

__all__ = ["ScoreError", "read_steering_csv", "score_steering"]

ID, ANGLE, PUBLIC = "frame_id", "steering_angle", "public"
_SHOWN = 5  # missing frame ids named in the error


class ScoreError(ValueError):
    """Bad input to the score: the message names the file (and the line)."""


def _float(text: str, path: Path, line: int, column: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ScoreError(f"{path}:{line}: {column} {text.strip()!r} is not a number") from None
    if math.isnan(v) or math.isinf(v):
        raise ScoreError(f"{path}:{line}: {column} is {text.strip()} (a finite number is needed)")
    return v


def read_steering_csv(path: str | Path, *, public: bool = False
                      ) -> tuple[dict[str, float], dict[str, bool] | None]:
    """({frame_id: steering_angle}, {frame_id: public} or None) of a challenge-2 CSV, in file order.

    `public`: read the `public` column where the file has one (the truth file). frame_ids are compared
    as their text, stripped of spaces.
    """
    path = Path(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise ScoreError(f"{path}: no such file") from None
    except OSError as exc:
        raise ScoreError(f"{path}: cannot read: {exc.strerror or exc}") from None
    angles: dict[str, float] = {}
    first_line: dict[str, int] = {}
    flags: dict[str, bool] | None = None
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader, None)
            while header is not None and not any(c.strip() for c in header):
                header = next(reader, None)
            if header is None:
                raise ScoreError(f"{path}: empty file (expected a header {ID},{ANGLE})")
            names = [c.strip() for c in header]
            missing = [c for c in (ID, ANGLE) if c not in names]
            if missing:
                raise ScoreError(f"{path}:{reader.line_num}: no column {missing[0]!r} in the header "
                                 f"(columns: {', '.join(names)}; expected {ID},{ANGLE})")
            i_id, i_angle = names.index(ID), names.index(ANGLE)
            i_pub = names.index(PUBLIC) if public and PUBLIC in names else None
            if i_pub is not None:
                flags = {}
            width = max(i_id, i_angle, i_pub or 0) + 1
            for row in reader:
                line = reader.line_num
                if not any(c.strip() for c in row):
                    continue
                if len(row) < width:
                    raise ScoreError(f"{path}:{line}: {len(row)} field(s), expected {len(names)} "
                                     f"({', '.join(names)})")
                fid = row[i_id].strip()
                if not fid:
                    raise ScoreError(f"{path}:{line}: empty {ID}")
                if fid in angles:
                    raise ScoreError(f"{path}:{line}: duplicate {ID} {fid} (first on line {first_line[fid]})")
                angles[fid] = _float(row[i_angle], path, line, ANGLE)
                first_line[fid] = line
                if flags is not None and i_pub is not None:
                    flag = row[i_pub].strip()
                    if flag.lower() not in ("0", "1", "0.0", "1.0", "true", "false"):
                        raise ScoreError(f"{path}:{line}: {PUBLIC} {flag!r} is not 0 or 1")
                    flags[fid] = flag.lower() in ("1", "1.0", "true")
        except csv.Error as exc:
            raise ScoreError(f"{path}:{reader.line_num}: not valid CSV: {exc}") from None
        except UnicodeDecodeError:
            raise ScoreError(f"{path}: not a UTF-8 text file") from None
    if not angles:
        raise ScoreError(f"{path}: no rows after the header")
    return angles, flags


def _scores(errors: list[float]) -> dict[str, float | int | None]:
    n = len(errors)
    if not n:
        return {"n": 0, "rmse": None, "mae": None}
    return {"n": n, "rmse": math.sqrt(math.fsum(e * e for e in errors) / n),
            "mae": math.fsum(abs(e) for e in errors) / n}


def score_steering(truth_path: str | Path, pred_path: str | Path) -> dict:
    """RMSE and MAE of the prediction against the truth, per set of frames.

    Returns {"truth": path, "pred": path, "sets": {name: {"n", "rmse", "mae"}}, "extra_in_pred": count}
    where the sets are "public", "private" and "all" if the truth has a `public` column, else "all" only
    (a set without frames has rmse and mae None). Raises ScoreError on bad input.
    """
    truth, flags = read_steering_csv(truth_path, public=True)
    pred, _ = read_steering_csv(pred_path)
    missing = [f for f in truth if f not in pred]
    if missing:
        shown = ", ".join(missing[:_SHOWN]) + (", ..." if len(missing) > _SHOWN else "")
        raise ScoreError(f"{pred_path}: {len(missing)} of the {len(truth)} frame(s) of {truth_path} have no "
                         f"prediction ({shown})")
    errors = {f: pred[f] - t for f, t in truth.items()}
    sets: dict[str, dict] = {}
    if flags is not None:
        sets["public"] = _scores([e for f, e in errors.items() if flags[f]])
        sets["private"] = _scores([e for f, e in errors.items() if not flags[f]])
    sets["all"] = _scores(list(errors.values()))
    return {"truth": str(truth_path), "pred": str(pred_path), "sets": sets,
            "extra_in_pred": sum(f not in truth for f in pred)}
