"""Front-camera renderer of the simulated testbed: a pinhole camera over a flat world with a road.

The world is the ground plane z = 0 in metres (x, y as in the road's arrays, yaw counter-clockwise from +x).
A road is given by its reference polyline (x, y, heading, lane width per sample, ~0.5 m apart); by default
that polyline is the centre of the ego lane.  Everything on the ground (verge, asphalt, lane lines,
grass patches, cast shadows) is a world polygon, projected with the pinhole model after clipping
against the near plane and two wide side planes, and filled with OpenCV; trees and poles are
billboards drawn far to near.  Shadows are fixed in world coordinates, so they move with the scene.

Camera coordinates follow OpenCV (X right, Y down, Z forward).  Image coordinates are continuous with
the origin at the top-left corner of the top-left pixel: the centre of pixel (row r, col c) is
(u, v) = (c + 0.5, r + 0.5); the principal point is (width / 2, height / 2).  For a camera pitched down
by theta the horizon (vanishing row of the ground) is v = cy - f * tan(theta).
Frames are uint8 BGR [H, W, 3].  The same scene, pose, lighting and seed give identical bytes.

This module is long because it is one job, rendering one frame from a pose, whose geometry (projection,
clipping, road polygons, billboards, shadows) is shared by every step and tested as one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from pipeline.core.startup import lazy_import

cv2 = lazy_import("cv2")  # on first use (drawing): importing the camera model needs no OpenCV

LIGHTING_KINDS = ("sunny", "overcast", "shadows")

_SHIFT = 4  # sub-pixel bits for OpenCV drawing
_ONE = float(1 << _SHIFT)
_SIMPLIFY_EPS = 2.0  # polygon simplification tolerance in fixed-point units (1/8 px)
_SIDE_MARGIN = 1.5  # side clip planes at 1.5 x the half field of view (their seam lands off-screen)
_CHUNK = 16  # road samples per visibility chunk
_NOISE_BANK = 8
_PATCH_FAR_M = 90.0  # grass patches and shadows further than this are culled (a few pixels at most)
_SHADOW_FAR_M = 150.0  # sensor-noise images per (camera, lighting); frame k uses image k % 8


@dataclass(frozen=True)
class CameraParams:
    """Pinhole front camera: image size, horizontal field of view and mount on the car.

    `forward_m` / `lateral_m` place the camera relative to the pose reference point (the rear axle
    centre) along / left of the heading; `pitch_deg` > 0 looks down; `yaw_deg` > 0 looks left.
    """

    width: int = 200
    height: int = 66
    hfov_deg: float = 60.0
    mount_height_m: float = 1.4
    pitch_deg: float = 6.0
    yaw_deg: float = 0.0
    forward_m: float = 1.8
    lateral_m: float = 0.0
    near_m: float = 0.3
    far_m: float = 250.0

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2:
            raise ValueError(f"camera image must be at least 2x2 pixels, got {self.width}x{self.height}")
        if not 1.0 < self.hfov_deg < 170.0:
            raise ValueError(f"hfov_deg must be in (1, 170), got {self.hfov_deg}")
        if self.mount_height_m <= 0:
            raise ValueError(f"mount_height_m must be > 0, got {self.mount_height_m}")
        if not -60.0 < self.pitch_deg < 60.0:
            raise ValueError(f"pitch_deg must be in (-60, 60), got {self.pitch_deg}")
        if not 0 < self.near_m < self.far_m:
            raise ValueError(f"need 0 < near_m < far_m, got {self.near_m}, {self.far_m}")

    @classmethod
    def pilotnet(cls, **kw: float) -> CameraParams:
        """200x66, the PilotNet input size (cheap on CPU)."""
        return cls(**{"width": 200, "height": 66, **kw})

    @classmethod
    def paper(cls, **kw: float) -> CameraParams:
        """1440x1080, the testbed's FLIR Blackfly S resolution in the paper."""
        return cls(**{"width": 1440, "height": 1080, **kw})

    @property
    def focal_px(self) -> float:
        """Focal length in pixels, f = (W/2) / tan(hfov/2) (square pixels)."""
        return self.width / 2.0 / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.height / 2.0

    @property
    def horizon_v(self) -> float:
        """Continuous image row of the horizon (the ground's vanishing line)."""
        return self.cy - self.focal_px * math.tan(math.radians(self.pitch_deg))


