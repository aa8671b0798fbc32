"""pipeline.report.tables: metrics files laid out by their TableSpec (rows, groups, order, missing cells,
the paper's block), in Markdown and aligned text, and reports/README.md from a partial pipeline."""

from __future__ import annotations

import json

import pytest

from pipeline.report.tables import (
    MISSING,
    PAPER_BLOCK,
    SPECS,
    TableSpec,
    format_number,
    load_metrics,
    render_markdown,
    render_terminal,
    split_key,
    write_reports_readme,
)

SPEC = TableSpec(name="t1", title="Table I", rows=("lstm5", "conv"), groups=("human", "pp_nn"),
                 columns=("rmse.mean", "mae.mean"), row_header=("network",),
                 paper={"lstm5.human.rmse.mean": 0.05593}, note="a note")
METRICS = {
    "zero.human.rmse.mean": 0.3, "conv.human.rmse.mean": 0.07, "lstm5.pp_nn.rmse.mean": 0.061234567,
    "lstm5.human.rmse.mean": 0.05, "lstm5.human.mae.mean": 0.03, "noise_floor.human.rmse.mean": 0.001,
    "mean.human.rmse.mean": 0.2, "lstm5.human.rmse.throttle": 9.0,  # not in the spec's columns
}


def test_split_key_keeps_a_dot_between_digits():
    assert split_key("kia.lstm5.huber.sigma_0.5.rmse.mean") == ["kia", "lstm5", "huber", "sigma_0.5", "rmse",
                                                                  "mean"]
    assert split_key("a.b") == ["a", "b"] and split_key("") == []


@pytest.mark.parametrize(("value", "text"), [
    (0.055934, "0.05593"), (1.0, "1"), (True, "1"), (None, MISSING), (float("nan"), MISSING),
    (123456.7, "123457"), (12.3456, "12.35"), ("n/a", "n/a")])
def test_format_number(value, text):
    assert format_number(value) == text


def test_markdown_rows_columns_and_missing_cells():
    md = render_markdown(SPEC, METRICS)
    lines = md.splitlines()
    assert lines[0] == "### Table I"
    assert lines[2] == ("| network | Human driving / RMSE mean | Human driving / MAE mean "
                        "| PP+NN / RMSE mean | PP+NN / MAE mean |")
    assert lines[3] == "|---|---:|---:|---:|---:|"
    # nets in the spec's order, then the baselines in theirs; "–" for a cell the metrics lack
    assert lines[4:10] == [
        "| LSTM-5 | 0.05 | 0.03 | 0.06123 | – |",
        "| Conv | 0.07 | – | – | – |",
        "| zero | 0.3 | – | – | – |",
        "| mean | 0.2 | – | – | – |",
        "| noise floor | 0.001 | – | – | – |",
        "",
    ]
    assert lines[10] == f"_{PAPER_BLOCK}_"
    assert "| LSTM-5 | 0.05593 |" in md and lines[-1] == "a note"
    assert "9" not in md.split(PAPER_BLOCK)[0].replace("0.09", "")  # the throttle column is not shown


def test_terminal_is_aligned_with_group_labels_over_their_columns():
    text = render_terminal(SPEC, METRICS)
    lines = text.splitlines()
    assert lines[0] == "Table I"
    groups, heads, first = lines[1], lines[2], lines[3]
    assert heads.split() == ["network", "RMSE", "mean", "MAE", "mean", "RMSE", "mean", "MAE", "mean"]
    assert first.split() == ["LSTM-5", "0.05", "0.03", "0.06123", MISSING]
    # every number ends where its header ends (right-aligned columns)
    assert heads.index("MAE mean") + len("MAE mean") == first.index("0.03") + len("0.03")
    assert groups.split() == ["Human", "driving", "PP+NN"]
    assert groups.index("PP+NN") > heads.index("MAE mean")
    assert [ln.split()[0] for ln in lines[3:8]] == ["LSTM-5", "Conv", "zero", "mean", "noise"]
    assert f"{PAPER_BLOCK}:" in lines and lines[-1] == "note: a note"


