"""`n2c query`: SQL over a tiny hive tree (two datasets, several drives) against numpy truth and polars."""

from __future__ import annotations

import argparse
from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pytest

from pipeline.query import QueryError, format_result, list_tables, query_main, run_query

DRIVES = {("sim", "000"): 40, ("sim", "001"): 25, ("real", "007"): 30}


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """data/{timeline,decoded,windows} with known values; real/007 lacks the optional yaw_rate channel."""
    root = tmp_path_factory.mktemp("q") / "data"
    rng = np.random.default_rng(7)
    for (ds, drive), n in DRIVES.items():
        cols = {
            "t_ns": np.arange(n, dtype=np.int64) * 50_000_000 + 1_700_000_000_000_000_000,
            "t_s": np.arange(n) * 0.05,
            "segment": np.zeros(n, dtype=np.int32),
            "speed_mps": rng.uniform(0, 30, n),
            "steer_rad": rng.normal(0, 0.2, n),
        }
        if ds == "sim":
            cols["yaw_rate"] = rng.normal(0, 0.1, n)
        d = root / "timeline" / ds / f"drive={drive}"
        d.mkdir(parents=True)
        pl.DataFrame(cols).write_parquet(d / "part.parquet")
        dec = root / "decoded" / ds / f"drive={drive}"
        dec.mkdir(parents=True)
        pl.DataFrame(
            {
                "t_ns": cols["t_ns"],
                "bus": ["can0"] * n,
                "SAS_Angle": rng.normal(0, 90, n),
                "MsgCount": np.arange(n) % 16,
            }
        ).write_parquet(dec / "SAS11.parquet")
        pl.DataFrame(
            {
                "t_ns": cols["t_ns"][: n // 2],
                "bus": ["can0"] * (n // 2),
                "WHEEL_SPEED_FL": rng.uniform(0, 100, n // 2),
            }
        ).write_parquet(dec / "WHEEL_SPEEDS.parquet")
    for ds in ("sim", "real"):
        w = root / "windows" / ds
        w.mkdir(parents=True)
        for split, m in (("train", 6), ("test", 3)):
            pl.DataFrame(
                {
                    "drive": ["000"] * m,
                    "x": pl.Series([[float(i)] * 4 for i in range(m)], dtype=pl.Array(pl.Float64, 4)),
                    "y": np.arange(m, dtype=np.float64),
                }
            ).write_parquet(w / f"{split}.parquet")
    return root


def _truth(root: Path) -> dict[tuple[str, str], float]:
    return {
        (ds, d): float(
            np.mean(
                pl.read_parquet(root / "timeline" / ds / f"drive={d}" / "part.parquet")[
                    "speed_mps"
                ].to_numpy()
            )
        )
        for ds, d in DRIVES
    }


def test_group_by_drive_matches_numpy(root):
    df = run_query(
        "SELECT dataset, drive, avg(speed_mps) AS v, count(*) AS n FROM timeline "
        "GROUP BY dataset, drive ORDER BY dataset, drive",
        root=root,
    )
    truth = _truth(root)
    assert [(r["dataset"], r["drive"]) for r in df.iter_rows(named=True)] == sorted(truth)
    for r in df.iter_rows(named=True):
        assert r["v"] == pytest.approx(truth[(r["dataset"], r["drive"])], rel=1e-12)
        assert r["n"] == DRIVES[(r["dataset"], r["drive"])]
    assert df.schema["drive"] == pl.String  # "000"/"007" stay strings, never 0/7


def test_views_combine_by_name_and_put_dataset_drive_first(root):
    cols = list_tables(root, "timeline")["timeline"]
    assert cols[:2] == ["dataset", "drive"] and "filename" not in cols and "yaw_rate" in cols
    df = run_query(
        "SELECT dataset, count(yaw_rate) AS k, count(*) AS n FROM timeline GROUP BY 1 ORDER BY 1", root=root
    )
    assert df.rows() == [("real", 0, 30), ("sim", 65, 65)]


def test_same_files_open_in_polars_and_duckdb(root):
    pattern = str(root / "timeline" / "*" / "drive=*" / "part.parquet")
    lazy = pl.scan_parquet(
        pattern,
        hive_partitioning=True,
        hive_schema={"drive": pl.String},
        missing_columns="insert",
        extra_columns="ignore",
    )
    pol = lazy.group_by("drive").agg(pl.col("speed_mps").mean()).collect()
    duck = duckdb.sql(
        f"SELECT drive, avg(speed_mps) AS speed_mps FROM read_parquet('{pattern}', "
        "hive_partitioning=true, hive_types_autocast=false) GROUP BY drive"
    ).pl()
    truth = {d: v for (_, d), v in _truth(root).items()}
    for table in (pol, duck):
        got = dict(table.select("drive", "speed_mps").iter_rows())
        assert got.keys() == truth.keys()
        for d, v in truth.items():
            assert got[d] == pytest.approx(v, rel=1e-12)


def test_decoded_views_per_message(root):
    tables = list_tables(root, "decoded")
    assert sorted(tables) == ["SAS11", "WHEEL_SPEEDS"]
    assert tables["SAS11"][:2] == ["dataset", "drive"]
    df = run_query(
        "SELECT s.dataset, s.drive, count(*) AS n FROM SAS11 s JOIN WHEEL_SPEEDS w "
        "USING (dataset, drive, t_ns) GROUP BY ALL ORDER BY ALL",
        root=root,
        dataset="decoded",
    )
    assert df.rows() == sorted((ds, d, n // 2) for (ds, d), n in DRIVES.items())


def test_windows_views(root):
    df = run_query(
        "SELECT dataset, count(*) AS n, sum(y) AS s FROM train GROUP BY 1 ORDER BY 1",
        root=root,
        dataset="windows",
    )
    assert df.rows() == [("real", 6, 15.0), ("sim", 6, 15.0)]
    x = run_query("SELECT x FROM test WHERE dataset = 'sim' ORDER BY y", root=root, dataset="windows")["x"]
    assert x.to_list()[2] == [2.0] * 4


def test_no_data_is_a_friendly_error(tmp_path):
    with pytest.raises(QueryError, match=r"no Parquet under .*timeline.*run `dvc repro` first"):
        run_query("SELECT 1", root=tmp_path / "data")


def test_sql_error_is_one_line_with_tables_and_columns(root):
    with pytest.raises(QueryError) as info:
        run_query("SELECT no_such_column FROM timeline", root=root)
    msg = str(info.value)
    assert "\n" not in msg and "no_such_column" in msg
    assert "timeline(dataset, drive, t_ns" in msg and "speed_mps" in msg
    with pytest.raises(QueryError, match="SAS11"):
        run_query("SELECT * FROM nope", root=root, dataset="decoded")


def test_format_result(root, tmp_path):
    df = run_query("SELECT drive, speed_mps FROM timeline ORDER BY dataset, drive, t_ns", root=root)
    csv = format_result(df, "csv")
    assert csv.splitlines()[0] == "drive,speed_mps" and len(csv.splitlines()) == df.height + 1
    text = format_result(df, "table", max_rows=5)
    assert "95 rows, 5 shown" in text
    out = tmp_path / "r.parquet"
    assert format_result(df, "parquet", out) == ""
    assert pl.read_parquet(out).equals(df)
    with pytest.raises(QueryError, match="needs --out"):
        format_result(df, "parquet")
    win = run_query("SELECT x FROM train", root=root, dataset="windows")
    with pytest.raises(QueryError, match="list/struct"):
        format_result(win, "csv")


def test_query_main(root, tmp_path, capsys):
    ns = argparse.Namespace(
        sql="SELECT count(*) AS n FROM timeline",
        dataset="timeline",
        format="csv",
        out=None,
        root=root,
        schema=False,
    )
    assert query_main(ns) == 0
    assert capsys.readouterr().out == f"n\n{sum(DRIVES.values())}\n"
    assert query_main(argparse.Namespace(sql=None, dataset="decoded", root=root, schema=True)) == 0
    assert capsys.readouterr().out.startswith("SAS11: dataset, drive, t_ns, bus, SAS_Angle, MsgCount\n")
    assert query_main(argparse.Namespace(sql="SELEC 1", root=root)) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: SQL error:") and err.count("\n") == 1
    assert query_main(argparse.Namespace(sql="SELECT 1", root=tmp_path / "none")) == 2
    assert "dvc repro" in capsys.readouterr().err
