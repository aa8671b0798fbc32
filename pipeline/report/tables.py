"""The paper's tables rendered from the evaluation's metrics files (reports/metrics/<table>.json).

Each metrics file is a flat JSON object of numbers keyed by dotted paths, `<row>.<col1>.<col2>...` (DVC
metrics: `dvc metrics show/diff` list every key), e.g. `lstm5.human.rmse.mean` or
`kia.lstm5.huber.sigma_0.5.rmse.mean`. One small declarative TableSpec per table says how a key splits
into the row label (its first `row_depth` components), the column group (the next `group_depth`, e.g. the
pair `pp_nn` or `human`) and the column within the group (the rest, e.g. `rmse.mean`), in which order rows
and columns go and how numbers are written; render_markdown and render_terminal lay any metrics file out
by its spec, so a new table needs a spec, no code. write_reports_readme puts every table and figure into
reports/README.md; a table whose file is not there yet is listed as "not computed yet", so a partial
pipeline still renders.

Keys split on dots except a dot between two digits (`sigma_0.5` is one component). Only the standard
library (and paper_tables, which imports nothing else) is imported: the `n2c report` command loads this
module before it runs.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.report.paper_tables import RESULTS_PREFIX  # standard library only, like this module

__all__ = ["BASELINES", "DEFAULT_LABELS", "MISSING", "PAPER_BLOCK", "RESULTS_PREFIX", "SPECS", "TableSpec",
           "format_number", "load_metrics", "render_markdown", "render_terminal", "results_spec",
           "spec_by_name", "split_key", "write_reports_readme"]

MISSING = "–"  # a cell the metrics do not have (or NaN)
PAPER_BLOCK = "paper (measured on other data)"
BASELINES = ("zero", "mean", "noise_floor", "ridge_raw", "ridge_physics")
LOSES = " ✗"  # after a ratio above its spec's flag_above threshold (a net that loses to a linear model)
DEFAULT_COLUMN_ORDER = ("rmse", "mae", "throttle", "brake", "torque", "speed_mps", "steer_rad", "mean")
DEFAULT_LABELS = {
    "rmse": "RMSE", "mae": "MAE", "human": "Human driving", "pp_nn": "PP+NN", "pp_pid": "PP+PID",
    "mpc_nn": "MPC+NN", "mpc_pid": "MPC+PID", "lstm5": "LSTM-5", "conv_lstm": "Conv-LSTM", "conv": "Conv",
    "noise_floor": "noise floor", "huber": "smooth-L1", "mse": "MSE", "speed_mps": "speed (m/s)",
    "steer_rad": "steering (rad)", "pid": "PID", "ridge_raw": "ridge, raw window",
    "ridge_physics": "ridge, physics features", "vs_ridge": "vs ridge",
    "lstm5_plain": "LSTM-5, plain inputs", "conv_lstm_plain": "Conv-LSTM, plain inputs",
    "conv_plain": "Conv, plain inputs", "std_ratio": "std / recorded",
}
_SPLIT = re.compile(r"(?<!\d)\.|\.(?!\d)")  # a dot, unless between two digits
_SEED_ROW = re.compile(r"^(\w+?)_seed(?:(\d+)|_spread)$")
_NUMBER = re.compile(r"\d+(?:[.p]\d+)?")  # 0p05: a dot-free key's 0.05 (evaluate.open_loop.sigma_key)


@dataclass(frozen=True)
class TableSpec:
    """How one metrics file (`<metrics_dir>/<name>.json`) becomes a table.

    name: the file stem. title: the table's heading. row_depth: how many leading key components form the
    row label (1 for `lstm5`, 3 for `kia.lstm5.huber`); each is a label column headed by `row_header`.
    group_depth: how many components after the row form a column group (the pair or `human`; 0: no
    groups). rows / groups: the order of row components and of groups (unlisted ones follow, sorted
    naturally); baselines (rows with a component in `baselines`) always go last, in that order.
    columns: the columns shown within each group, as dotted keys after the group (`rmse.mean`), in order;
    empty: every column the metrics have, ordered component by component by `column_order`. With
    `columns`, every listed group has every listed column (a "–" where the metrics lack it).
    labels: display names of components (over DEFAULT_LABELS). digits: significant digits. paper: the
    paper's numbers under the same flat keys, shown in a separate block labelled PAPER_BLOCK.
    note: a line under the table. flag_above: {column: threshold}: a cell of that column above the
    threshold is marked with LOSES (e.g. vs_ridge.mean above 1: the net loses to a linear model); such a
    column is shown only in the groups that have it. flag_below: the same for a cell below its threshold
    (e.g. std_ratio.throttle below 0.5: a net whose throttle is near a constant).
    """

    name: str
    title: str
    row_depth: int = 1
    group_depth: int = 1
    rows: tuple[str, ...] = ()
    groups: tuple[str, ...] = ()
    columns: tuple[str, ...] = ()
    column_order: tuple[str, ...] = DEFAULT_COLUMN_ORDER
    row_header: tuple[str, ...] = ()
    labels: Mapping[str, str] = field(default_factory=dict)
    digits: int = 4
    paper: Mapping[str, float] | None = None
    note: str = ""
    baselines: tuple[str, ...] = BASELINES
    flag_above: Mapping[str, float] = field(default_factory=dict)
    flag_below: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.row_depth < 1 or self.group_depth < 0:
            raise ValueError(f"table {self.name}: row_depth must be >= 1 and group_depth >= 0")
        if self.row_header and len(self.row_header) != self.row_depth:
            raise ValueError(f"table {self.name}: row_header needs {self.row_depth} name(s)")

    def label(self, component: str) -> str:
        """The display name of a key component (or of a dotted group/column key)."""
        if component in self.labels:
            return self.labels[component]
        if component in DEFAULT_LABELS:
            return DEFAULT_LABELS[component]
        if m := _SEED_ROW.match(component):  # lstm5_seed1, lstm5_seed_spread: a net's retrains
            net, seed = m.groups()
            return f"{self.label(net)}, " + (f"seed {seed}" if seed else "spread over seeds (max - min)")
        parts = split_key(component)
        if len(parts) > 1:
            return " ".join(self.label(p) for p in parts)
        return component


# ---------------------------------------------------------------------------------------------- layout


def split_key(key: str) -> list[str]:
    """The components of a dotted metrics key; a dot between two digits stays (`sigma_0.5`)."""
    return _SPLIT.split(key) if key else []


def _natural(s: str) -> tuple:
    """Sort key that orders embedded numbers by value (`sigma_0.05` < `sigma_0.5` < `sigma_2`; 0p05: 0.05)."""
    out: list = []
    pos = 0
    for m in _NUMBER.finditer(s):
        out += [(0, s[pos:m.start()]), (1, float(m.group().replace("p", ".")))]
        pos = m.end()
    out.append((0, s[pos:]))
    return tuple(out)


def _rank(c: str, order: tuple[str, ...]) -> tuple:
    return (order.index(c), ()) if c in order else (len(order), _natural(c))


def format_number(value: object, digits: int = 4) -> str:
    """A cell: `digits` significant digits, integers as integers, large values without an exponent;
    None and NaN as MISSING; anything else (a string) as it is."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return str(int(value))
    if not isinstance(value, int | float):
        return str(value)
    v = float(value)
    if math.isnan(v):
        return MISSING
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    if abs(v) >= 10 ** digits:
        return f"{v:.0f}"
    return f"{v:.{digits}g}"