@dataclass(frozen=True)
class Lighting:
    """Weather/lighting of a drive, as in the paper's image data: sunny, overcast or shadows.

    `brightness` scales every colour (exposure); `seed` fixes scenery, sun direction and sensor noise.
    Sun angles default per kind: sunny high sun (short shadows beside the trees), shadows low sun
    (long shadows of trees and poles across the road, azimuth drawn from the seed); overcast casts none.
    """

    kind: str = "sunny"
    brightness: float = 1.0
    seed: int = 0
    sun_azimuth_rad: float | None = None
    sun_elevation_rad: float | None = None
    noise_std: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in LIGHTING_KINDS:
            raise ValueError(f"lighting kind must be one of {LIGHTING_KINDS}, got {self.kind!r}")
        if not 0.05 <= self.brightness <= 4.0:
            raise ValueError(f"brightness must be in [0.05, 4], got {self.brightness}")
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")
        if self.sun_elevation_rad is not None and not 0.02 < self.sun_elevation_rad < math.pi / 2:
            raise ValueError(f"sun_elevation_rad must be in (0.02, pi/2), got {self.sun_elevation_rad}")

    def sun(self, road_heading_rad: float = 0.0) -> tuple[float, float]:
        """(azimuth, elevation) in rad of the direction towards the sun.

        Unless given: elevation 65 deg (sunny) or 22 deg (shadows); azimuth drawn from the seed, for
        `shadows` within 35 deg of square to the road's mean heading so that shadows cross the road.
        """
        rng = np.random.default_rng([self.seed, 7])
        side = float(rng.choice([-1.0, 1.0]))
        jitter = float(rng.uniform(-1.0, 1.0))
        if self.sun_azimuth_rad is not None:
            az = self.sun_azimuth_rad
        elif self.kind == "shadows":
            az = road_heading_rad + side * math.pi / 2 + jitter * math.radians(35.0)
        else:
            az = jitter * math.pi
        if self.sun_elevation_rad is not None:
            el = self.sun_elevation_rad
        else:
            el = math.radians(65.0 if self.kind == "sunny" else 22.0)
        return az, el


@dataclass(frozen=True)
class SceneStyle:
    """Road layout and scenery around the reference polyline.

    The reference polyline is the ego-lane centre shifted by `center_offset_m` (left positive): the ego
    lane's centre lies `center_offset_m` left of it.  `lanes_left` / `lanes_right` further lanes of the
    same width lie left / right of the ego lane.  Outer boundaries get solid edge lines, inner ones
    dashed lines (`dash_m` painted, `gap_m` blank).
    """

    lanes_left: int = 1
    lanes_right: int = 0
    center_offset_m: float = 0.0
    line_width_m: float = 0.15
    dash_m: float = 3.0
    gap_m: float = 9.0
    centre_line: str = "white"
    shoulder_m: float = 0.5
    verge_m: float = 1.5
    trees: bool = True
    tree_spacing_m: float = 12.0
    poles: bool = True
    pole_spacing_m: float = 40.0
    grass_patches: bool = True
    haze: bool = True

    def __post_init__(self) -> None:
        if self.lanes_left < 0 or self.lanes_right < 0:
            raise ValueError("lanes_left and lanes_right must be >= 0")
        if self.centre_line not in ("white", "yellow"):
            raise ValueError(f"centre_line must be 'white' or 'yellow', got {self.centre_line!r}")
        if self.line_width_m <= 0 or self.dash_m <= 0 or self.gap_m < 0:
            raise ValueError("line_width_m and dash_m must be > 0, gap_m >= 0")
        if self.tree_spacing_m <= 0 or self.pole_spacing_m <= 0:
            raise ValueError("tree_spacing_m and pole_spacing_m must be > 0")


# ---------------------------------------------------------------------------------------------- palette

_BASE = {  # BGR, sunny daylight
    "sky_top": (205, 150, 95),
    "sky_horizon": (235, 215, 195),
    "haze": (205, 200, 190),
    "grass": (60, 125, 75),
    "grass_dark": (45, 100, 58),
    "grass_light": (80, 145, 105),
    "verge": (120, 135, 145),
    "asphalt": (92, 92, 95),
    "white": (232, 234, 236),
    "yellow": (40, 190, 225),
    "trunk": (40, 55, 80),
    "canopy": (45, 100, 52),
    "pole": (125, 128, 132),
}


def _palette(lighting: Lighting) -> dict[str, np.ndarray]:
    """Colours for a lighting kind, scaled by its brightness (float BGR in [0, 255])."""
    pal = {k: np.array(v, dtype=np.float64) for k, v in _BASE.items()}
    if lighting.kind == "overcast":
        for k, v in pal.items():
            grey = v @ np.array([0.114, 0.587, 0.299])
            pal[k] = 0.72 * (0.6 * v + 0.4 * grey)
        pal["sky_top"] = np.array([150.0, 148.0, 145.0])
        pal["sky_horizon"] = np.array([172.0, 171.0, 168.0])
        pal["haze"] = np.array([160.0, 160.0, 157.0])
    elif lighting.kind == "shadows":  # low sun: slightly warmer and dimmer light
        warm = np.array([0.94, 0.98, 1.02])
        for k in pal:
            pal[k] = pal[k] * warm
    return {k: np.clip(v * lighting.brightness, 0.0, 255.0) for k, v in pal.items()}


def _bgr(c: np.ndarray) -> tuple[int, int, int]:
    return (int(round(c[0])), int(round(c[1])), int(round(c[2])))


# ------------------------------------------------------------------------------------- polygon helpers


