"""The default data's routes (params.yaml `simulate:`, the smoke profile): curvy test routes with stops,
inside the training distribution.

Each drive of params.yaml is simulated as the simulate stage does it (same road, car, style, seed and
duration). The route properties are then measured from the road's sampled centre line itself (chord
headings, their differences over arc length) over the stretch the car actually drove (the nearest
centre-line samples of the car's recorded x/y), never from the generator's curvature array, its section
list or the simulator's summary numbers:

- every test route bends both ways, with curvature >= 0.02 1/m, turns >= 3 rad in all (sum of |heading
  change|) and has a stop line at which the car stands still;
- over each test drive the steering-wheel angle std is >= 0.15 rad and the car stands still (< 0.1 m/s)
  at most 30% of the time; the driver keeps the lane (offset well under half a lane) and serves every stop;
- the training drives of each dataset cover the test drives: the same road scenario (other roads), every
  posted limit the test passes, speeds at least as high, bends at least as tight.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

from pipeline.sim.road import generate_road
from pipeline.sim.simulate import simulate_drive
from pipeline.sim.vehicle import VehicleParams
from pipeline.vehicle.signal_map import load_vehicle, vehicle_map_path

ROOT = Path(__file__).resolve().parents[1]
SIM = yaml.safe_load((ROOT / "params.yaml").read_text())["simulate"]
DATASETS = {"kia": SIM["kia_vehicle"], "udacity": SIM["udacity_vehicle"]}


def _is_test(name: str) -> bool:
    return name.startswith("test_")


def _constants(dataset: str) -> dict:
    folder = ROOT / DATASETS[dataset]
    if dataset == "kia":
        return load_vehicle(folder).constants
    return yaml.safe_load(vehicle_map_path(folder).read_text())["constants"]


class Route:
    """One simulated drive and the geometry of the road stretch it covered, measured from x/y samples."""

    def __init__(self, dataset: str, name: str, spec: dict) -> None:
        self.dataset, self.name, self.spec = dataset, name, spec
        road = generate_road(spec["scenario"], seed=spec.get("road_seed"), length_m=spec.get("length_m"))
        params = VehicleParams.from_dict(_constants(dataset), ignore_unknown=True)
        self.sim = simulate_drive(road, params, spec.get("style", "normal"), duration_s=spec["duration_s"],
                                  dt_s=SIM["dt_s"], seed=spec["seed"])
        self.road = road
        t = self.sim.truth
        self.speed = t["speed_mps"].to_numpy()
        self.steer = t["steering_wheel_angle_rad"].to_numpy()
        xy = np.column_stack([t["x_m"].to_numpy(), t["y_m"].to_numpy()])
        centre = np.column_stack([road.x_m, road.y_m])
        dist, idx = cKDTree(centre).query(xy)
        self.offset_m = dist  # CG to the nearest centre-line sample (>= |lateral error|)
        self.sample = idx  # nearest centre-line sample of each recorded step
        # the covered stretch of centre line, from where the car starts to the farthest sample it reached
        lo, hi = int(idx[0]), int(idx.max())
        x, y = road.x_m[lo:hi + 1], road.y_m[lo:hi + 1]
        chord = np.hypot(np.diff(x), np.diff(y))
        heading = np.unwrap(np.arctan2(np.diff(y), np.diff(x)))
        self.dheading = np.diff(heading)  # heading change between consecutive chords (+ = left)
        self.curvature = self.dheading / (0.5 * (chord[1:] + chord[:-1]))
        self.limits_kmh = set(np.round(road.speed_limit_mps[lo:hi + 1] * 3.6, 6))
        stops = zip(road.stop_s_m, road.stop_duration_s, strict=True)
        self.stop_lines = [(float(s), float(d)) for s, d in stops if road.s_m[lo] < s < road.s_m[hi]]

    @property
    def heading_change_rad(self) -> float:
        """Total heading change of the covered centre line, sum of |change| (left and right turns add up)."""
        return float(np.abs(self.dheading).sum())

    def standing_before(self, s_line: float) -> float:
        """Seconds the car stood still (< 0.1 m/s) within 15 m before the stop line at arc length s_line."""
        s = self.road.s_m[self.sample]
        here = (s > s_line - 15.0) & (s <= s_line) & (self.speed < 0.1)
        return float(here.sum() * SIM["dt_s"])


@pytest.fixture(scope="module")
def routes() -> dict[str, dict[str, Route]]:
    return {ds: {name: Route(ds, name, spec) for name, spec in SIM[ds].items()} for ds in DATASETS}


def _pairs(kind: str):
    return [(ds, name) for ds in DATASETS for name in SIM[ds] if _is_test(name) == (kind == "test")]


def test_params_split_by_drive_with_train_and_test_drives_on_other_roads_of_one_scenario() -> None:
    for ds in DATASETS:
        train = {n: s for n, s in SIM[ds].items() if not _is_test(n)}
        test = {n: s for n, s in SIM[ds].items() if _is_test(n)}
        assert train and test
        # every scenario a test drive uses is one the training drives use
        assert {s["scenario"] for s in test.values()} <= {s["scenario"] for s in train.values()}
        roads = [(s["scenario"], s.get("road_seed")) for s in SIM[ds].values()]
        assert all(seed is not None for _, seed in roads) and len(set(roads)) == len(roads)  # own road each


@pytest.mark.parametrize(("dataset", "name"), _pairs("test"))
def test_test_routes_bend_both_ways_turn_and_stop(routes, dataset: str, name: str) -> None:
    r = routes[dataset][name]
    k = r.curvature
    assert np.max(np.abs(k)) >= 0.02
    assert k.max() >= 0.02 and -k.min() >= 0.02  # a bend of radius <= 50 m each way
    # and real bends each way, not a wiggle: at least 30 degrees of left turning and of right turning
    assert r.dheading[r.dheading > 0].sum() >= math.radians(30.0)
    assert -r.dheading[r.dheading < 0].sum() >= math.radians(30.0)
    assert r.heading_change_rad >= 3.0
    # at least one stop line on the way, and the car stands still before each one it reached
    assert len(r.stop_lines) >= 1
    for s_line, wait in r.stop_lines:
        assert r.standing_before(s_line) >= min(wait, 1.0)


@pytest.mark.parametrize(("dataset", "name"), _pairs("test"))
def test_test_drives_steer_and_mostly_move(routes, dataset: str, name: str) -> None:
    r = routes[dataset][name]
    assert np.std(r.steer) >= 0.15  # the zero-steering predictor is far from perfect
    assert np.mean(r.speed < 0.1) <= 0.30


@pytest.mark.parametrize(("dataset", "name"), _pairs("test") + _pairs("train"))
def test_the_simulated_human_drives_every_route_in_its_lane(routes, dataset: str, name: str) -> None:
    r = routes[dataset][name]
    half_lane = 0.5 * float(r.road.lane_width_m.min())
    assert r.offset_m.max() < 0.4 * half_lane  # well inside the lane (nearest sample: at most 0.25 m along)
    assert r.sim.meta["stops_missed"] == 0
    # it drives on for the whole drive (no stall): most of the time it moves, and it covers ground
    assert np.mean(r.speed > 1.0) >= 0.6
    assert r.road.s_m[r.sample.max()] - r.road.s_m[r.sample[0]] >= 4.0 * r.spec["duration_s"]


@pytest.mark.parametrize("dataset", list(DATASETS))
def test_training_drives_cover_the_test_drives(routes, dataset: str) -> None:
    train = [r for n, r in routes[dataset].items() if not _is_test(n)]
    test = [r for n, r in routes[dataset].items() if _is_test(n)]
    train_limits = set().union(*(r.limits_kmh for r in train))
    v_train = max(r.speed.max() for r in train)
    k_train = max(np.abs(r.curvature).max() for r in train)
    for r in test:
        assert r.limits_kmh <= train_limits  # every posted limit of the test route is driven in training
        assert r.speed.max() <= v_train  # no test row is faster than every training row
        assert np.abs(r.curvature).max() <= k_train  # no test bend is tighter than every training bend
        lo, hi = np.percentile(r.speed[r.speed > 0.1], [5, 95])
        assert min(rt.speed.min() for rt in train) <= lo and hi <= v_train
    # the training drives turn both ways and stop too (the same kind of road, other roads)
    for r in train:
        assert r.curvature.max() >= 0.02 and -r.curvature.min() >= 0.02
        assert r.heading_change_rad >= 3.0 and len(r.stop_lines) >= 1