@dataclass(frozen=True)
class _Layout:
    rows: list[tuple[str, ...]]
    columns: list[tuple[str, str]]  # (group, column), both dotted ("" when absent)
    cells: dict[tuple[tuple[str, ...], tuple[str, str]], object]


def _layout(spec: TableSpec, metrics: Mapping[str, object]) -> _Layout:
    """Rows, columns and cells of the metrics under the spec, in the spec's order."""
    cells: dict = {}
    for key, value in metrics.items():
        comps = split_key(key)
        row, col = tuple(comps[:spec.row_depth]), comps[spec.row_depth:]
        group, sub = ".".join(col[:spec.group_depth]), ".".join(col[spec.group_depth:])
        if spec.columns and sub not in spec.columns:
            continue
        cells[(row, (group, sub))] = value

    def row_key(row: tuple[str, ...]) -> tuple:
        base = [spec.baselines.index(c) for c in row if c in spec.baselines]
        return (bool(base), min(base, default=0), tuple(_rank(c, spec.rows) for c in row), row)

    def col_key(col: tuple[str, str]) -> tuple:
        group, sub = col
        if spec.columns:
            sub_key: tuple = (spec.columns.index(sub),)
        else:
            sub_key = tuple(_rank(c, spec.column_order) for c in split_key(sub))
        return (_rank(group, spec.groups), sub_key, col)  # the name last: no tie left to set order

    rows = sorted({r for r, _ in cells}, key=row_key)
    found = {c for _, c in cells}
    if spec.columns:  # the declared layout always, so tables of a partial run line up with the paper's
        groups = {g for g, _ in found} | (set(spec.groups) if spec.group_depth else {""})
        found |= {(g, c) for g in groups for c in spec.columns
                  if c not in spec.flag_above and c not in spec.flag_below}
    columns = sorted(found, key=col_key)
    return _Layout(rows, columns, cells)


