"""PID gains tuned IN CLOSED LOOP on the training routes: a seeded search over the gains of the
longitudinal (kp, ki) and lateral (kp, ki, kd) PIDs of pipeline.control.pedals.PIDPedals (with the
column-torque feedforward) and, behind pure pursuit, its look-ahead (k, lfc_m: with the true pose in the
simulator there is no GNSS noise to filter, and the open-loop default's 4 m + 1 s x v cuts every bend),
each candidate driving every training route behind the tracker it is tuned for
(pipeline.evaluate.closed_loop.drive_closed_loop, time-indexed reference), scored by `run_cost`.

This replaces, for the closed loop, the open-loop NNLS fit of pipeline.control.pid (which identifies a
feedback law from data in which the human closed the loop, and so finds the human's hold-torque
feedforward instead: lateral kp ~ 0). That fit stays only behind the paper's open-loop pair tables.

Search (deterministic for a seed): candidate 0 is the centre of the box (the geometric mean of each
gain's bounds); then half the budget draws log-uniformly in the box; the other half perturbs the best
so far (log-normal, sigma LOCAL_SIGMA, clipped to the box). A candidate that fails a route is not driven
on the next ones (its cost is already a failure's).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.control.pid import PIDGains

# (name, low, high): the search box, log-uniform; normalised command per m/s (lon) and per rad of
# steering-wheel angle (lat); ki per unit error second, kd per unit error per second
SEARCH_BOX: tuple[tuple[str, float, float], ...] = (
    ("lon_kp", 0.08, 1.2), ("lon_ki", 0.02, 0.5),
    ("lat_kp", 0.2, 3.0), ("lat_ki", 0.05, 1.0), ("lat_kd", 0.003, 0.1),
)
# the trackers' own parameters searched with the gains (pure pursuit: look-ahead k s, lfc_m m)
TRACKER_BOX: dict[str, tuple[tuple[str, float, float], ...]] = {
    "pp": (("k", 0.1, 1.0), ("lfc_m", 1.5, 5.0)),
    "mpc": (),
}
LOCAL_SIGMA = 0.35  # log-space step of the local half of the search
FAIL_COST = 1000.0  # a failed run costs this plus FAIL_COST x the share of the route left undriven
# weights of the cost terms of a completed run (each divided by a "good enough" scale)
COST_SCALES: dict[str, float] = {
    "cross_track_rms_m": 0.05, "cross_track_max_m": 0.5, "speed_error_rms_mps": 0.5,
    "jerk_lon_rms_mps3": 5.0, "jerk_lat_rms_mps3": 5.0, "pedal_switches_per_min": 10.0,
    "both_pedals_share": 0.01,
}


def gains_from_vector(x: Sequence[float]) -> dict[str, PIDGains]:
    """A search vector (SEARCH_BOX order, then any TRACKER_BOX entries) -> {"longitudinal", "lateral"}
    PIDGains."""
    lon_kp, lon_ki, lat_kp, lat_ki, lat_kd = (float(v) for v in x[:len(SEARCH_BOX)])
    return {"longitudinal": PIDGains(lon_kp, lon_ki, 0.0), "lateral": PIDGains(lat_kp, lat_ki, lat_kd)}


def tracker_params_from_vector(tracker: str, x: Sequence[float],
                               base: Mapping[str, Any]) -> dict[str, Any]:
    """The tracker's parameters: `base` with the searched ones (TRACKER_BOX[tracker]) from x."""
    out = dict(base)
    for (name, _, _), v in zip(TRACKER_BOX.get(tracker, ()), x[len(SEARCH_BOX):], strict=True):
        out[name] = float(v)
    return out


def run_cost(metrics: Mapping[str, Any], route_length_m: float) -> float:
    """The cost of one run's metrics (closed_loop_metrics): a failure costs FAIL_COST plus FAIL_COST x
    the share of the route left; a completed run the sum of its COST_SCALES-normalised terms."""
    if not metrics["completed"]:
        left = 1.0 - min(max(float(metrics["distance_m"]) / max(route_length_m, 1e-9), 0.0), 1.0)
        return FAIL_COST * (1.0 + left)
    return float(sum(float(metrics[k]) / s for k, s in COST_SCALES.items()))