def test_all_columns_in_component_order_without_a_column_list():
    spec = TableSpec(name="noise", title="Noise", row_depth=3, row_header=("dataset", "net", "loss"))
    m = {"kia.lstm5.huber.sigma_0.5.mae.mean": 3, "kia.lstm5.huber.sigma_0.5.rmse.mean": 2,
         "kia.lstm5.huber.sigma_0.05.rmse.mean": 1, "kia.mean.none.sigma_0.05.rmse.mean": 9,
         "udacity.conv.mse.sigma_0.5.rmse.mean": 4}
    lines = render_terminal(spec, m).splitlines()
    assert lines[1].split() == ["sigma_0.05", "sigma_0.5"]
    assert lines[2].split() == ["dataset", "net", "loss", "RMSE", "mean", "RMSE", "mean", "MAE", "mean"]
    assert lines[3].split() == ["kia", "LSTM-5", "smooth-L1", "1", "2", "3"]
    assert lines[4].split() == ["udacity", "Conv", "MSE", MISSING, "4", MISSING]
    assert lines[5].split() == ["kia", "mean", "none", "9", MISSING, MISSING]


@pytest.mark.parametrize("hash_seed", ["0", "1", "2"])
def test_dot_free_noise_keys_sort_by_value_whatever_the_hash_seed(hash_seed):
    """The evaluation's keys are dot-free (0.05 -> sigma0p05): they sort by value, and a tie can never fall
    back to set order, which changes with PYTHONHASHSEED from one process to the next."""
    import subprocess
    import sys

    code = ("from pipeline.report.tables import TableSpec, render_terminal\n"
            "spec = TableSpec(name='noise', title='Noise', row_depth=3,\n"
            "                 row_header=('dataset', 'net', 'loss'))\n"
            "keys = ('1', '0p5', '0p05', '0p1', '0', '0p2')\n"
            "m = {f'kia.lstm5.huber.sigma{s}.rmse.mean': 1 for s in keys}\n"
            "print(render_terminal(spec, m).splitlines()[1])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "PYTHONHASHSEED": hash_seed})
    assert out.stdout.split() == ["sigma0", "sigma0p05", "sigma0p1", "sigma0p2", "sigma0p5", "sigma1"]


def test_the_shipped_specs_render_the_paper_block():
    text = render_terminal(SPECS[0], {})
    assert "(no values)" in text and "0.05593" in text.split(PAPER_BLOCK)[1]


def test_load_metrics_flattens_and_rejects_non_objects(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps({"a": {"b": 1}, "c": 2}))
    assert load_metrics(p) == {"a.b": 1, "c": 2}
    p.write_text("[1]")
    with pytest.raises(ValueError, match=r"m\.json: expected a JSON object"):
        load_metrics(p)


def test_readme_with_a_missing_table_and_figures(tmp_path):
    reports = tmp_path / "reports"
    (reports / "metrics").mkdir(parents=True)
    (reports / "metrics" / "t1.json").write_text(json.dumps(METRICS))
    (reports / "metrics" / "stray.json").write_text("{}")
    (reports / "plots" / "kia").mkdir(parents=True)
    (reports / "plots" / "kia" / "rmse.png").write_bytes(b"\x89PNG")
    later = TableSpec(name="t9", title="Table IX")
    out = write_reports_readme([SPEC, later], reports / "metrics", reports / "plots", reports / "README.md",
                               header="# Reports\n\nGenerated.")
    text = out.read_text()
    assert text.startswith("# Reports\n\nGenerated.\n\n## Tables\n\n### Table I\n")
    assert "| LSTM-5 | 0.05 | 0.03 | 0.06123 | – |" in text
    assert "### Table IX\n\n_not computed yet_ (`metrics/t9.json` is missing)" in text
    assert "Metrics without a table spec: `metrics/stray.json`" in text
    assert "**kia/rmse**\n\n![kia/rmse](plots/kia/rmse.png)" in text
    assert [p.name for p in reports.iterdir() if p.name.startswith(".")] == []  # no temp file left
    none = tmp_path / "none"
    empty = write_reports_readme([later], none, none, tmp_path / "R.md", header="# R")
    assert "_not computed yet_" in empty.read_text() and "_no figures yet_" in empty.read_text()


def test_every_dataset_gets_its_own_results_table_with_its_retrain_spread():
    """A user's own dataset (any name) gets results_<dataset>: every net by loss against every baseline; a
    net trained from a second seed is its own row, and the spread is max - min of the two, computed here."""
    from pipeline.evaluate.open_loop import seed_spread, vs_ridge
    from pipeline.report.paper_tables import build_tables
    from pipeline.report.tables import render_markdown, spec_by_name

    m = {"lstm5.huber.human.rmse.mean": 0.030, "lstm5.huber.seed1.human.rmse.mean": 0.034,
         "lstm5.huber.human.mae.mean": 0.020, "lstm5.huber.seed1.human.mae.mean": 0.019,
         "conv.mse.human.rmse.mean": 0.080, "zero.human.rmse.mean": 0.2, "mean.human.rmse.mean": 0.1,
         "ridge_raw.human.rmse.mean": 0.06, "ridge_physics.human.rmse.mean": 0.05}
    m |= vs_ridge(m, ["lstm5.huber", "lstm5.huber.seed1", "conv.mse"])
    m |= seed_spread(m, ["lstm5-huber", "lstm5-huber-seed1", "conv-mse"])
    assert m["lstm5.huber.seed_spread.human.rmse.mean"] == pytest.approx(0.004)
    assert m["lstm5.huber.seed_spread.human.mae.mean"] == pytest.approx(0.001)
    assert "conv.mse.seed_spread.human.rmse.mean" not in m  # one seed: no spread
    tables = build_tables({"rav4": m})
    t = tables["results_rav4"]
    assert t["lstm5_seed1.huber.rmse.mean"] == 0.034 and t["conv.mse.vs_ridge.mean"] == pytest.approx(1.6)
    md = render_markdown(spec_by_name("results_rav4"), t)
    assert "rav4: every net against every baseline" in md
    assert "LSTM-5, seed 1" in md and "LSTM-5, spread over seeds" in md and "ridge, physics features" in md
    lines = md.splitlines()
    conv = next(x for x in lines if x.startswith("| Conv |"))
    assert "1.6 ✗" in conv  # a net that loses to the ridge is marked
    assert lines.index(next(x for x in lines if x.startswith("| zero"))) > lines.index(conv)  # baselines last


def test_a_collapsed_net_is_marked_by_its_throttle_std():
    """std_ratio is std(predicted) / std(recorded) on the finite rows (numpy here), and the results table
    marks a net below 0.5 of the recorded throttle's spread."""
    import numpy as np
    import polars as pl

    from pipeline.evaluate.open_loop import std_ratio
    from pipeline.report.tables import render_markdown, results_spec

    rng = np.random.default_rng(0)
    y = rng.uniform(0, 1, 500)
    pred = pl.DataFrame({"throttle": np.r_[y, np.nan], "throttle_pred": np.r_[0.3 * y + 0.2, 0.5]})
    assert std_ratio(pred, "throttle") == pytest.approx(0.3)
    flat = pl.DataFrame({"throttle": [0.2, 0.2], "throttle_pred": [0.1, 0.3]})
    assert np.isnan(std_ratio(flat, "throttle"))
    md = render_markdown(results_spec("kia"), {
        "lstm5.huber.rmse.mean": 0.05, "lstm5.huber.std_ratio.throttle": 0.3,
        "conv.huber.rmse.mean": 0.04, "conv.huber.std_ratio.throttle": 0.9})
    lines = md.splitlines()
    assert "0.3 ✗" in next(x for x in lines if x.startswith("| LSTM-5 |"))
    assert "✗" not in next(x for x in lines if x.startswith("| Conv |"))
