"""End to end, comparing two commits (README "Compare two commits"): on a copy of the tiny build
(tests/e2e_repo.py), a changed training param outdates exactly its trainings and moves exactly its cells
in `dvc metrics diff` and `n2c report diff`."""

from __future__ import annotations

import json

from tests.e2e_repo import commit, copy_repo, run, tiny_repo


def test_a_changed_training_param_shows_in_metrics_diff_and_report_diff(tmp_path_factory):
    """Commit, change a training knob of one net, rerun, commit: `dvc metrics diff` and `n2c report diff`
    both show the cells that moved and only those."""
    repo = copy_repo(tiny_repo(tmp_path_factory), tmp_path_factory.mktemp("diff") / "n2c")
    commit(repo, "tiny repro")
    params = repo / "params.yaml"
    text = params.read_text()
    old = "      conv: {}                      # 5 causal convolutions"
    assert old in text
    params.write_text(text.replace(old, "      conv: {kernel_size: 2}        # 5 causal convolutions"))
    status = json.loads(run(repo, "dvc", "status", "--json").stdout)
    assert {s for s in status if s.startswith("train")} == {  # this net's trainings, no other
        "train@kia-conv-mse", "train@kia-conv-huber", "train@udacity-conv-mse", "train@udacity-conv-huber"}
    run(repo, "dvc", "repro")
    commit(repo, "conv kernel 2")
    dvc_diff = run(repo, "dvc", "metrics", "diff", "HEAD~1", "HEAD").stdout
    assert "reports/metrics/table1.json" in dvc_diff and "conv.human.rmse.mean" in dvc_diff
    assert "lstm5.human.rmse.mean" not in dvc_diff  # the other nets' cells did not move
    ours = run(repo, "n2c", "report", "diff", "HEAD~1", "HEAD", "--table", "table1").stdout
    assert "table1:" in ours and "conv.human.rmse.mean" in ours and "lstm5.human" not in ours
    md = run(repo, "n2c", "report", "diff", "HEAD~1", "HEAD", "--format", "markdown").stdout
    assert "| `conv.human.rmse.mean` |" in md
