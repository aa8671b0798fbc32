"""evaluate.score and `n2c score`: RMSE/MAE of a challenge-2 steering prediction on small CSVs, checked
against a hand computation, public/private/all apart, and one clear error per kind of bad input."""

from __future__ import annotations

import json
import math

import pytest

from pipeline.cli import main
from pipeline.evaluate.score import ScoreError, score_steering

# errors pred - truth: +0.1, 0, -0.1, -0.3; public frames 1 and 3
TRUTH = "frame_id,steering_angle,public\n1,0.1,1\n2,-0.2,0\n3,0.0,1\n4,0.3,0\n"
PRED = "frame_id,steering_angle\n4,0.0\n3,-0.1\n2,-0.2\n1,0.2\n9,1.0\n"  # any order; frame 9 is extra


@pytest.fixture
def files(tmp_path):
    def write(truth: str = TRUTH, pred: str = PRED):
        t, p = tmp_path / "truth.csv", tmp_path / "pred.csv"
        t.write_text(truth)
        p.write_text(pred)
        return t, p

    return write


def test_scores_by_hand(files):
    t, p = files()
    r = score_steering(t, p)
    s = r["sets"]
    assert list(s) == ["public", "private", "all"] and r["extra_in_pred"] == 1
    assert (s["public"]["n"], s["private"]["n"], s["all"]["n"]) == (2, 2, 4)
    assert s["public"]["rmse"] == pytest.approx(0.1) and s["public"]["mae"] == pytest.approx(0.1)
    assert s["private"]["rmse"] == pytest.approx(math.sqrt(0.09 / 2))
    assert s["private"]["mae"] == pytest.approx(0.15)
    assert s["all"]["rmse"] == pytest.approx(math.sqrt(0.11 / 4)) and s["all"]["mae"] == pytest.approx(0.125)


def test_without_a_public_column_only_all(files):
    t, p = files(truth="frame_id,steering_angle\n1,0.1\n2,-0.2\n")
    s = score_steering(t, p)["sets"]
    assert list(s) == ["all"] and s["all"]["rmse"] == pytest.approx(math.sqrt(0.01 / 2))


def test_cli_formats(files, capsys):
    t, p = files()
    assert main(["score", "--truth", str(t), "--pred", str(p)]) == 0
    out, err = capsys.readouterr()
    assert err == f"note: {p}: 1 frame(s) not in {t}, not scored\n"
    assert [ln.split() for ln in out.splitlines()] == [
        ["frames", "n", "RMSE", "MAE"], ["public", "2", "0.1", "0.1"], ["private", "2", "0.2121", "0.15"],
        ["all", "4", "0.1658", "0.125"]]
    assert main(["score", "--truth", str(t), "--pred", str(p), "--format", "markdown"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[:2] == ["| frames | n | RMSE | MAE |", "|---|---:|---:|---:|"]
    assert out[4] == "| all | 4 | 0.1658 | 0.125 |"
    assert main(["score", "--truth", str(t), "--pred", str(p), "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["sets"]["all"]["mae"] == pytest.approx(0.125)


MISSING_3 = "{pred}: 3 of the 4 frame(s) of {truth} have no prediction (2, 3, 4)"


@pytest.mark.parametrize(("truth", "pred", "message"), [
    (TRUTH, "frame_id,steering_angle\n1,0.2\n", MISSING_3),
    (TRUTH, "frame_id,steering_angle\n" + "".join(f"{i},0\n" for i in range(5, 12)) + "1,0\n", MISSING_3),
    ("frame_id,steering_angle\n1,0.1\n2,0\n1,0.3\n", PRED,
     "{truth}:4: duplicate frame_id 1 (first on line 2)"),
    (TRUTH, "frame_id,steering_angle\n1,0.1\n2,abc\n", "{pred}:3: steering_angle 'abc' is not a number"),
    (TRUTH, "frame_id,steering_angle\n1,nan\n",
     "{pred}:2: steering_angle is nan (a finite number is needed)"),
    (TRUTH, "frame_id,angle\n1,0.1\n",
     "{pred}:1: no column 'steering_angle' in the header (columns: frame_id, angle; "
     "expected frame_id,steering_angle)"),
    ("frame_id,steering_angle,public\n1,0.1,yes\n", PRED, "{truth}:2: public 'yes' is not 0 or 1"),
    (TRUTH, "frame_id,steering_angle\n1\n", "{pred}:2: 1 field(s), expected 2 (frame_id, steering_angle)"),
    (TRUTH, "", "{pred}: empty file (expected a header frame_id,steering_angle)"),
    (TRUTH, "frame_id,steering_angle\n", "{pred}: no rows after the header"),
])
def test_bad_input_names_the_file_and_line(files, capsys, truth, pred, message):
    t, p = files(truth, pred)
    expected = message.format(truth=t, pred=p)
    with pytest.raises(ScoreError) as exc:
        score_steering(t, p)
    assert str(exc.value) == expected
    assert main(["score", "--truth", str(t), "--pred", str(p)]) == 2
    assert capsys.readouterr() == ("", f"n2c score: error: {expected}\n")


def test_many_missing_frames_name_a_few(files):
    truth = "frame_id,steering_angle\n" + "".join(f"{i},0\n" for i in range(100))
    t, p = files(truth, "frame_id,steering_angle\n0,0\n")
    with pytest.raises(ScoreError, match=r"99 of the 100 frame\(s\) of .* have no prediction "
                                         r"\(1, 2, 3, 4, 5, \.\.\.\)$"):
        score_steering(t, p)


def test_a_missing_file(tmp_path, capsys):
    assert main(["score", "--truth", str(tmp_path / "t.csv"), "--pred", str(tmp_path / "p.csv")]) == 2
    assert capsys.readouterr().err == f"n2c score: error: {tmp_path / 't.csv'}: no such file\n"