@dataclass(frozen=True)
class TunedGains:
    """The search's result: gains ({"longitudinal", "lateral"} PIDGains), the tracker's parameters (the
    searched ones included), its cost (sum over the training routes), the tracker, seed, budget, the
    number of candidates driven and the wall time."""

    gains: dict[str, PIDGains]
    tracker_params: dict[str, Any]
    cost: float
    tracker: str
    seed: int
    budget: int
    n_evaluated: int
    wall_s: float
    history: list[float] = field(default_factory=list)

    def __getitem__(self, key: str) -> PIDGains:  # so PIDPedals(tuned) reads it like a gains mapping
        return self.gains[key]

    def __contains__(self, key: object) -> bool:
        return key in self.gains

    def as_metrics(self, prefix: str) -> dict[str, float]:
        """Flat keys `<prefix>.<longitudinal|lateral>.<kp|ki|kd>`, `<prefix>.tracker.<name>` (the searched
        tracker parameters) and `<prefix>.search.<cost|seed|budget|n_evaluated>` for the report (not the
        wall time: the stage's metrics are deterministic)."""
        out = {f"{prefix}.{loop}.{k}": float(getattr(g, k)) for loop, g in self.gains.items()
               for k in ("kp", "ki", "kd")}
        out |= {f"{prefix}.tracker.{name}": float(self.tracker_params[name])
                for name, _, _ in TRACKER_BOX.get(self.tracker, ())}
        out |= {f"{prefix}.search.{k}": float(getattr(self, k))
                for k in ("cost", "seed", "budget", "n_evaluated")}
        return out