def _group_spans(columns: list[tuple[str, str]]) -> list[tuple[str, int]]:
    """(group, number of adjacent columns) of the header's group row."""
    spans: list[tuple[str, int]] = []
    for group, _ in columns:
        if spans and spans[-1][0] == group:
            spans[-1] = (group, spans[-1][1] + 1)
        else:
            spans.append((group, 1))
    return spans


def _cell(spec: TableSpec, value: object, column: str) -> str:
    text = format_number(value, spec.digits)
    if not isinstance(value, int | float) or isinstance(value, bool):
        return text
    above, below = spec.flag_above.get(column), spec.flag_below.get(column)
    if (above is not None and value > above) or (below is not None and value < below):
        text += LOSES
    return text


def _row_cells(spec: TableSpec, lay: _Layout) -> list[list[str]]:
    return [[spec.label(c) for c in row] + [_cell(spec, lay.cells.get((row, col)), col[1])
                                            for col in lay.columns] for row in lay.rows]


def _row_header(spec: TableSpec) -> list[str]:
    return list(spec.row_header) if spec.row_header else [""] * spec.row_depth


# -------------------------------------------------------------------------------------------- markdown


def _markdown_table(spec: TableSpec, lay: _Layout) -> list[str]:
    if not lay.rows:
        return ["_no values_"]
    heads = _row_header(spec)
    for group, sub in lay.columns:
        parts = [spec.label(p) for p in (group, sub) if p]
        heads.append(" / ".join(parts) or "value")
    rule = ["---"] * spec.row_depth + ["---:"] * len(lay.columns)
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join(rule) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in _row_cells(spec, lay)]
    return lines


def render_markdown(spec: TableSpec, metrics: Mapping[str, object], *, heading: str = "###") -> str:
    """The table as Markdown: a heading with the title, one pipe table (column headers `Group / column`),
    the paper's block if the spec has one, and the note."""
    out = [f"{heading} {spec.title}", "", *_markdown_table(spec, _layout(spec, metrics))]
    if spec.paper:
        out += ["", f"_{PAPER_BLOCK}_", "", *_markdown_table(spec, _layout(spec, spec.paper))]
    if spec.note:
        out += ["", spec.note]
    return "\n".join(out) + "\n"


# -------------------------------------------------------------------------------------------- terminal


def _terminal_table(spec: TableSpec, lay: _Layout) -> list[str]:
    if not lay.rows:
        return ["(no values)"]
    body = _row_cells(spec, lay)
    heads = _row_header(spec) + [spec.label(sub) if sub else ("" if group else "value")
                                 for group, sub in lay.columns]
    n_label = spec.row_depth
    widths = [max(len(heads[i]), *(len(r[i]) for r in body)) for i in range(len(heads))]
    spans = _group_spans(lay.columns)
    grouped = any(g for g, _ in spans)
    if grouped:  # widen a group's last column where its label is wider than its columns
        i = n_label
        for group, n in spans:
            width = sum(widths[i:i + n]) + 2 * (n - 1)
            need = len(spec.label(group)) if group else 0
            if need > width:
                widths[i + n - 1] += need - width
            i += n

    def line(vals: list[str]) -> str:
        return "  ".join(v.ljust(w) if i < n_label else v.rjust(w)
                         for i, (v, w) in enumerate(zip(vals, widths, strict=True))).rstrip()

    lines = []
    if grouped:
        parts = ["  ".join(" " * w for w in widths[:n_label])]
        i = n_label
        for group, n in spans:
            width = sum(widths[i:i + n]) + 2 * (n - 1)
            parts.append((spec.label(group) if group else "").center(width))
            i += n
        lines.append("  ".join(parts).rstrip())
    lines.append(line(heads))
    lines += [line(r) for r in body]
    return lines


def render_terminal(spec: TableSpec, metrics: Mapping[str, object]) -> str:
    """The table as aligned plain text: the title, a line of group labels centred over their columns,
    the column headers, the rows (labels left, numbers right), the paper's block and the note."""
    out = [spec.title, *_terminal_table(spec, _layout(spec, metrics))]
    if spec.paper:
        out += ["", f"{PAPER_BLOCK}:", *_terminal_table(spec, _layout(spec, spec.paper))]
    if spec.note:
        out += [f"note: {spec.note}"]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------------- files


