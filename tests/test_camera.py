"""Front-camera renderer against pinhole geometry computed here, independently of the renderer.

Image coordinates: the centre of pixel (row r, col c) is (u, v) = (c + 0.5, r + 0.5), principal point
(W/2, H/2).  For a ground row v, the ray (x, t, 1) with t = (v - cy)/f meets the ground at camera depth
Zc = h / (t cos(pitch) + sin(pitch)); a ground point `l` metres left of the camera then shows at
u = cx - f l / Zc.

OpenCV's anti-aliased polygon fill places a slanted edge up to ~0.5 px off (about half a pixel times
the edge's slope, the same for every frame), so absolute positions are checked to RASTER_TOL; quantities
in which that bias cancels (left/right symmetry, the shift between two renders) are checked tighter.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.sim.camera import CameraParams, Lighting, RoadScene, SceneStyle, render_frame, render_frames

LANE = 3.6
ASPHALT_GREY = 92.0  # mean of the asphalt BGR colour in daylight
WHITE_GREY = 234.0
RASTER_TOL = 0.6  # px


def straight_road(x0: float = -60.0, x1: float = 400.0, ds: float = 0.5):
    x = np.arange(x0, x1 + ds / 2, ds)
    return x, np.zeros_like(x), np.zeros_like(x)


PLAIN = SceneStyle(lanes_left=0, lanes_right=0, trees=False, poles=False, grass_patches=False, haze=False)
CLEAR = Lighting("sunny", noise_std=0.0)


def cam(**kw) -> CameraParams:
    base = {"width": 640, "height": 480, "hfov_deg": 60.0, "pitch_deg": 5.0, "forward_m": 0.0}
    return CameraParams(**{**base, **kw})


def ground_depth(c: CameraParams, v: np.ndarray) -> np.ndarray:
    """Camera-frame depth Zc of the ground seen at continuous image row v (ray casting)."""
    th = math.radians(c.pitch_deg)
    t = (v - c.cy) / c.focal_px
    return c.mount_height_m / (t * math.cos(th) + math.sin(th))


def ground_forward(c: CameraParams, v: np.ndarray) -> np.ndarray:
    """Horizontal forward distance from the camera to the ground seen at row v."""
    th = math.radians(c.pitch_deg)
    t = (v - c.cy) / c.focal_px
    return ground_depth(c, v) * (math.cos(th) - t * math.sin(th))


def line_centres(img: np.ndarray, row: int) -> list[float]:
    """Sub-pixel centres (continuous u) of the bright painted lines crossing an image row."""
    g = img[row].astype(np.float64).mean(axis=1)
    bright = g > 0.5 * (ASPHALT_GREY + WHITE_GREY)
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bright.astype(int), [0]])))
    for a, b in zip(edges[0::2], edges[1::2], strict=True):
        lo, hi = max(a - 2, 0), min(b + 2, len(g))
        w = np.clip(g[lo:hi] - ASPHALT_GREY, 0.0, None)
        out.append(float((w * (np.arange(lo, hi) + 0.5)).sum() / w.sum()))
    return out


def line_rows(c: CameraParams, half_width_m: float = LANE / 2 + 0.5, step: int = 7) -> np.ndarray:
    """Image rows from 40 px below the horizon where lines `half_width_m` to either side stay in view."""
    rows = np.arange(int(c.horizon_v) + 40, c.height - 5, step)
    u_off = c.focal_px * half_width_m / ground_depth(c, rows + 0.5)
    return rows[u_off < c.cx - 6]


def measure_lines(img: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    left, right = [], []
    for r in rows:
        c = line_centres(img, int(r))
        assert len(c) == 2, f"row {r}: expected 2 lines, found {c}"
        left.append(c[0])
        right.append(c[1])
    return np.array(left), np.array(right)


def fit_vanishing_point(rows: np.ndarray, left: np.ndarray, right: np.ndarray) -> tuple[float, float]:
    v = rows + 0.5
    bl, al = np.polyfit(v, left, 1)
    br, ar = np.polyfit(v, right, 1)
    v0 = (ar - al) / (bl - br)
    return float(al + bl * v0), float(v0)


def scene(style: SceneStyle = PLAIN, lighting: Lighting = CLEAR) -> RoadScene:
    x, y, h = straight_road()
    return RoadScene(x, y, h, LANE, lighting, style)


def test_straight_road_symmetric_and_vanishing_point_at_pinhole_horizon():
    sc = scene()
    for pitch in (3.0, 5.0, 8.0):
        c = cam(pitch_deg=pitch)
        img = sc.render(0.0, 0.0, 0.0, c)
        v_h = c.cy - c.focal_px * math.tan(math.radians(pitch))
        rows = line_rows(c)
        assert len(rows) > 10
        left, right = measure_lines(img, rows)
        # the two boundaries of the ego lane are mirror images about the image centre column
        np.testing.assert_allclose(0.5 * (left + right), c.cx, atol=0.15)
        # and each lies where the pinhole model puts a ground line 1.8 m to the side
        zc = ground_depth(c, rows + 0.5)
        np.testing.assert_allclose(left, c.cx - c.focal_px * (LANE / 2) / zc, atol=RASTER_TOL)
        np.testing.assert_allclose(right, c.cx + c.focal_px * (LANE / 2) / zc, atol=RASTER_TOL)
        u0, v0 = fit_vanishing_point(rows, left, right)
        assert abs(v0 - v_h) < 0.8, (pitch, v0, v_h)
        assert abs(u0 - c.cx) < 0.2


def test_lateral_offset_shifts_lines_by_f_delta_over_depth():
    sc = scene()
    c = cam()
    delta = 0.7  # car 0.7 m left of the lane centre
    base = sc.render(0.0, 0.0, 0.0, c)
    moved = sc.render(0.0, delta, 0.0, c)
    rows = line_rows(c, LANE / 2 + delta + 0.5, step=9)
    zc = ground_depth(c, rows + 0.5)
    l0, r0 = measure_lines(base, rows)
    l1, r1 = measure_lines(moved, rows)
    expected_shift = c.focal_px * delta / zc  # the road moves right in the image
    assert expected_shift.max() > 10.0  # the test has teeth: shifts are many pixels
    np.testing.assert_allclose(l1 - l0, expected_shift, atol=0.3)
    np.testing.assert_allclose(r1 - r0, expected_shift, atol=0.3)
    np.testing.assert_allclose(l1, c.cx - c.focal_px * (LANE / 2 - delta) / zc, atol=RASTER_TOL)
    np.testing.assert_allclose(r1, c.cx + c.focal_px * (LANE / 2 + delta) / zc, atol=RASTER_TOL)


def test_camera_mount_lateral_offset_equals_car_offset():
    sc = scene()
    a = sc.render(0.0, 0.4, 0.0, cam())
    b = sc.render(0.0, 0.0, 0.0, cam(lateral_m=0.4))
    assert np.array_equal(a, b)


@pytest.mark.parametrize("pitch", [0.0, 5.0])
@pytest.mark.parametrize("yaw_deg", [-4.0, 2.5, 6.0])
def test_yaw_moves_vanishing_point_by_f_tan_yaw(pitch, yaw_deg):
    sc = scene()
    c = cam(pitch_deg=pitch)
    yaw = math.radians(yaw_deg)
    img = sc.render(0.0, 0.0, yaw, c)
    v_h = c.cy - c.focal_px * math.tan(math.radians(pitch))
    shift = abs(c.focal_px * math.tan(yaw))
    rows = line_rows(c, LANE / 2 + 0.5, step=4)
    rows = rows[rows < c.height - 2.5 * shift]  # lines must stay inside the image when yawed
    assert len(rows) > 8
    left, right = measure_lines(img, rows)
    u0, v0 = fit_vanishing_point(rows, left, right)
    # car yawed left -> the road runs off to the right; with pitch the shift is f tan(yaw) / cos(pitch)
    expected_u = c.cx + c.focal_px * math.tan(yaw) / math.cos(math.radians(pitch))
    assert abs(u0 - expected_u) < 0.5, (u0, expected_u)
    assert abs(v0 - v_h) < 0.8


def test_pose_facing_away_from_road_shows_no_road():
    style = SceneStyle(trees=False, poles=False, grass_patches=False, haze=False)
    sc = scene(style)
    c = cam()
    facing = sc.render(0.0, 15.0, -math.pi / 2, c)  # looking at the road from 15 m beside it
    away = sc.render(0.0, 15.0, math.pi / 2, c)
    grass = np.array(sc._col["grass"])
    asphalt = np.array(sc._col["asphalt"])
    below = int(math.ceil(c.horizon_v)) + 1

    def n_like(img, colour):
        return int((np.abs(img[below:].astype(int) - colour).max(axis=2) <= 2).sum())

    assert n_like(facing, asphalt) > 10_000  # the road is there when we look at it
    assert n_like(away, asphalt) == 0
    assert n_like(away, grass) == away[below:].shape[0] * away.shape[1]  # nothing but grass


def test_standing_on_road_facing_across_clips_what_is_behind():
    """Half the road is behind the camera: only verge and grass ahead, at the analytic distances."""
    style = SceneStyle(lanes_left=0, lanes_right=0, trees=False, poles=False, grass_patches=False, haze=False)
    sc = scene(style)
    c = cam(pitch_deg=12.0)
    img = sc.render(0.0, 0.0, math.pi / 2, c)  # on the lane centre, looking left (+y) across the road
    verge_out = LANE / 2 + style.line_width_m / 2 + style.shoulder_m + style.verge_m
    edge_line_in, edge_line_out = LANE / 2 - 0.075, LANE / 2 + 0.075
    v = np.arange(c.height) + 0.5
    ok_rows = v > c.horizon_v + 2
    d = np.where(ok_rows, ground_forward(c, np.where(ok_rows, v, c.height)), np.inf)
    cols = {k: np.array(sc._col[k]) for k in ("asphalt", "white", "verge", "grass")}
    checked = 0
    for r in np.flatnonzero(ok_rows):
        # skip rows within a pixel of a colour boundary
        near_bounds = [
            abs(d[r] - b) for b in (edge_line_in, edge_line_out, edge_line_out + style.shoulder_m, verge_out)
        ]
        dz = abs(d[r] - d[min(r + 1, c.height - 1)]) + abs(d[r] - d[r - 1])
        if min(near_bounds) < dz + 0.01:
            continue
        if d[r] < edge_line_in or edge_line_out < d[r] < edge_line_out + style.shoulder_m:
            want = "asphalt"
        elif d[r] < edge_line_out:
            want = "white"
        elif d[r] < verge_out:
            want = "verge"
        else:
            want = "grass"
        assert (np.abs(img[r].astype(int) - cols[want]).max(axis=1) <= 2).all(), (r, d[r], want)
        checked += 1
    assert checked > 200
    assert d[-1] < verge_out  # the verge really is in view (the bottom rows show it)


def test_lighting_kinds_order_mean_brightness_and_brightness_scales():
    x, y, h = straight_road()
    poses = [(float(px), 0.0, 0.0) for px in np.linspace(0.0, 150.0, 12)]
    c = CameraParams()

    def mean_luma(lighting: Lighting) -> float:
        frames = render_frames(x, y, h, LANE, *zip(*poses, strict=True), lighting, c)
        lum = [f.astype(np.float64) @ np.array([0.114, 0.587, 0.299]) for f in frames]
        return float(np.mean(lum))

    sunny = mean_luma(Lighting("sunny", seed=5))
    shadows = mean_luma(Lighting("shadows", seed=5))
    overcast = mean_luma(Lighting("overcast", seed=5))
    assert sunny > shadows + 3.0 > overcast + 6.0, (sunny, shadows, overcast)
    dim = mean_luma(Lighting("sunny", brightness=0.7, seed=5))
    bright = mean_luma(Lighting("sunny", brightness=1.2, seed=5))
    assert dim < sunny < bright
    assert abs(dim / sunny - 0.7) < 0.05


def test_shadows_are_fixed_in_the_world():
    """A ground point on the road is in shadow in one frame iff it is in the next, after the car moved."""
    x, y, h = straight_road()
    light = Lighting("shadows", seed=2, noise_std=0.0, sun_azimuth_rad=math.pi / 2, sun_elevation_rad=0.35)
    style = SceneStyle(lanes_left=0, lanes_right=0, poles=False, grass_patches=False, haze=False)
    sc = RoadScene(x, y, h, LANE, light, style)
    c = cam(pitch_deg=8.0)
    poses = [(20.0, 0.0), (23.0, 0.3)]
    imgs = [sc.render(px, py, 0.0, c) for px, py in poses]
    lit = np.array(sc._col["asphalt"], dtype=float).mean()
    dark = 0.45 * lit  # shadowed asphalt
    # a grid of ground points on the asphalt between the lines, 8-25 m ahead of the second camera
    gx, gy = np.meshgrid(np.arange(31.0, 48.0, 0.25), np.arange(-1.6, 1.6, 0.1))
    gx, gy = gx.ravel(), gy.ravel()
    lums = []
    for (px, py), img in zip(poses, imgs, strict=True):
        d, lat = gx - px, gy - py
        th = math.radians(c.pitch_deg)
        zc = d * math.cos(th) + c.mount_height_m * math.sin(th)
        yc = c.mount_height_m * math.cos(th) - d * math.sin(th)
        u = c.cx - c.focal_px * lat / zc
        v = c.cy + c.focal_px * yc / zc
        lums.append(img[np.floor(v).astype(int), np.floor(u).astype(int)].astype(float).mean(axis=1))
    lums = np.array(lums)
    clear_lit = np.abs(lums - lit) < 6
    clear_dark = np.abs(lums - dark) < 6
    # points on an anti-aliased shadow edge in either frame are neither: leave them out
    clear = (clear_lit | clear_dark).all(axis=0)
    assert clear.mean() > 0.8
    shadowed = clear_dark[:, clear]
    assert 0.1 < shadowed[1].mean() < 0.9, shadowed[1].mean()  # both kinds of point: the test has teeth
    assert (shadowed[0] == shadowed[1]).mean() > 0.995
    # while in image space the shadows did move
    assert not np.array_equal(imgs[0][200:300], imgs[1][200:300])


def test_same_seed_same_bytes_other_seed_differs():
    x, y, h = straight_road()
    kw = {"style": SceneStyle()}
    a = render_frame(x, y, h, LANE, 30.0, 0.2, 0.01, Lighting("shadows", seed=11), CameraParams(), **kw)
    b = render_frame(x, y, h, LANE, 30.0, 0.2, 0.01, Lighting("shadows", seed=11), CameraParams(), **kw)
    d = render_frame(x, y, h, LANE, 30.0, 0.2, 0.01, Lighting("shadows", seed=12), CameraParams(), **kw)
    assert a.dtype == np.uint8 and a.shape == (66, 200, 3)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != d.tobytes()


def test_curved_road_lines_follow_the_projected_arcs():
    """20 m straight, then a left arc of radius 120 m: at every row the lines sit on the projected arcs."""
    radius, s0 = 120.0, 20.0
    s = np.arange(0.0, 300.0, 0.5)
    phi = np.clip(s - s0, 0.0, None) / radius
    x = np.where(s < s0, s, s0 + radius * np.sin(phi))
    y = np.where(s < s0, 0.0, radius * (1.0 - np.cos(phi)))
    sc = RoadScene(x, y, phi, LANE, CLEAR, PLAIN)
    c = cam(pitch_deg=4.0)
    img = sc.render(0.0, 0.0, 0.0, c)
    th = math.radians(c.pitch_deg)
    rows = np.arange(int(c.horizon_v) + 2, c.height - 5)
    zc = ground_depth(c, rows + 0.5)
    d = (zc - c.mount_height_m * math.sin(th)) / math.cos(th)  # forward distance of each row's ground
    keep = (d > s0 + 5.0) & (d < 60.0)  # rows that see the arc, with lines over a pixel wide
    rows, zc, d = rows[keep], zc[keep], d[keep]
    # boundary circles about the arc centre (s0, radius), radii radius -/+ half a lane
    y_left = radius - np.sqrt((radius - LANE / 2) ** 2 - (d - s0) ** 2)
    y_right = radius - np.sqrt((radius + LANE / 2) ** 2 - (d - s0) ** 2)
    u_left = c.cx - c.focal_px * y_left / zc
    u_right = c.cx - c.focal_px * y_right / zc
    inside = (u_left > 5) & (u_right < c.width - 5)
    assert inside.sum() > 8
    left, right = measure_lines(img, rows[inside])
    assert (c.cx - 0.5 * (left + right)).max() > 30.0  # the road really bends away to the left
    # near the horizon the left line runs almost along the rows: a half-pixel error in v moves the
    # crossing of a row by half the slope du/dv, so the tolerance grows with it
    for got, want in ((left, u_left[inside]), (right, u_right[inside])):
        tol = RASTER_TOL + 0.5 * np.abs(np.gradient(want, rows[inside]))
        assert (np.abs(got - want) <= tol).all(), np.c_[got, want, tol]
    assert np.abs(left - u_left[inside])[-5:].max() < RASTER_TOL  # and tight on the near rows


def test_bad_inputs_raise_clear_errors():
    x, y, h = straight_road()
    with pytest.raises(ValueError, match="differ in length"):
        RoadScene(x, y[:-1], h, LANE)
    with pytest.raises(ValueError, match="lighting kind"):
        Lighting("foggy")
    bad = x.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="not finite at samples \\[5\\]"):
        RoadScene(bad, y, h, LANE)
    with pytest.raises(ValueError, match="pose is not finite"):
        RoadScene(x, y, h, LANE).render(np.nan, 0.0, 0.0, frame_index=7)


def test_a_reused_scene_renders_every_frame_of_a_drive_like_a_fresh_scene():
    """One RoadScene renders a whole drive at PilotNet size (what the recorder does): the state it keeps
    between frames (per-camera precomputation, the noise ring) must not change a byte of any frame.
    Throughput is measured by bench/sim_bench.py, not here."""
    x, y, h = straight_road(x1=2000.0)
    c = CameraParams()
    n = 200
    px, py, pyaw = [5.0 * k for k in range(n)], [0.1] * n, [0.01] * n
    frames = list(RoadScene(x, y, h, LANE, Lighting("shadows", seed=1)).render_many(px, py, pyaw, c))
    assert len(frames) == n
    assert all(f.dtype == np.uint8 and f.shape == (c.height, c.width, 3) for f in frames)
    for k in range(0, n, 10):  # the same pose and frame index, from a scene built for this frame alone
        fresh = render_frame(x, y, h, LANE, px[k], py[k], pyaw[k], Lighting("shadows", seed=1), c,
                             frame_index=k)
        assert fresh.tobytes() == frames[k].tobytes(), k
    # the car moves 5 m a frame: no frame repeats the one before
    assert all(a.tobytes() != b.tobytes() for a, b in zip(frames, frames[1:], strict=False))
