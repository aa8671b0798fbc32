"""`n2c query`: SQL over a tiny hive tree (two datasets, several drives) against numpy truth and polars."""

from __future__ import annotations

from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pytest

from pipeline.cli import main
from pipeline.project.query import QueryError, format_result, list_tables, run_query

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


def test_query_command(root, tmp_path, capsys):
    """`n2c query` through pipeline.cli.main: the result on stdout, a query that cannot run as one line
    `n2c query: error: ...` and exit 2."""
    assert main(["query", "SELECT count(*) AS n FROM timeline", "--format", "csv", "--root", str(root)]) == 0
    assert capsys.readouterr().out == f"n\n{sum(DRIVES.values())}\n"
    assert main(["query", "--dataset", "decoded", "--root", str(root), "--schema"]) == 0
    assert capsys.readouterr().out.startswith("SAS11: dataset, drive, t_ns, bus, SAS_Angle, MsgCount\n")
    assert main(["query", "SELEC 1", "--root", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("n2c query: error: SQL error:") and err.count("\n") == 1
    assert main(["query", "SELECT 1", "--root", str(tmp_path / "none")]) == 2
    assert "dvc repro" in capsys.readouterr().err
    assert main(["query", "--root", str(root)]) == 2
    assert capsys.readouterr().err == (
        'n2c query: error: no SQL given: n2c query "SELECT ..." (or --schema to list the tables)\n'
    )


# ------------------------------------------------------------------ datasets whose drive ids collide

# rows written per (dataset, drive): both cars have train_01 and train_02, with different row counts
TIMELINE_ROWS = {
    ("kia", "train_01"): 12,
    ("kia", "train_02"): 7,
    ("udacity", "train_01"): 20,
    ("udacity", "train_02"): 3,
}
ESP12_ROWS = {("kia", "train_01"): 5, ("kia", "train_02"): 4}  # udacity has no ESP12
SAS11_ROWS = {
    ("kia", "train_01"): 9,
    ("kia", "train_02"): 2,
    ("udacity", "train_01"): 11,
    ("udacity", "train_02"): 6,
}
WINDOW_ROWS = {
    "train": {("kia", "train_01"): 4, ("udacity", "train_01"): 6, ("udacity", "train_02"): 1},
    "test": {("kia", "train_02"): 2, ("udacity", "train_02"): 5},
}
T_WIN, N_IN, N_OUT = 3, 2, 1


@pytest.fixture(scope="module")
def collide(tmp_path_factory) -> Path:
    """Two datasets (kia, udacity) in the real layouts, their drive ids colliding; udacity's windows
    files carry their own `dataset` column (as a combined windows build may), kia's do not."""
    root = tmp_path_factory.mktemp("collide") / "data"
    rng = np.random.default_rng(11)
    for (ds, drive), n in TIMELINE_ROWS.items():
        d = root / "timeline" / ds / f"drive={drive}"
        d.mkdir(parents=True)
        pl.DataFrame(
            {
                "t_ns": np.arange(n, dtype=np.int64) * 20_000_000,
                "t_s": np.arange(n) * 0.02,
                "segment": np.zeros(n, dtype=np.int32),
                "speed_mps": rng.uniform(0, 30, n),
                "steer_rad": rng.normal(0, 0.2, n),
            }
        ).write_parquet(d / "part.parquet")
    for message, rows, signal in (("ESP12", ESP12_ROWS, "CYL_PRES"), ("SAS11", SAS11_ROWS, "SAS_Angle")):
        for (ds, drive), n in rows.items():
            d = root / "decoded" / ds / f"drive={drive}"
            d.mkdir(parents=True, exist_ok=True)
            pl.DataFrame(
                {"t_ns": np.arange(n, dtype=np.int64), "bus": ["can0"] * n, signal: rng.normal(0, 1, n)}
            ).write_parquet(d / f"{message}.parquet")
    for split, rows in WINDOW_ROWS.items():
        for ds in ("kia", "udacity"):
            drives = [d for (s, d), n in rows.items() if s == ds for _ in range(n)]
            m = len(drives)
            table = pl.DataFrame(
                {
                    "drive": drives,
                    "segment": np.zeros(m, dtype=np.int32),
                    "t0_ns": np.arange(m, dtype=np.int64),
                    "X": pl.Series(
                        rng.normal(size=(m, T_WIN, N_IN)), dtype=pl.Array(pl.Float64, (T_WIN, N_IN))
                    ),
                    "Y": pl.Series(
                        rng.normal(size=(m, T_WIN, N_OUT)), dtype=pl.Array(pl.Float64, (T_WIN, N_OUT))
                    ),
                }
            )
            if ds == "udacity":
                table = table.select(pl.lit(ds).alias("dataset"), pl.all())
            w = root / "windows" / ds
            w.mkdir(parents=True, exist_ok=True)
            table.write_parquet(w / f"{split}.parquet")
    return root


def _counts(root: Path, view: str, layout: str) -> dict[tuple[str, str], int]:
    df = run_query(
        f"SELECT dataset, drive, count(*) AS n FROM {view} GROUP BY dataset, drive ORDER BY ALL",
        root=root,
        dataset=layout,
    )
    return {(ds, d): n for ds, d, n in df.rows()}


@pytest.mark.parametrize(
    ("layout", "view", "written"),
    [
        ("timeline", "timeline", TIMELINE_ROWS),
        ("decoded", "SAS11", SAS11_ROWS),
        ("decoded", "ESP12", ESP12_ROWS),
        ("windows", "train", WINDOW_ROWS["train"]),
        ("windows", "test", WINDOW_ROWS["test"]),
    ],
)
def test_colliding_drive_ids_stay_apart_per_dataset(collide, layout, view, written):
    assert _counts(collide, view, layout) == written
    # the fixture really collides: by drive alone, the cars would be counted together
    by_drive = run_query(
        f"SELECT drive, count(*) AS n FROM {view} GROUP BY drive", root=collide, dataset=layout
    )
    summed: dict[str, int] = {}
    for (_, d), n in written.items():
        summed[d] = summed.get(d, 0) + n
    assert dict(by_drive.rows()) == summed
    if layout != "decoded" or view == "SAS11":
        assert len(summed) < len(written)


def test_timeline_values_follow_their_dataset(collide):
    df = run_query(
        "SELECT dataset, drive, sum(speed_mps) AS s FROM timeline GROUP BY ALL ORDER BY ALL", root=collide
    )
    for ds, d, s in df.rows():
        truth = pl.read_parquet(collide / "timeline" / ds / f"drive={d}" / "part.parquet")["speed_mps"].sum()
        assert s == pytest.approx(truth, rel=1e-12)


def test_message_view_exists_when_any_dataset_has_it(collide):
    tables = list_tables(collide, "decoded")
    assert sorted(tables) == ["ESP12", "SAS11"]
    assert tables["ESP12"] == ["dataset", "drive", "t_ns", "bus", "CYL_PRES"]
    df = run_query(
        "SELECT count(*) AS n FROM ESP12 WHERE dataset = 'udacity'", root=collide, dataset="decoded"
    )
    assert df["n"].to_list() == [0]


@pytest.mark.parametrize(
    ("layout", "first"),
    [
        ("timeline", "dataset, drive, t_ns"),
        ("decoded", "dataset, drive, t_ns"),
        ("windows", "dataset, drive, segment"),
    ],
)
def test_schema_lists_dataset_first_once(collide, capsys, layout, first):
    assert main(["query", "--dataset", layout, "--root", str(collide), "--schema"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines and all(line.split(": ", 1)[1].startswith(first) for line in lines)
    for line in lines:
        assert line.split(": ", 1)[1].split(", ").count("dataset") == 1


def test_windows_file_dataset_column_is_kept_not_duplicated(collide):
    df = run_query("SELECT * FROM train ORDER BY dataset, drive, t0_ns", root=collide, dataset="windows")
    assert df.columns == ["dataset", "drive", "segment", "t0_ns", "X", "Y"]
    assert df["dataset"].null_count() == 0
    assert sorted(set(df["dataset"].to_list())) == ["kia", "udacity"]
    own = pl.read_parquet(collide / "windows" / "udacity" / "train.parquet").sort("drive", "t0_ns")
    assert df.filter(pl.col("dataset") == "udacity")["X"].to_list() == own["X"].to_list()


def test_views_stay_lazy(collide):
    from pipeline.project.query import connect

    con = connect(collide, "decoded")
    try:
        views = con.execute("SELECT view_name FROM duckdb_views() WHERE NOT internal ORDER BY 1").fetchall()
        assert [v for (v,) in views] == ["ESP12", "SAS11"]
        assert con.execute("SELECT count(*) FROM duckdb_tables()").fetchone() == (0,)
    finally:
        con.close()


@pytest.mark.parametrize(
    ("layout", "sql", "line"),
    [
        (
            "timeline",
            "SELECT * FROM ESP12",
            "no table ESP12 in the timeline views (tables: timeline); "
            "ESP12 is a decoded message: add --dataset decoded",
        ),
        (
            "timeline",
            "SELECT count(*) FROM train",
            "no table train in the timeline views (tables: timeline); "
            "train is a windows split: add --dataset windows",
        ),
        (
            "decoded",
            "SELECT drive FROM timeline",
            "no table timeline in the decoded views (tables: ESP12, SAS11); "
            "timeline is the timeline view: use --dataset timeline",
        ),
        (
            "windows",
            "SELECT * FROM sas11",
            "no table sas11 in the windows views (tables: test, train); "
            "sas11 is a decoded message: use --dataset decoded",
        ),
        ("decoded", "SELECT * FROM nope", "no table nope in the decoded views (tables: ESP12, SAS11)"),
    ],
)
def test_missing_table_hint_is_one_line(collide, capsys, layout, sql, line):
    assert main(["query", sql, "--dataset", layout, "--root", str(collide)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"n2c query: error: {line}\n"