class _Search:
    """One tracker's seeded search (module docstring), asked for candidates in batches: first the centre
    and the random half together (they do not depend on any cost), then one local step at a time (each
    perturbs the best so far). The same candidates, in the same order, as asking one at a time."""

    def __init__(self, seed: int, budget: int, box: Sequence[tuple[str, float, float]]):
        self._rng = np.random.default_rng([int(seed), 0x7E5E])
        self._lo = np.log([b[1] for b in box])
        self._hi = np.log([b[2] for b in box])
        self._budget = int(budget)
        self._n_random = max(self._budget // 2, 1)
        self.best_x, self.best_cost = 0.5 * (self._lo + self._hi), math.inf
        self.history: list[float] = []
        self.xs: list[np.ndarray] = []  # every candidate asked for, log space

    def ask(self) -> list[np.ndarray]:
        """The next batch of candidates (gain space), [] when the budget is spent."""
        i = len(self.xs)
        if i >= self._budget:
            return []
        if i == 0:
            batch = [0.5 * (self._lo + self._hi)]
            batch += [self._rng.uniform(self._lo, self._hi) for _ in range(1, self._n_random)]
        else:
            batch = [np.clip(self.best_x + self._rng.normal(0.0, LOCAL_SIGMA, len(self._lo)),
                             self._lo, self._hi)]
        self.xs += batch
        return [np.exp(x) for x in batch]

    def tell(self, costs: Sequence[float]) -> None:
        """The costs of the last batch, in its order (lowest wins; ties: the earlier candidate)."""
        start = len(self.history)
        for x, c in zip(self.xs[start:], costs, strict=True):
            self.history.append(float(c))
            if c < self.best_cost:
                self.best_x, self.best_cost = x, float(c)


def gains_to_json(tuned: Mapping[str, TunedGains]) -> str:
    """{tracker: TunedGains} as the gains file closed_loop@ reads (data/pid_gains/<dataset>.json): sorted
    keys, every float exact (JSON keeps repr), no wall time, so the same search gives the same bytes."""
    import json

    def one(g: TunedGains) -> dict[str, Any]:
        return {"tracker": g.tracker, "seed": g.seed, "budget": g.budget, "n_evaluated": g.n_evaluated,
                "cost": g.cost, "history": list(g.history),
                "gains": {loop: {"kp": pg.kp, "ki": pg.ki, "kd": pg.kd} for loop, pg in g.gains.items()},
                "tracker_params": dict(g.tracker_params)}

    return json.dumps({trk: one(g) for trk, g in tuned.items()}, indent=1, sort_keys=True) + "\n"


def gains_from_json(text: str, where: str = "gains file") -> dict[str, TunedGains]:
    """gains_to_json's text back as {tracker: TunedGains} (wall_s 0: the file does not keep it)."""
    import json

    try:
        doc = json.loads(text)
        return {trk: TunedGains(gains={loop: PIDGains(float(v["kp"]), float(v["ki"]), float(v["kd"]))
                                       for loop, v in g["gains"].items()},
                                tracker_params=dict(g["tracker_params"]), cost=float(g["cost"]),
                                tracker=str(g["tracker"]), seed=int(g["seed"]), budget=int(g["budget"]),
                                n_evaluated=int(g["n_evaluated"]), wall_s=0.0,
                                history=[float(c) for c in g["history"]])
                for trk, g in doc.items()}
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{where}: not a PID gains file of closed_loop_gains@ ({exc!r})") from exc


def _cost_on_routes(train_routes: Sequence[Any], tracker: str, x: np.ndarray, *,
                    tracker_params: Mapping[str, Any], drive: Callable[..., Any], deadband: float,
                    max_time_s: float | None) -> float:
    """One candidate's summed run_cost over the training routes (a failure ends it: the other routes
    cannot make it a winner, so each counts as two failures)."""
    from pipeline.control.pairs import make_tracker
    from pipeline.control.pedals import PIDPedals, column_torque_feedforward
    from pipeline.evaluate.closed_loop_metrics import closed_loop_metrics

    gains = gains_from_vector(x)
    tparams = tracker_params_from_vector(tracker, x, tracker_params)
    cost = 0.0
    for route in train_routes:
        ff = column_torque_feedforward(route.vehicle, route.scale.to_physical(0.0, 0.0, 1.0)[2])
        res = drive(route, tracker=make_tracker(tracker, route.geometry, tparams),
                    controller=PIDPedals(gains, deadband=deadband, feedforward=ff),
                    max_time_s=max_time_s, name=f"tune.{tracker}")
        c = run_cost(closed_loop_metrics(res, route), route.length_m)
        cost += c
        if c >= FAIL_COST:
            cost += FAIL_COST * 2.0 * (len(train_routes) - 1)
            break
    return cost


def tune_closed_loop_many(train_routes: Sequence[Any], *, trackers: Mapping[str, Mapping[str, Any]],
                          drive: Callable[..., Any], seed: int = 0, budget: int = 12,
                          deadband: float = 0.02, max_time_s: float | None = None,
                          workers: int | None = 1) -> dict[str, TunedGains]:
    """tune_closed_loop for several trackers ({tracker: its base parameters}) at once: each round's
    candidates of every tracker (the first round: the centre and the random half of each) are driven
    `workers` processes at a time (pipeline.core.fork_pool; None: every CPU). Each tracker's result equals
    its own tune_closed_loop, for any worker count."""
    from pipeline.core.fork_pool import fork_map

    if not train_routes:
        raise ValueError("tune_closed_loop needs at least one training route")
    if budget < 1:
        raise ValueError(f"budget must be >= 1, got {budget}")
    t0 = time.perf_counter()
    searches = {trk: _Search(seed, budget, SEARCH_BOX + TRACKER_BOX.get(trk, ())) for trk in trackers}

    def cost(job: tuple[str, np.ndarray]) -> float:
        trk, x = job
        return _cost_on_routes(train_routes, trk, x, tracker_params=trackers[trk], drive=drive,
                               deadband=deadband, max_time_s=max_time_s)

    while True:
        batches = {trk: s.ask() for trk, s in searches.items()}
        jobs = [(trk, x) for trk, xs in batches.items() for x in xs]
        if not jobs:
            break
        costs = iter(fork_map(cost, jobs, workers))
        for trk, xs in batches.items():
            searches[trk].tell([next(costs) for _ in xs])
    wall = time.perf_counter() - t0
    out = {}
    for trk, s in searches.items():
        best = np.exp(s.best_x)
        out[trk] = TunedGains(gains=gains_from_vector(best),
                              tracker_params=tracker_params_from_vector(trk, best, trackers[trk]),
                              cost=float(s.best_cost), tracker=trk, seed=int(seed), budget=int(budget),
                              n_evaluated=len(s.history), wall_s=wall, history=list(s.history))
    return out


def tune_closed_loop(train_routes: Sequence[Any], *, tracker: str, tracker_params: Mapping[str, Any],
                     drive: Callable[..., Any], seed: int = 0, budget: int = 12, deadband: float = 0.02,
                     max_time_s: float | None = None) -> TunedGains:
    """Search PIDPedals gains (and the TRACKER_BOX parameters) behind `tracker` ("pp" / "mpc", built by
    pairs.make_tracker with tracker_params) on the TRAINING routes (pipeline.evaluate.closed_loop.Route);
    lowest summed run_cost wins (ties: the earlier candidate). max_time_s: each tuning run's cap (None:
    drive_closed_loop's default, 1.25 x the human's time to the completion point + 10 s). `drive`: the
    closed loop itself (pipeline.evaluate.closed_loop.drive_closed_loop, passed in: that module calls this
    one, so importing it back would be a cycle)."""
    return tune_closed_loop_many(train_routes, trackers={tracker: tracker_params}, drive=drive, seed=seed,
                                 budget=budget, deadband=deadband, max_time_s=max_time_s)[tracker]