@dataclass
class _PolySet:
    """Ground polygons in world coordinates: flat vertices, per-polygon vertex counts and bounds."""

    xy: np.ndarray  # [Nv, 2]
    counts: np.ndarray  # [Np]
    centre: np.ndarray  # [Np, 2]
    radius: np.ndarray  # [Np]

    @classmethod
    def from_uniform(cls, verts: np.ndarray) -> _PolySet:
        """Polygons with the same vertex count: verts [Np, K, 2]."""
        n, k, _ = verts.shape
        centre = verts.mean(axis=1)
        radius = np.sqrt(((verts - centre[:, None, :]) ** 2).sum(axis=2)).max(axis=1) if n else np.zeros(0)
        return cls(verts.reshape(-1, 2).copy(), np.full(n, k, dtype=np.int64), centre, radius)

    @classmethod
    def concat(cls, sets: list[_PolySet]) -> _PolySet:
        sets = [s for s in sets if len(s.counts)]
        if not sets:
            return cls(np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0))
        return cls(
            np.concatenate([s.xy for s in sets]),
            np.concatenate([s.counts for s in sets]),
            np.concatenate([s.centre for s in sets]),
            np.concatenate([s.radius for s in sets]),
        )

    def gather(self, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and counts of the selected polygons (vectorised ragged gather)."""
        starts = np.cumsum(self.counts) - self.counts
        counts = self.counts[sel]
        total = int(counts.sum())
        if total == 0:
            return np.zeros((0, 2)), counts
        first = np.repeat(starts[sel] - (np.cumsum(counts) - counts), counts)
        return self.xy[first + np.arange(total)], counts


class _Pose:
    """World -> camera transform for one frame."""

    def __init__(self, pose_x: float, pose_y: float, pose_yaw: float, cam: CameraParams) -> None:
        c, s = math.cos(pose_yaw), math.sin(pose_yaw)
        self.x = pose_x + cam.forward_m * c - cam.lateral_m * s
        self.y = pose_y + cam.forward_m * s + cam.lateral_m * c
        yaw = pose_yaw + math.radians(cam.yaw_deg)
        self.c, self.s = math.cos(yaw), math.sin(yaw)
        th = math.radians(cam.pitch_deg)
        self.ct, self.st = math.cos(th), math.sin(th)
        self.h = cam.mount_height_m
        self.near = cam.near_m
        self.far = cam.far_m
        self.k = _SIDE_MARGIN * math.tan(math.radians(cam.hfov_deg) / 2.0)

    def to_cam(self, xy: np.ndarray, z: np.ndarray | float = 0.0) -> np.ndarray:
        """World points [N, 2] (+ height z) -> camera coordinates [N, 3] (X right, Y down, Z forward)."""
        dx = xy[:, 0] - self.x
        dy = xy[:, 1] - self.y
        d = dx * self.c + dy * self.s  # forward
        lat = -dx * self.s + dy * self.c  # left
        u = np.asarray(z, dtype=np.float64) - self.h  # up, relative to the camera
        out = np.empty((len(xy), 3))
        out[:, 0] = -lat
        out[:, 1] = -d * self.st - u * self.ct
        out[:, 2] = d * self.ct - u * self.st
        return out

    def visible(self, centre: np.ndarray, radius: np.ndarray, far: float | None = None) -> np.ndarray:
        """Conservative test of bounding circles against the (widened) view frustum on the ground."""
        far = self.far if far is None else far
        dx = centre[:, 0] - self.x
        dy = centre[:, 1] - self.y
        fwd = dx * self.c + dy * self.s
        lat = -dx * self.s + dy * self.c
        dist = np.hypot(dx, dy)
        return (
            (fwd + radius > self.near)
            & (dist - radius < far)
            & (np.abs(lat) - radius <= self.k * (fwd + radius) + 2.0 * self.h)
        )


def _clip_plane(
    p: np.ndarray, counts: np.ndarray, ids: np.ndarray, a: float, b: float, c: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sutherland-Hodgman clip of many polygons at once against a*X + b*Z + c >= 0.

    p: camera-space vertices [N, 3] of polygons laid end to end, `counts` vertices each, `ids` their
    labels; polygons left with fewer than 3 vertices are dropped (with their labels).
    """
    d = a * p[:, 0] + b * p[:, 2] + c
    inside = d >= 0.0
    if inside.all():
        return p, counts, ids
    n = len(p)
    starts = np.cumsum(counts) - counts
    nxt = np.arange(1, n + 1)
    nxt[starts + counts - 1] = starts
    dn = d[nxt]
    cross = inside != inside[nxt]
    t = d / np.where(cross, d - dn, 1.0)
    out = np.empty((2 * n, 3))
    out[0::2] = p
    out[1::2] = p + t[:, None] * (p[nxt] - p)
    keep = np.empty(2 * n, dtype=bool)
    keep[0::2] = inside
    keep[1::2] = cross
    pid = np.repeat(np.arange(len(counts)), 2 * counts)[keep]
    new_counts = np.bincount(pid, minlength=len(counts))
    out = out[keep]
    good = new_counts >= 3
    if not good.all():
        out = out[good[pid]]
        new_counts, ids = new_counts[good], ids[good]
    return out, new_counts, ids


def _project(
    pc: np.ndarray, counts: np.ndarray, ids: np.ndarray, pose: _Pose, cam: CameraParams
) -> tuple[list[np.ndarray], np.ndarray]:
    """Clip camera-space polygons to the near and side planes and project them to OpenCV fixed-point
    pixel polygons; returns the polygons and the label of each."""
    for a, b, c in ((0.0, 1.0, -pose.near), (1.0, pose.k, 0.0), (-1.0, pose.k, 0.0)):
        if len(pc) == 0:
            return [], ids[:0]
        pc, counts, ids = _clip_plane(pc, counts, ids, a, b, c)
    if len(pc) == 0:
        return [], ids
    f = cam.focal_px
    inv = f * _ONE / pc[:, 2]
    uv = np.empty((len(pc), 2))
    uv[:, 0] = (cam.cx - 0.5) * _ONE + pc[:, 0] * inv
    uv[:, 1] = (cam.cy - 0.5) * _ONE + pc[:, 1] * inv
    pts = np.rint(uv).astype(np.int32)
    return np.split(pts, np.cumsum(counts)[:-1]), ids


# -------------------------------------------------------------------------------------------- the scene


class RoadScene:
    """A road with its markings and scenery under one lighting, ready to be rendered from any pose.

    Build once per drive (seconds of work are front-loaded here), then call `render` per frame.
    """

    def __init__(
        self,
        center_x: np.ndarray,
        center_y: np.ndarray,
        center_heading: np.ndarray,
        lane_width: np.ndarray | float,
        lighting: Lighting | None = None,
        style: SceneStyle | None = None,
    ) -> None:
        self.lighting = lighting or Lighting()
        self.style = style or SceneStyle()
        x = np.asarray(center_x, dtype=np.float64).ravel()
        y = np.asarray(center_y, dtype=np.float64).ravel()
        h = np.asarray(center_heading, dtype=np.float64).ravel()
        if not (len(x) == len(y) == len(h)):
            raise ValueError(f"road arrays differ in length: x {len(x)}, y {len(y)}, heading {len(h)}")
        if len(x) < 2:
            raise ValueError(f"a road needs at least 2 samples, got {len(x)}")
        w = np.broadcast_to(np.asarray(lane_width, dtype=np.float64), x.shape).astype(np.float64)
        for name, arr in (("x", x), ("y", y), ("heading", h), ("lane_width", w)):
            bad = np.flatnonzero(~np.isfinite(arr))
            if len(bad):
                raise ValueError(f"road {name} is not finite at samples {bad[:5].tolist()}")
        if (w <= 0).any():
            raise ValueError(f"lane_width must be > 0 (sample {int(np.flatnonzero(w <= 0)[0])})")
        self._x, self._y, self._h, self._w = x, y, np.unwrap(h), w
        self._nx, self._ny = -np.sin(self._h), np.cos(self._h)
        self._s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
        self.palette = _palette(self.lighting)
        self._build_layout()
        self._build_chunks()
        rng_scn = np.random.default_rng([self.lighting.seed, 1])
        from scipy.spatial import cKDTree  # here: scipy.spatial is ~0.2 s of imports

        self._kd = cKDTree(np.column_stack([x, y]))
        self._build_patches(rng_scn)
        self._build_objects(rng_scn)
        self._build_shadows()
        self._col = {k: _bgr(v) for k, v in self.palette.items()}
        # fill colour per ground-polygon group, in drawing order (the last group, shadows, is a mask)
        self._group_cols = [self._col[k] for k, _ in self._patches]
        self._group_cols += [self._col[key] for _, key, _, _ in self._strips]
        self._group_cols.append(self._col[self.style.centre_line])
        self._visibility = 260.0 if self.lighting.kind == "overcast" else 600.0  # haze e-folding, m
        self._cam_cache: dict[CameraParams, dict[str, object]] = {}

    # --- layout ---------------------------------------------------------------------------------

    def _offset_points(self, off: np.ndarray) -> np.ndarray:
        return np.column_stack([self._x + off * self._nx, self._y + off * self._ny])

    def _build_layout(self) -> None:
        st, w = self.style, self._w
        lw = st.line_width_m
        ego = st.center_offset_m
        right = ego - (st.lanes_right + 0.5) * w
        left = ego + (st.lanes_left + 0.5) * w
        self._inner = [ego + (k + 0.5) * w for k in range(-st.lanes_right, st.lanes_left)]
        asph_r, asph_l = right - lw / 2 - st.shoulder_m, left + lw / 2 + st.shoulder_m
        verge_r, verge_l = asph_r - st.verge_m, asph_l + st.verge_m
        self._half_extent = float(np.max(np.maximum(np.abs(verge_r), np.abs(verge_l))))
        self._clearance_r, self._clearance_l = verge_r, verge_l
        # strips: (name, colour key, right offsets, left offsets), drawn in this order
        self._strips = [
            ("verge", "verge", verge_r, verge_l),
            ("asphalt", "asphalt", asph_r, asph_l),
            ("edge_r", "white", right - lw / 2, right + lw / 2),
            ("edge_l", "white", left - lw / 2, left + lw / 2),
        ]
        self._strip_pts = [(self._offset_points(a), self._offset_points(b)) for _, _, a, b in self._strips]
        self._dashes = _PolySet.concat([self._dash_polys(off) for off in self._inner])

    def _interp(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (
            np.interp(s, self._s, self._x),
            np.interp(s, self._s, self._y),
            np.interp(s, self._s, self._h),
            np.interp(s, self._s, self._w),
        )

    def _dash_polys(self, off_samples: np.ndarray) -> _PolySet:
        st = self.style
        period = st.dash_m + st.gap_m
        starts = np.arange(0.0, self._s[-1] - st.dash_m * 0.25, period)
        if len(starts) == 0:
            return _PolySet.from_uniform(np.zeros((0, 4, 2)))
        m = max(2, int(math.ceil(st.dash_m / 0.5)) + 1)
        s = np.minimum(starts[:, None] + np.linspace(0.0, st.dash_m, m)[None, :], self._s[-1])
        x, y, h, _ = self._interp(s)
        off = np.interp(s, self._s, off_samples)
        nx, ny = -np.sin(h), np.cos(h)
        half = st.line_width_m / 2
        a = np.stack([x + (off - half) * nx, y + (off - half) * ny], axis=-1)
        b = np.stack([x + (off + half) * nx, y + (off + half) * ny], axis=-1)
        return _PolySet.from_uniform(np.concatenate([a, b[:, ::-1]], axis=1))

    def _build_chunks(self) -> None:
        n = len(self._x)
        lo = np.arange(0, n - 1, _CHUNK)
        hi = np.minimum(lo + _CHUNK, n - 1)
        self._chunk_lo, self._chunk_hi = lo, hi
        idx = np.minimum(np.arange(len(lo))[:, None] * _CHUNK + np.arange(_CHUNK + 1)[None, :], n - 1)
        pts = np.stack([self._x[idx], self._y[idx]], axis=-1)
        centre = pts.mean(axis=1)
        rad = np.sqrt(((pts - centre[:, None, :]) ** 2).sum(axis=2)).max(axis=1)
        self._chunk_centre = centre
        self._chunk_radius = rad + self._half_extent

    def _off_road(self, xy: np.ndarray, margin: float) -> np.ndarray:
        """True where a point lies further than the verge (plus margin) from the road's centreline."""
        if len(xy) == 0:
            return np.zeros(0, dtype=bool)
        dist, _ = self._kd.query(xy)
        return dist > self._half_extent + margin

    def _side_points(self, rng: np.random.Generator, spacing: float, lat_lo: float, lat_hi: float):
        """Random points beside the road on both sides: along-road spacing with jitter, lateral range
        measured outward from the verge's outer edge."""
        s = np.arange(spacing / 2, self._s[-1], spacing)
        s = np.concatenate([s, s])
        side = np.concatenate([np.ones(len(s) // 2), -np.ones(len(s) // 2)])
        s = np.clip(s + rng.uniform(-0.4, 0.4, len(s)) * spacing, 0.0, self._s[-1])
        x, y, h, _ = self._interp(s)
        edge = np.where(
            side > 0, np.interp(s, self._s, self._clearance_l), np.interp(s, self._s, self._clearance_r)
        )
        off = edge + side * rng.uniform(lat_lo, lat_hi, len(s))
        xy = np.column_stack([x - off * np.sin(h), y + off * np.cos(h)])
        return xy, side

    def _build_patches(self, rng: np.random.Generator) -> None:
        """Darker and lighter grass patches, non-overlapping within a colour (one fillPoly per colour)."""
        from scipy.spatial import cKDTree

        self._patches: list[tuple[str, _PolySet]] = []
        if not self.style.grass_patches:
            return
        for key in ("grass_dark", "grass_light"):
            xy, _ = self._side_points(rng, 4.0, 0.0, 30.0)
            rad = rng.uniform(0.8, 2.5, len(xy))
            keep = self._off_road(xy, -self.style.verge_m)
            xy, rad = xy[keep], rad[keep]
            # greedy thinning: no two patches of one colour may overlap (even-odd fill would punch holes)
            order_ok = np.ones(len(xy), dtype=bool)
            tree = cKDTree(xy)
            for i, j in sorted(tree.query_pairs(2 * 2.5 * 1.05)):
                if order_ok[i] and order_ok[j] and np.hypot(*(xy[i] - xy[j])) < 1.05 * (rad[i] + rad[j]):
                    order_ok[j] = False
            xy, rad = xy[order_ok], rad[order_ok]
            k = 10
            ang = np.linspace(0, 2 * np.pi, k, endpoint=False)[None, :] + rng.uniform(0, np.pi, (len(xy), 1))
            stretch = rng.uniform(0.5, 1.0, (len(xy), 1))
            rot = rng.uniform(0, np.pi, (len(xy), 1))
            ex, ey = rad[:, None] * np.cos(ang), rad[:, None] * stretch * np.sin(ang)
            vx = xy[:, :1] + ex * np.cos(rot) - ey * np.sin(rot)
            vy = xy[:, 1:] + ex * np.sin(rot) + ey * np.cos(rot)
            self._patches.append((key, _PolySet.from_uniform(np.stack([vx, vy], axis=-1))))

    def _build_objects(self, rng: np.random.Generator) -> None:
        """Trees on both sides and utility poles on the right, never on any part of the road."""
        st = self.style
        xy_t, _ = (
            self._side_points(rng, st.tree_spacing_m, 1.5, 12.0) if st.trees else (np.zeros((0, 2)), None)
        )
        n = len(xy_t)
        keep = rng.uniform(size=n) < 0.8
        keep &= self._off_road(xy_t, 1.0)
        xy_t = xy_t[keep]
        n = len(xy_t)
        self._tree_xy = xy_t
        self._tree_hc = rng.uniform(3.5, 7.0, n)  # canopy centre height
        self._tree_r = rng.uniform(1.4, 3.0, n)  # canopy radius
        self._tree_shade = rng.uniform(0.8, 1.15, n)
        if st.poles:
            s = np.arange(st.pole_spacing_m / 2, self._s[-1], st.pole_spacing_m)
            x, y, h, _ = self._interp(s)
            off = np.interp(s, self._s, self._clearance_r) - 1.0
            xy_p = np.column_stack([x - off * np.sin(h), y + off * np.cos(h)])
            xy_p = xy_p[self._off_road(xy_p, 0.5)]
        else:
            xy_p = np.zeros((0, 2))
        self._pole_xy = xy_p
        self._pole_h = 9.0
        self._pole_w = 0.25
        self._trunk_w = 0.35
        n_p = len(xy_p)
        self._n_trees = n
        self._obj_xy = np.concatenate([xy_t, xy_p])
        self._obj_r = np.concatenate([self._tree_r, np.full(n_p, 0.5)])  # bounding radius on the ground
        self._obj_top = np.concatenate([self._tree_hc, np.full(n_p, self._pole_h)])
        self._obj_w = np.concatenate([np.full(n, self._trunk_w), np.full(n_p, self._pole_w)])

    def _build_shadows(self) -> None:
        """World-fixed ground shadows of trees (trunk + canopy ellipse) and poles for the sun direction."""
        self._shadows = _PolySet.concat([])
        self._shadow_factor = 1.0
        if self.lighting.kind == "overcast":
            return
        mean_heading = math.atan2(float(np.sin(self._h).sum()), float(np.cos(self._h).sum()))
        az, el = self.lighting.sun(mean_heading)
        self._shadow_factor = 0.45 if self.lighting.kind == "shadows" else 0.55
        d = -np.array([math.cos(az), math.sin(az)])  # shadows fall away from the sun
        perp = np.array([-d[1], d[0]])
        cot = 1.0 / math.tan(el)
        sets = []
        # trunks and poles: quads from the base along d, length height * cot(elevation)
        bases = np.concatenate([self._tree_xy, self._pole_xy])
        heights = np.concatenate(
            [self._tree_hc - 0.5 * self._tree_r, np.full(len(self._pole_xy), self._pole_h)]
        )
        widths = np.concatenate(
            [np.full(len(self._tree_xy), self._trunk_w), np.full(len(self._pole_xy), self._pole_w)]
        )
        if len(bases):
            tip = bases + (heights * cot)[:, None] * d
            hw = (widths / 2)[:, None] * perp
            quads = np.stack([bases - hw, tip - hw, tip + hw, bases + hw], axis=1)
            sets.append(_PolySet.from_uniform(quads))
        if len(self._tree_xy):
            k = 20
            ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
            centre = self._tree_xy + (self._tree_hc * cot)[:, None] * d
            a_len = self._tree_r / math.sin(el)  # a sphere's shadow is stretched along d
            ell = (
                centre[:, None, :]
                + (a_len[:, None] * np.cos(ang)[None, :])[..., None] * d
                + (self._tree_r[:, None] * np.sin(ang)[None, :])[..., None] * perp
            )
            sets.append(_PolySet.from_uniform(ell))
        self._shadows = _PolySet.concat(sets)

    # --- per-camera precomputation ------------------------------------------------------------------

    def _for_camera(self, cam: CameraParams) -> dict[str, object]:
        got = self._cam_cache.get(cam)
        if got is not None:
            return got
        pal = self.palette
        hh, ww = cam.height, cam.width
        v = np.arange(hh) + 0.5
        vh = cam.horizon_v
        f = cam.focal_px
        th = math.radians(cam.pitch_deg)
        # sky gradient above the horizon
        a = np.clip((vh - v) / max(vh, 1.0), 0.0, 1.0) ** 0.7
        sky = pal["sky_horizon"][None, :] * (1 - a[:, None]) + pal["sky_top"][None, :] * a[:, None]
        # ground: distance of each row's ground points, used for the aerial-perspective haze
        t = (v - cam.cy) / f
        denom = t * math.cos(th) + math.sin(th)
        with np.errstate(divide="ignore"):
            zc = np.where(denom > 1e-9, cam.mount_height_m / np.maximum(denom, 1e-9), np.inf)
        alpha = np.where(np.isfinite(zc), 1.0 - np.exp(-zc / self._visibility), 1.0)
        if not self.style.haze:
            alpha = np.zeros_like(alpha)
        # the row that straddles the horizon is part sky, part ground
        frac_ground = np.clip(v + 0.5 - vh, 0.0, 1.0)
        ground = pal["grass"][None, :]
        hazed_ground = ground * (1 - alpha[:, None]) + pal["haze"][None, :] * alpha[:, None]
        rows = sky * (1 - frac_ground[:, None]) + hazed_ground * frac_ground[:, None]
        bg = np.broadcast_to(np.rint(rows).astype(np.uint8)[:, None, :], (hh, ww, 3)).copy()
        # haze applied after drawing: img = img * (1 - alpha) + haze * alpha on ground rows
        ga = alpha * (frac_ground > 0)
        r0 = int(np.argmax(frac_ground > 0)) if (frac_ground > 0).any() else hh
        inv = np.rint(255.0 * (1.0 - ga[r0:]))
        add = np.rint(pal["haze"][None, :] * ga[r0:, None])
        haze_inv = np.broadcast_to(inv.astype(np.uint8)[:, None, None], (hh - r0, ww, 3)).copy()
        haze_add = np.broadcast_to(add.astype(np.uint8)[:, None, :], (hh - r0, ww, 3)).copy()
        noise: list[tuple[np.ndarray, np.ndarray]] = []
        if self.lighting.noise_std > 0:
            rng = np.random.default_rng([self.lighting.seed, 3, ww, hh])
            for _ in range(_NOISE_BANK):
                n = np.rint(rng.normal(0.0, self.lighting.noise_std, (hh, ww, 3)))
                n = np.clip(n, -255, 255)
                noise.append((np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8)))
        got = {"bg": bg, "haze_r0": r0, "haze_inv": haze_inv, "haze_add": haze_add, "noise": noise}
        self._cam_cache[cam] = got
        return got

    # --- rendering -------------------------------------------------------------------------------

    def _strip_polys(self, pose: _Pose) -> list[tuple[np.ndarray, np.ndarray]]:
        """World polygons of the strips (verge, asphalt, edge lines) over the visible stretch of road:
        one polygon per strip per run of consecutive visible chunks."""
        vis = np.flatnonzero(pose.visible(self._chunk_centre, self._chunk_radius))
        if len(vis) == 0:
            return [(np.zeros((0, 2)), np.zeros(0, np.int64)) for _ in self._strips]
        # level of detail: far chunks keep every 2nd/4th/8th sample (sub-pixel detail there anyway)
        dist = np.hypot(self._chunk_centre[vis, 0] - pose.x, self._chunk_centre[vis, 1] - pose.y)
        step = np.select([dist < 40.0, dist < 80.0, dist < 160.0], [1, 2, 4], 8)
        brk = np.flatnonzero(np.diff(vis) > 1)
        first = np.concatenate([[0], brk + 1])
        last = np.concatenate([brk, [len(vis) - 1]])
        idx = []
        for a, b in zip(first.tolist(), last.tolist(), strict=True):
            parts = [
                np.arange(self._chunk_lo[c], self._chunk_hi[c], step[k])
                for k, c in enumerate(vis[a : b + 1], a)
            ]
            parts.append(self._chunk_hi[vis[b]][None])
            idx.append(np.concatenate(parts))
        # per run: the right edge forward, then the left edge backward
        order = np.concatenate([np.concatenate([i, i[::-1]]) for i in idx])
        left = np.concatenate([np.repeat([False, True], len(i)) for i in idx])[:, None]
        counts = 2 * np.array([len(i) for i in idx], dtype=np.int64)
        return [(np.where(left, pl[order], pr[order]), counts) for pr, pl in self._strip_pts]

    def _visible_polys(self, ps: _PolySet, pose: _Pose, far: float) -> tuple[np.ndarray, np.ndarray]:
        """Vertices of the polygons of a set that may be in view closer than `far` metres."""
        if len(ps.counts) == 0:
            return np.zeros((0, 2)), ps.counts
        return ps.gather(np.flatnonzero(pose.visible(ps.centre, ps.radius, far)))

    def _draw_objects(self, img: np.ndarray, pose: _Pose, cam: CameraParams) -> None:
        """Trees (trunk + canopy disc) and poles as billboards, far to near."""
        if len(self._obj_xy) == 0:
            return
        vis = np.flatnonzero(pose.visible(self._obj_xy, self._obj_r))
        if len(vis) == 0:
            return
        base = pose.to_cam(self._obj_xy[vis])
        ok = base[:, 2] > pose.near + self._obj_r[vis]
        vis, base = vis[ok], base[ok]
        if len(vis) == 0:
            return
        top = pose.to_cam(self._obj_xy[vis], self._obj_top[vis])
        f = cam.focal_px
        ox, oy = (cam.cx - 0.5) * _ONE, (cam.cy - 0.5) * _ONE
        b_uv = np.rint(
            np.column_stack(
                [ox + f * _ONE * base[:, 0] / base[:, 2], oy + f * _ONE * base[:, 1] / base[:, 2]]
            )
        )
        t_uv = np.rint(
            np.column_stack([ox + f * _ONE * top[:, 0] / top[:, 2], oy + f * _ONE * top[:, 1] / top[:, 2]])
        )
        thick = np.maximum(1, np.rint(f * self._obj_w[vis] / base[:, 2])).astype(int).tolist()
        rad = np.maximum(1, np.rint(f * _ONE * self._obj_r[vis] / top[:, 2])).astype(int).tolist()
        b_uv, t_uv = b_uv.astype(int).tolist(), t_uv.astype(int).tolist()
        is_tree = vis < self._n_trees
        # aerial perspective by each object's own distance (the ground gets it per image row)
        a = (
            (1.0 - np.exp(-base[:, 2] / self._visibility))[:, None]
            if self.style.haze
            else np.zeros((len(vis), 1))
        )
        haze = self.palette["haze"][None, :]
        canopy = self.palette["canopy"][None, :] * self._tree_shade[np.where(is_tree, vis, 0)][:, None]
        stem = np.where(is_tree[:, None], self.palette["trunk"][None, :], self.palette["pole"][None, :])
        stem_cols = np.rint(stem * (1 - a) + haze * a).astype(int).tolist()
        canopy_cols = np.rint(canopy * (1 - a) + haze * a).astype(int).tolist()
        is_tree_l = is_tree.tolist()
        for j in np.argsort(-base[:, 2], kind="stable").tolist():
            p0, p1 = tuple(b_uv[j]), tuple(t_uv[j])
            cv2.line(img, p0, p1, tuple(stem_cols[j]), thick[j], cv2.LINE_AA, _SHIFT)
            if is_tree_l[j]:
                cv2.circle(img, p1, rad[j], tuple(canopy_cols[j]), -1, cv2.LINE_AA, _SHIFT)

    def render(
        self,
        pose_x: float,
        pose_y: float,
        pose_yaw: float,
        cam: CameraParams | None = None,
        frame_index: int = 0,
    ) -> np.ndarray:
        """One BGR uint8 frame [H, W, 3] seen from the car at (pose_x, pose_y, pose_yaw) (rear axle, rad)."""
        cam = cam or CameraParams()
        if not (math.isfinite(pose_x) and math.isfinite(pose_y) and math.isfinite(pose_yaw)):
            raise ValueError(f"frame {frame_index}: pose is not finite ({pose_x}, {pose_y}, {pose_yaw})")
        pre = self._for_camera(cam)
        pose = _Pose(float(pose_x), float(pose_y), float(pose_yaw), cam)
        # every ground polygon of this frame in one batch: transform, clip and project once
        far = pose.far
        groups = [self._visible_polys(ps, pose, min(far, _PATCH_FAR_M)) for _, ps in self._patches]
        groups += self._strip_polys(pose)
        groups.append(self._visible_polys(self._dashes, pose, far))
        groups.append(self._visible_polys(self._shadows, pose, min(far, _SHADOW_FAR_M)))
        xy = np.concatenate([g[0] for g in groups])
        counts = np.concatenate([g[1] for g in groups])
        ids = np.repeat(np.arange(len(groups)), [len(g[1]) for g in groups])
        polys, ids = _project(pose.to_cam(xy), counts, ids, pose, cam)
        img = pre["bg"].copy()
        aa = cv2.LINE_AA
        if polys:
            ids_l = ids.tolist()
            by_group: list[list[np.ndarray]] = [[] for _ in groups]
            for poly, g in zip(polys, ids_l, strict=True):
                if len(poly) > 8:
                    # drop (nearly) collinear vertices: OpenCV's anti-aliased fill jitters the edge by up
                    # to ~0.4 px at every vertex, and fewer edges fill faster
                    poly = cv2.approxPolyDP(poly, _SIMPLIFY_EPS, True)
                by_group[g].append(poly)
            for g, colour in enumerate(self._group_cols):
                if by_group[g]:
                    cv2.fillPoly(img, by_group[g], colour, aa, _SHIFT)
            shadows = by_group[-1]
            if shadows:
                mask = np.zeros(img.shape[:2], dtype=np.uint8)
                for poly in shadows:  # one call each: overlapping shadows must unite, not cancel out
                    cv2.fillPoly(mask, [poly], 255, aa, _SHIFT)
                shade = cv2.convertScaleAbs(mask, alpha=-(1.0 - self._shadow_factor), beta=255.0)
                cv2.multiply(img, cv2.cvtColor(shade, cv2.COLOR_GRAY2BGR), dst=img, scale=1.0 / 255.0)
        r0 = pre["haze_r0"]
        if self.style.haze and r0 < cam.height:
            band = img[r0:]
            cv2.multiply(band, pre["haze_inv"], dst=band, scale=1.0 / 255.0)
            cv2.add(band, pre["haze_add"], dst=band)
        self._draw_objects(img, pose, cam)
        noise = pre["noise"]
        if noise:
            pos, neg = noise[frame_index % len(noise)]
            cv2.add(img, pos, dst=img)
            cv2.subtract(img, neg, dst=img)
        return img

    def render_many(
        self,
        pose_x: Iterable[float],
        pose_y: Iterable[float],
        pose_yaw: Iterable[float],
        cam: CameraParams | None = None,
        start_index: int = 0,
    ) -> Iterator[np.ndarray]:
        """Frames for a sequence of poses, lazily (frame k gets frame_index start_index + k)."""
        for k, (px_, py_, pyaw) in enumerate(zip(pose_x, pose_y, pose_yaw, strict=True)):
            yield self.render(px_, py_, pyaw, cam, start_index + k)


def render_frame(
    center_x: np.ndarray,
    center_y: np.ndarray,
    center_heading: np.ndarray,
    lane_width: np.ndarray | float,
    pose_x: float,
    pose_y: float,
    pose_yaw: float,
    lighting: Lighting | None = None,
    cam: CameraParams | None = None,
    *,
    style: SceneStyle | None = None,
    frame_index: int = 0,
) -> np.ndarray:
    """Render one BGR frame of the road seen from a pose (builds the scene each call: use
    `render_frames` or `RoadScene` for sequences)."""
    scene = RoadScene(center_x, center_y, center_heading, lane_width, lighting, style)
    return scene.render(pose_x, pose_y, pose_yaw, cam, frame_index)


def render_frames(
    center_x: np.ndarray,
    center_y: np.ndarray,
    center_heading: np.ndarray,
    lane_width: np.ndarray | float,
    pose_x: Iterable[float],
    pose_y: Iterable[float],
    pose_yaw: Iterable[float],
    lighting: Lighting | None = None,
    cam: CameraParams | None = None,
    *,
    style: SceneStyle | None = None,
    start_index: int = 0,
) -> Iterator[np.ndarray]:
    """Lazily render one BGR frame per pose of a drive, building the scene once."""
    scene = RoadScene(center_x, center_y, center_heading, lane_width, lighting, style)
    yield from scene.render_many(pose_x, pose_y, pose_yaw, cam, start_index)
