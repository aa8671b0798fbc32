"""Procedural roads for the simulated drives: curvature-continuous centre lines with limits and stops.

A road is built in curvature space from straights, clothoid transitions (curvature linear in arc
length), constant-radius arcs and S-bends (two opposite arcs joined by a reverse clothoid), then
integrated exactly to heading and numerically to x/y. The centre line is the centre of the ego lane.

Frame: local ENU plane, x east, y north, metres; heading in radians counter-clockwise from +x.
Headings are kept inside +-max_heading_deg (< 90 deg) by construction, so x grows strictly along the
road: the centre line is the graph of a function y(x) and can never cross itself.
Signs: lateral error is positive when the point lies LEFT of the centre line (ISO 8855, y left);
heading error is vehicle yaw minus road heading, wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

SAMPLE_SPACING_M = 0.5


@dataclass(frozen=True)
class ScenarioConfig:
    """Generator settings of one driving scenario (ranges are sampled uniformly unless noted)."""

    name: str
    seed: int  # default road seed of the scenario
    length_m: float  # default road length
    straight_m: tuple[float, float]  # length of a straight
    radius_m: tuple[float, float]  # arc radius, sampled log-uniformly
    turn_deg: tuple[float, float]  # heading change of a single curve
    transition_per_radius: tuple[float, float]  # clothoid length / radius
    transition_m: tuple[float, float]  # clamp of the clothoid length
    p_curve: float  # probability that the next element is a single curve
    p_sbend: float  # probability that it is an S-bend (else a straight)
    speed_limits_kmh: tuple[float, ...]  # posted limits a section can take
    p_limit_change: float  # probability the limit changes at an element boundary
    lane_width_m: tuple[float, ...]  # lane widths a section can take
    stop_spacing_m: float  # mean distance between stops (exponential, floored at 120 m)
    p_stop_sign: float  # share of stops that are stop signs (short stop); the rest are traffic lights
    light_stop_s: tuple[float, float]  # red-light waiting time
    sign_stop_s: tuple[float, float]  # stop-sign waiting time
    max_heading_deg: float = 75.0
    p_alternate: float | None = None  # chance that a curve turns against the previous one (None: side 50/50)
    start_straight_m: float = 60.0
    end_straight_m: float = 80.0


SCENARIOS: dict[str, ScenarioConfig] = {
    # Urban campus: tight corners, short straights, low limits, frequent lights and stop signs.
    "train": ScenarioConfig(
        name="train", seed=1001, length_m=9000.0,
        straight_m=(25.0, 180.0), radius_m=(12.0, 120.0), turn_deg=(20.0, 100.0),
        transition_per_radius=(0.4, 0.9), transition_m=(6.0, 40.0),
        p_curve=0.45, p_sbend=0.2, speed_limits_kmh=(30.0, 40.0, 50.0), p_limit_change=0.35,
        lane_width_m=(3.0, 3.25, 3.5), stop_spacing_m=380.0, p_stop_sign=0.4,
        light_stop_s=(8.0, 35.0), sign_stop_s=(1.5, 4.0),
    ),
    # Suburban mix: sweeping curves, long straights, higher limits, sparse lights.
    "test": ScenarioConfig(
        name="test", seed=2002, length_m=4500.0,
        straight_m=(80.0, 450.0), radius_m=(45.0, 450.0), turn_deg=(10.0, 80.0),
        transition_per_radius=(0.25, 0.6), transition_m=(15.0, 90.0),
        p_curve=0.4, p_sbend=0.25, speed_limits_kmh=(50.0, 60.0, 70.0), p_limit_change=0.3,
        lane_width_m=(3.5, 3.75), stop_spacing_m=900.0, p_stop_sign=0.2,
        light_stop_s=(10.0, 40.0), sign_stop_s=(1.5, 4.0),
    ),
    # Mixed town: urban corners and suburban sweepers on one road, 30-60 km/h, stops every few hundred
    # metres with short waits, curves mostly turning against the previous one (so a drive of a minute or
    # two bends both ways). The default data's training AND test drives all use it, each on its own road
    # seed, so the test drives lie inside the training distribution (roads, speeds, stops) and the split
    # stays by drive.
    "mixed": ScenarioConfig(
        name="mixed", seed=3003, length_m=6000.0,
        straight_m=(20.0, 110.0), radius_m=(14.0, 120.0), turn_deg=(25.0, 95.0),
        transition_per_radius=(0.3, 0.8), transition_m=(8.0, 60.0),
        p_curve=0.5, p_sbend=0.3, speed_limits_kmh=(30.0, 40.0, 50.0, 60.0), p_limit_change=0.4,
        lane_width_m=(3.25, 3.5, 3.75), stop_spacing_m=300.0, p_stop_sign=0.5,
        light_stop_s=(6.0, 20.0), sign_stop_s=(1.5, 4.0), p_alternate=0.75,
    ),
}


@dataclass(frozen=True, eq=False)
class Road:
    """A sampled road centre line (every `ds_m` metres of arc length) with limits, widths and stops.

    Arrays share one length N. `stop_s_m[i]` is the arc length of a stop line, `stop_duration_s[i]`
    how long a driver waits there, `stop_kind[i]` 'light' or 'sign'. `sections` lists the generator's
    elements as (kind, s_start_m, s_end_m, radius_m or inf) for documentation and plotting.
    """

    scenario: str
    seed: int
    ds_m: float
    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray
    speed_limit_mps: np.ndarray
    lane_width_m: np.ndarray
    stop_s_m: np.ndarray
    stop_duration_s: np.ndarray
    stop_kind: tuple[str, ...]
    sections: tuple[tuple[str, float, float, float], ...] = ()
    _tree: list = field(default_factory=list, repr=False)  # lazily built KD-tree cache

    @property
    def length_m(self) -> float:
        """Arc length of the whole road."""
        return float(self.s_m[-1])

    def at(self, s_m: np.ndarray | float) -> dict[str, np.ndarray]:
        """Centre-line point(s) at arc length(s) s (clamped to the road): x, y, heading, curvature."""
        s = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, self.length_m)
        return {
            "x_m": np.interp(s, self.s_m, self.x_m),
            "y_m": np.interp(s, self.s_m, self.y_m),
            "heading_rad": np.interp(s, self.s_m, self.heading_rad),
            "curvature_1pm": np.interp(s, self.s_m, self.curvature_1pm),
        }

    def lookahead(self, s_m: np.ndarray | float,
                  distance_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """The centre-line point `distance_m` of arc length ahead of s (clamped at the road's end)."""
        p = self.at(np.asarray(s_m, dtype=np.float64) + np.asarray(distance_m, dtype=np.float64))
        return p["x_m"], p["y_m"]

    def project(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> dict[str, np.ndarray]:
        """Nearest centre-line point of each (x, y): arc length s, lateral error (+ left) and road heading.

        Vectorised: a KD-tree finds the nearest sample, then the point is projected onto the two
        adjacent chords and the closer projection wins.
        """
        x = np.atleast_1d(np.asarray(x_m, dtype=np.float64))
        y = np.atleast_1d(np.asarray(y_m, dtype=np.float64))
        if not self._tree:
            from scipy.spatial import cKDTree  # here: scipy.spatial is ~0.2 s of imports

            self._tree.append(cKDTree(np.column_stack([self.x_m, self.y_m])))
        _, idx = self._tree[0].query(np.column_stack([x, y]))
        n = len(self.s_m)
        best_s = np.zeros_like(x)
        best_d2 = np.full_like(x, np.inf)
        best_e = np.zeros_like(x)
        for i0 in (np.clip(idx - 1, 0, n - 2), np.clip(idx, 0, n - 2)):
            x0, y0 = self.x_m[i0], self.y_m[i0]
            dx, dy = self.x_m[i0 + 1] - x0, self.y_m[i0 + 1] - y0
            seg2 = dx * dx + dy * dy
            u = np.clip(((x - x0) * dx + (y - y0) * dy) / seg2, 0.0, 1.0)
            px, py = x0 + u * dx, y0 + u * dy
            d2 = (x - px) ** 2 + (y - py) ** 2
            cross = (dx * (y - y0) - dy * (x - x0)) / np.sqrt(seg2)
            better = d2 < best_d2
            best_d2 = np.where(better, d2, best_d2)
            best_s = np.where(better, self.s_m[i0] + u * (self.s_m[i0 + 1] - self.s_m[i0]), best_s)
            best_e = np.where(better, cross, best_e)
        return {
            "s_m": best_s,
            "lateral_error_m": best_e,
            "heading_rad": np.interp(best_s, self.s_m, self.heading_rad),
        }

    def lateral_error(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Signed distance of (x, y) from the centre line, positive to the left of the travel direction."""
        return self.project(x_m, y_m)["lateral_error_m"]

    def heading_error(
        self, x_m: np.ndarray | float, y_m: np.ndarray | float, yaw_rad: np.ndarray | float
    ) -> np.ndarray:
        """Yaw minus the road heading at the nearest centre-line point, wrapped to (-pi, pi]."""
        return wrap_angle(np.asarray(yaw_rad, dtype=np.float64) - self.project(x_m, y_m)["heading_rad"])


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angle(s) to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)


class RoadTracker:
    """Scalar, incremental projection of a moving pose onto a road, for the simulation loop.

    Keeps the index of the chord last used and walks forward/backward from it, so each call costs
    O(1) plain-float work as long as the pose moves less than a few samples per call.
    """

    __slots__ = ("_x", "_y", "_h", "_k", "_n", "_ds", "i")

    def __init__(self, road: Road, s0_m: float = 0.0) -> None:
        self._x = road.x_m.tolist()
        self._y = road.y_m.tolist()
        self._h = road.heading_rad.tolist()
        self._k = road.curvature_1pm.tolist()
        self._n = len(self._x)
        self._ds = road.ds_m
        self.i = min(max(int(s0_m / road.ds_m), 0), self._n - 2)

    def project(self, x: float, y: float) -> tuple[float, float, float, float]:
        """(s, lateral error + left, road heading, road curvature) of the pose's nearest centre-line point."""
        xs, ys, n = self._x, self._y, self._n
        i = self.i
        for _ in range(1000):
            x0, y0 = xs[i], ys[i]
            dx, dy = xs[i + 1] - x0, ys[i + 1] - y0
            u = ((x - x0) * dx + (y - y0) * dy) / (dx * dx + dy * dy)
            if u > 1.0 and i < n - 2:
                i += 1
            elif u < 0.0 and i > 0:
                i -= 1
            else:
                break
        self.i = i
        u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
        seg = math.sqrt(dx * dx + dy * dy)
        e = (dx * (y - y0) - dy * (x - x0)) / seg
        h = self._h[i] + u * (self._h[i + 1] - self._h[i])
        k = self._k[i] + u * (self._k[i + 1] - self._k[i])
        return (i + u) * self._ds, e, h, k

    def point(self, s: float) -> tuple[float, float]:
        """Centre-line (x, y) at arc length s (linear between samples, clamped to the road)."""
        f = s / self._ds
        if f <= 0.0:
            return self._x[0], self._y[0]
        j = int(f)
        if j >= self._n - 1:
            return self._x[-1], self._y[-1]
        u = f - j
        return self._x[j] + u * (self._x[j + 1] - self._x[j]), self._y[j] + u * (self._y[j + 1] - self._y[j])


# ----------------------------------------------------------------------------------------------------
# generation


def scenario_config(scenario: str) -> ScenarioConfig:
    """The generator settings of a named scenario ('train' urban campus, 'test' suburban, 'mixed' both)."""
    try:
        return SCENARIOS[scenario]
    except KeyError:
        raise ValueError(f"unknown road scenario {scenario!r}; expected one of {sorted(SCENARIOS)}") from None


def _curve_pieces(
    rng: np.random.Generator, cfg: ScenarioConfig, sign: float, turn: float, radius: float
) -> list[tuple[float, float, float]]:
    """Clothoid-in, arc, clothoid-out pieces (length, k_start, k_end) turning `turn` rad to `sign` side."""
    k = sign / radius
    lt = float(np.clip(rng.uniform(*cfg.transition_per_radius) * radius, *cfg.transition_m))
    lt = min(lt, turn * radius)  # two half-transitions already turn k*lt
    arc = turn * radius - lt
    return [(lt, 0.0, k), (arc, k, k), (lt, k, 0.0)]


def _heading_change(pieces: list[tuple[float, float, float]]) -> float:
    return float(sum(length * 0.5 * (k0 + k1) for length, k0, k1 in pieces))


def generate_road(
    scenario: str = "train",
    *,
    seed: int | None = None,
    length_m: float | None = None,
    ds_m: float = SAMPLE_SPACING_M,
    config: ScenarioConfig | None = None,
) -> Road:
    """Generate a road of one scenario; `seed` picks another drive of the same kind (default: the scenario's).

    Deterministic: the same (scenario, seed, length) always yields the same arrays.
    """
    cfg = config if config is not None else scenario_config(scenario)
    if seed is None:
        seed = cfg.seed
    total = float(cfg.length_m if length_m is None else length_m)
    if total < cfg.start_straight_m + cfg.end_straight_m + 50.0:
        raise ValueError(f"road length {total} m too short for scenario {cfg.name!r}")
    if not 0.05 <= ds_m <= 2.0:
        raise ValueError(f"sample spacing {ds_m} m outside [0.05, 2.0]")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x0AD]))
    hmax = math.radians(cfg.max_heading_deg)

    pieces: list[tuple[float, float, float]] = []  # (length, k0, k1), curvature linear inside
    elements: list[tuple[str, float, float, float]] = []  # kind, s0, s1, radius
    s = 0.0
    heading = 0.0

    def add(kind: str, new: list[tuple[float, float, float]], radius: float) -> None:
        nonlocal s, heading
        new = [p for p in new if p[0] > 1e-9]
        length = sum(p[0] for p in new)
        pieces.extend(new)
        elements.append((kind, s, s + length, radius))
        s += length
        heading += _heading_change(new)

    last_sign = 1.0  # side of the last curve (an S-bend's exit)

    def side(u: float) -> float:
        """The side (+1 left, -1 right) the next curve turns to, from one uniform draw."""
        if cfg.p_alternate is None:
            return 1.0 if u < 0.5 else -1.0
        return -last_sign if u < cfg.p_alternate else last_sign

    add("straight", [(cfg.start_straight_m, 0.0, 0.0)], math.inf)
    last_kind = "straight"
    while s < total - cfg.end_straight_m:
        u = rng.uniform()
        if last_kind != "straight" and u < 0.7:
            kind = "straight"  # curves are mostly separated by straights
        elif u < cfg.p_curve:
            kind = "curve"
        elif u < cfg.p_curve + cfg.p_sbend:
            kind = "s_bend"
        else:
            kind = "straight"
        if kind == "straight":
            add("straight", [(rng.uniform(*cfg.straight_m), 0.0, 0.0)], math.inf)
        elif kind == "curve":
            radius = math.exp(rng.uniform(math.log(cfg.radius_m[0]), math.log(cfg.radius_m[1])))
            turn = math.radians(rng.uniform(*cfg.turn_deg))
            sign = side(rng.uniform())
            if abs(heading + sign * turn) > hmax:  # turn the other way (or less) to stay inside the band
                sign = -sign
            if abs(heading + sign * turn) > hmax:
                turn = hmax - sign * heading
            if turn < math.radians(5.0):
                continue
            add("curve", _curve_pieces(rng, cfg, sign, turn, radius), radius)
            last_sign = sign
        else:
            r1 = math.exp(rng.uniform(math.log(cfg.radius_m[0] * 1.5), math.log(cfg.radius_m[1])))
            r2 = r1 * rng.uniform(0.8, 1.25)
            turn1 = math.radians(rng.uniform(15.0, 45.0))
            sign = side(rng.uniform())
            if abs(heading + sign * turn1) > hmax:
                sign = -sign
            if abs(heading + sign * turn1) > hmax:
                continue
            turn2 = turn1 * rng.uniform(0.8, 1.2)
            if abs(heading + sign * (turn1 - turn2)) > hmax:
                turn2 = turn1
            (lt1, _, k1), (arc1, _, _), _ = _curve_pieces(rng, cfg, sign, turn1, r1)
            _, (arc2, _, k2), (lt2, _, _) = _curve_pieces(rng, cfg, -sign, turn2, r2)
            # one reverse clothoid k1 -> k2 joins the arcs; its zero crossing is the inflection point, and
            # the arc lengths are re-solved so that each half turns exactly its target angle
            lrev = 0.5 * (lt1 + lt2)
            f = k1 / (k1 - k2)
            arc1 = max((sign * turn1 - 0.5 * k1 * (lt1 + f * lrev)) / k1, 0.0)
            arc2 = max((-sign * turn2 - 0.5 * k2 * ((1.0 - f) * lrev + lt2)) / k2, 0.0)
            pcs = [(lt1, 0.0, k1), (arc1, k1, k1), (lrev, k1, k2), (arc2, k2, k2), (lt2, k2, 0.0)]
            add("s_bend", pcs, min(r1, r2))
            last_sign = -sign
        last_kind = kind
    add("straight", [(max(total - s, cfg.end_straight_m), 0.0, 0.0)], math.inf)
    road_len = s

    # curvature knots -> samples; heading integrated exactly (curvature is piecewise linear)
    lengths = np.array([p[0] for p in pieces])
    k0 = np.array([p[1] for p in pieces])
    k1 = np.array([p[2] for p in pieces])
    s_start = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    h_start = np.concatenate([[0.0], np.cumsum(lengths * 0.5 * (k0 + k1))[:-1]])

    def sample(sq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        j = np.clip(np.searchsorted(s_start, sq, side="right") - 1, 0, len(pieces) - 1)
        u = sq - s_start[j]
        slope = (k1[j] - k0[j]) / lengths[j]
        return h_start[j] + k0[j] * u + 0.5 * slope * u * u, k0[j] + slope * u

    n = int(math.floor(road_len / ds_m)) + 1
    s_m = np.arange(n, dtype=np.float64) * ds_m
    sub = 8  # position from the heading integrated on an 8x finer grid (error ~ (k ds/8)^2 ds)
    s_fine = np.arange((n - 1) * sub + 1, dtype=np.float64) * (ds_m / sub)
    h_fine, _ = sample(s_fine)
    c, sn = np.cos(h_fine), np.sin(h_fine)
    step = ds_m / sub
    x_fine = np.concatenate([[0.0], np.cumsum(0.5 * (c[1:] + c[:-1]) * step)])
    y_fine = np.concatenate([[0.0], np.cumsum(0.5 * (sn[1:] + sn[:-1]) * step)])
    heading, curvature = sample(s_m)
    x_m, y_m = x_fine[::sub].copy(), y_fine[::sub].copy()

    # sections: posted limit and lane width change only at element boundaries
    limits = np.empty(len(elements))
    widths = np.empty(len(elements))
    lim = float(rng.choice(cfg.speed_limits_kmh))
    wid = float(rng.choice(cfg.lane_width_m))
    for e in range(len(elements)):
        if e > 0 and rng.uniform() < cfg.p_limit_change:
            lim = float(rng.choice(cfg.speed_limits_kmh))
            wid = float(rng.choice(cfg.lane_width_m))
        limits[e], widths[e] = lim / 3.6, wid
    el_start = np.array([el[1] for el in elements])
    el_idx = np.clip(np.searchsorted(el_start, s_m, side="right") - 1, 0, len(elements) - 1)

    # stops: near the end of a long-enough straight (before the next bend / junction), spaced out
    stop_s: list[float] = []
    stop_dur: list[float] = []
    stop_kind: list[str] = []
    next_gap = max(120.0, rng.exponential(cfg.stop_spacing_m))
    last_stop = 0.0
    for kind, a, b, _ in elements[1:-1]:
        if kind != "straight" or b - a < 40.0:
            continue
        pos = b - rng.uniform(6.0, 15.0)
        if pos - last_stop >= next_gap:
            is_sign = rng.uniform() < cfg.p_stop_sign
            stop_s.append(pos)
            stop_kind.append("sign" if is_sign else "light")
            stop_dur.append(float(rng.uniform(*(cfg.sign_stop_s if is_sign else cfg.light_stop_s))))
            last_stop = pos
            next_gap = max(120.0, rng.exponential(cfg.stop_spacing_m))

    return Road(
        scenario=cfg.name,
        seed=int(seed),
        ds_m=float(ds_m),
        s_m=s_m,
        x_m=x_m,
        y_m=y_m,
        heading_rad=heading,
        curvature_1pm=curvature,
        speed_limit_mps=limits[el_idx],
        lane_width_m=widths[el_idx],
        stop_s_m=np.array(stop_s, dtype=np.float64),
        stop_duration_s=np.array(stop_dur, dtype=np.float64),
        stop_kind=tuple(stop_kind),
        sections=tuple(elements),
    )


def with_stops(road: Road, stop_s_m: np.ndarray, stop_duration_s: np.ndarray, kind: str = "light") -> Road:
    """A copy of `road` with its stops replaced (e.g. none, for steady-speed experiments)."""
    s = np.asarray(stop_s_m, dtype=np.float64)
    d = np.asarray(stop_duration_s, dtype=np.float64)
    if s.shape != d.shape or np.any(np.diff(s) <= 0) or np.any((s < 0) | (s > road.length_m)):
        raise ValueError("stops must be increasing arc lengths on the road with one duration each")
    return replace(road, stop_s_m=s, stop_duration_s=d, stop_kind=(kind,) * len(s), _tree=[])