def _flatten(obj: Mapping, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in obj.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def parse_metrics(text: str, source: str) -> dict[str, object]:
    """The flat metrics of a JSON text (a nested object is flattened with dots, as DVC does);
    ValueError naming `source` if it is not a JSON object."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{source}: not valid JSON: {exc}") from exc
    if not isinstance(obj, dict):
        raise ValueError(f"{source}: expected a JSON object of metrics, got {type(obj).__name__}")
    return _flatten(obj)


def load_metrics(path: str | Path) -> dict[str, object]:
    """The flat metrics of one file (see parse_metrics)."""
    return parse_metrics(Path(path).read_text(encoding="utf-8"), str(path))


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path, start)).as_posix()


def write_reports_readme(specs: Iterable[TableSpec], metrics_dir: str | Path, plots_dir: str | Path,
                         out_path: str | Path, *, header: str) -> Path:
    """Write reports/README.md (atomically): `header`, every spec's table rendered from
    `<metrics_dir>/<name>.json` ("not computed yet" where that file is missing), metrics files no spec
    covers, and every PNG under plots_dir embedded with a link relative to the README."""
    from pipeline.core.atomic import write_text_atomic

    metrics_dir, plots_dir, out_path = Path(metrics_dir), Path(plots_dir), Path(out_path)
    base = out_path.parent
    specs = list(specs)
    out = [header.rstrip(), "", "## Tables", ""]
    for spec in specs:
        path = metrics_dir / f"{spec.name}.json"
        if path.is_file():
            out.append(render_markdown(spec, load_metrics(path)))
        else:
            out += [f"### {spec.title}", "", f"_not computed yet_ (`{_rel(path, base)}` is missing)", ""]
    known = {s.name for s in specs}
    extra = sorted(p for p in metrics_dir.glob("*.json") if p.stem not in known)
    if extra:
        out += ["Metrics without a table spec: " + ", ".join(f"`{_rel(p, base)}`" for p in extra), ""]
    out += ["## Figures", ""]
    pngs = sorted(plots_dir.rglob("*.png")) if plots_dir.is_dir() else []
    if not pngs:
        out += [f"_no figures yet_ (`{_rel(plots_dir, base)}/`)", ""]
    for png in pngs:
        name = png.relative_to(plots_dir).with_suffix("").as_posix()
        out += [f"**{name}**", "", f"![{name}]({_rel(png, base)})", ""]
    return write_text_atomic("\n".join(out).rstrip() + "\n", out_path)


# ------------------------------------------------------------------------------------------------ specs

_PAIRS = ("human", "pp_nn", "pp_pid", "mpc_nn", "mpc_pid")
# the PID pairs are one row `pid` (no net in them); *_plain: the paper's plain inputs; *_seedN: retrains
_NETS = ("lstm5", "lstm5_seed1", "lstm5_seed2", "lstm5_seed_spread", "conv_lstm", "conv", "lstm5_plain",
         "conv_lstm_plain", "conv_plain", "pid")
_MEAN_NOTE = ("Each cell: the mean over throttle, brake and torque of the per-target score; the baselines "
              "(zero, mean, the simulator's noise floor on simulated data, and two ridge regressions fitted "
              "on the training windows: on the raw window of speed and steering angle, and on physics "
              "features: acceleration, speed, speed squared, steering angle and rate) at the bottom. "
              f"vs ridge: the net's RMSE over the better ridge's;{LOSES} above 1: the net loses to a "
              "linear model. Plain inputs: the ablation without the causal differences (acceleration, "
              "steering rate) the nets derive inside them, the paper's interface alone. PID here: the gains "
              "fitted OPEN LOOP to the human's recorded commands (as the paper); they do not drive: the "
              "closed-loop tables use gains tuned in closed loop.")
_VS_RIDGE = {"vs_ridge.mean": 1.0}
_STD_NOTE = (" throttle std / recorded: the predicted throttle's standard deviation over the recorded one's;"
             f"{LOSES} below 0.5: the net's throttle is near a constant (it has collapsed to the mean).")
_IMAGE_LABELS = {"vision2": "vision2 (two frames)", "rmse_mean.speed_mps": "RMSE of mean, speed (m/s)",
                 "vs_mean.speed_mps": "speed vs mean", "rmse_zero.steer_rad": "RMSE of zero, steering (rad)",
                 "vs_zero.steer_rad": "steering vs zero"}


def _specs() -> tuple[TableSpec, ...]:
    from pipeline.report.paper_tables import PAPER

    pairs = {"rows": _NETS, "groups": _PAIRS, "columns": ("rmse.mean", "mae.mean", "vs_ridge.mean"),
             "row_header": ("network",), "note": _MEAN_NOTE, "flag_above": _VS_RIDGE}
    return (
        TableSpec(name="table1", title="Table I: KIA, nets trained with MSE (mean over throttle, brake, "
                  "torque)", paper=PAPER["table1"], **pairs),
        TableSpec(name="table2", title="Table II: KIA, nets trained with smooth-L1 (mean over throttle, "
                  "brake, torque)", paper=PAPER["table2"], **pairs),
        TableSpec(name="table3", title="Table III: Udacity, human driving, by loss (mean over throttle, "
                  "brake, torque)", rows=_NETS, groups=("huber", "mse", "human"),
                  columns=("rmse.mean", "mae.mean", "vs_ridge.mean"), row_header=("network",),
                  paper=PAPER["table3"], note=_MEAN_NOTE, flag_above=_VS_RIDGE),
        TableSpec(name="noise", title="Noise: Gaussian noise of std sigma on the standardised inputs at test "
                  "time (RMSE, mean over throttle, brake, torque)", row_depth=3, group_depth=1,
                  rows=("kia", "udacity", *_NETS, "huber", "mse"), columns=("rmse.mean",),
                  row_header=("dataset", "network", "loss"),
                  note="The paper's noise table uses sigma = 1 (its column sigma1 here)."),
        TableSpec(name="table4", title="Tables IV-V: image models, speed and steering angle from one frame",
                  row_depth=2, group_depth=0, rows=("kia", "udacity", "vision", "pilotnet", "vision2"),
                  columns=("rmse.speed_mps", "mae.speed_mps", "rmse.steer_rad", "mae.steer_rad"),
                  row_header=("dataset", "model"), paper=PAPER["table4"],
                  labels=_IMAGE_LABELS,
                  note="zero and mean: the constant predictors (the mean of the training frames' targets). "
                       "vision2: the two-frame variant (frame t and t - 4 camera frames), not the paper's."),
        TableSpec(name="image_validation", title="Tables IV-V on the validation blocks: image models on the "
                  "training drives' held-out time blocks, beside the constant predictors on the same frames",
                  row_depth=2, group_depth=0, rows=("kia", "udacity", "vision", "pilotnet", "vision2"),
                  columns=("rmse.speed_mps", "rmse_mean.speed_mps", "vs_mean.speed_mps", "rmse.steer_rad",
                           "rmse_zero.steer_rad", "vs_zero.steer_rad"),
                  row_header=("dataset", "model"), labels=_IMAGE_LABELS,
                  note="vs mean, vs zero: the net's RMSE over the constant predictor's (below 1: it beats "
                       "it). One frame shows where the road goes (steering) and what kind of road it is "
                       "(urban corners, suburban sweepers, a stop line: the speed one drives there), never "
                       "how fast the camera moves: a rendered frame has no motion blur. vision2 stacks "
                       "frame t with frame t - 4 (0.2 s at 20 Hz), so the road texture's motion, i.e. the "
                       "speed, is in its input."),
        TableSpec(name="table6", title="Table VI: the unified framework (image -> speed, steering -> "
                  "controller; mean over throttle, brake, torque)", row_depth=4, group_depth=0,
                  rows=("kia", "udacity", "vision", "pilotnet", "vision2", *_NETS, "huber", "mse"),
                  columns=("rmse.mean", "mae.mean"), row_header=("dataset", "image model", "network", "loss"),
                  paper=PAPER["table6"]),
        TableSpec(name="closed_loop", title="Closed loop: each pair drives the test route in the simulator "
                  "(the simulated human is the reference)", row_depth=4, group_depth=0,
                  rows=("kia", "human", "pid", "pid-noise1", "pid-noise2", "pid-noise3", "tracking",
                        "lstm5-huber", "lstm5-mse", "conv_lstm-huber", "conv_lstm-mse", "conv-huber",
                        "conv-mse", "reference", "pp_pid", "mpc_pid", "pp_tn", "mpc_tn", "pp_nnpid",
                        "mpc_nnpid", "pp_nn", "mpc_nn"),
                  columns=("completed", "fail_s_m", "cross_track_rms_m", "cross_track_max_m",
                           "lane_offset_max_m", "speed_error_rms_mps", "jerk_lon_rms_mps3",
                           "jerk_lat_rms_mps3", "pedal_switches_per_min", "both_pedals_share", "comma_cost",
                           "duration_s"),
                  row_header=("dataset", "drive", "controller", "pair"),
                  labels={"completed": "completed", "fail_s_m": "failed at (m)",
                          "cross_track_rms_m": "cross-track RMS (m)",
                          "cross_track_max_m": "cross-track max (m)",
                          "lane_offset_max_m": "lane offset max (m)",
                          "speed_error_rms_mps": "speed error RMS (m/s)", "jerk_lon_rms_mps3": "jerk lon RMS",
                          "jerk_lat_rms_mps3": "jerk lat RMS",
                          "pedal_switches_per_min": "pedal switches/min", "both_pedals_share": "both pedals",
                          "comma_cost": "comma cost", "duration_s": "duration (s)",
                          "pp_nnpid": "PP+NN+PID", "mpc_nnpid": "MPC+NN+PID", "tracking": "tracking N2C",
                          "pp_tn": "PP+TN", "mpc_tn": "MPC+TN"},
                  note="completed: 1 if the run reached the route's end (within the look-ahead + 1 m); a run "
                  "that left the lane (or stalled) failed at the arc length given. Speed reference: the "
                  "human's run replayed in time (a virtual leader), the brake held at stops. PID: gains (and "
                  "pure pursuit's look-ahead) tuned in closed loop on the training routes, lateral torque "
                  "feedforward from the vehicle model; pid-noiseN: the same with actuator noise at the "
                  "simulator's noise floor, seed N. NN: the paper's N2C alone (PP k = 1 s, lfc = 4 m); "
                  "NN+PID: the net's command as feedforward plus the tuned PIDs' feedback. TN: the tracking "
                  "N2C alone, no PID (trained by hindsight: measured speed and steering history plus the "
                  "desired future -> pedals and torque; desired speed: the virtual leader's over the next "
                  "second, desired steering: the tracker's command; trackers as NN's). Jerk in m/s^3; "
                  "both pedals: share of steps with throttle and brake above 0.01; comma cost: 50 x "
                  "lateral-acceleration cost + jerk cost at 10 Hz (commaai/controls_challenge)."),
        TableSpec(name="closed_loop_gains", title="Closed loop: the PID gains tuned in closed loop on the "
                  "training routes (a seeded search; not the open-loop NNLS fit of the paper's tables)",
                  row_depth=2, group_depth=1, rows=("kia", "pp", "mpc"),
                  groups=("longitudinal", "lateral", "tracker", "search"),
                  column_order=("kp", "ki", "kd", "k", "lfc_m", "cost", "seed", "budget", "n_evaluated"),
                  row_header=("dataset", "tracker"),
                  note="longitudinal: speed error (m/s) -> throttle - brake; lateral: steering-wheel angle "
                  "error (rad) -> torque (normalised), on top of the steady-state column-torque feedforward. "
                  "tracker: pure pursuit's look-ahead k (s) and lfc_m (m), searched with the gains. search: "
                  "the summed cost on the training routes, seed, budget, candidates driven."),
    )


SPECS: tuple[TableSpec, ...] = _specs()


def results_spec(dataset: str) -> TableSpec:
    """The table of one dataset (any dataset, a user's own too): its nets by loss on its test drives
    against every baseline, `reports/metrics/results_<dataset>.json`."""
    return TableSpec(name=f"{RESULTS_PREFIX}{dataset}", title=f"{dataset}: every net against every baseline "
                     "on the test drives (human driving; mean over throttle, brake, torque)", rows=_NETS,
                     groups=("huber", "mse", "human"),
                     columns=("rmse.mean", "mae.mean", "vs_ridge.mean", "std_ratio.throttle"),
                     row_header=("network",), note=_MEAN_NOTE + _STD_NOTE, flag_above=_VS_RIDGE,
                     flag_below={"std_ratio.throttle": 0.5})


def spec_by_name(name: str, specs: Iterable[TableSpec] = SPECS) -> TableSpec | None:
    """The spec of a table (file stem), or None; `results_<dataset>` for any dataset."""
    found = next((s for s in specs if s.name == name), None)
    if found is None and name.startswith(RESULTS_PREFIX) and len(name) > len(RESULTS_PREFIX):
        return results_spec(name.removeprefix(RESULTS_PREFIX))
    return found
