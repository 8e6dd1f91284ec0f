"""hil.plots: the run pictures from a synthetic run directory, a partial one and a damaged one."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from hil.plots import (
    CHOICE_COLOR,
    MAX_VIEWS,
    SENSOR_VIEWS_PNG,
    SITE_PATH_PNG,
    TRAJECTORY_PNG,
    RangeFrame,
    _pick,
    load_run,
    make_run_plots,
    map_box,
    mosaic,
    plot_sensor_views,
    range_frame,
)
from sim_bridge.scenario import load_scenario

SEED = 3
#: A small paper-digital surface (60 m at 0.25 m: 241 x 241 samples, built in well under a second).
SURFACE = {"size_m": 60.0, "spacing_m": 0.25, "rock_count": 200, "boulder_count": 12, "rill_count": 0,
           "large_crater_count": 0}
HEADING_DEG = 60.0
HALF_WIDTH_TAN = math.tan(math.radians(10.0))
CHOICES = [(2, 1), (1, 1), (0, 0), (0, 2), (1, 2), (2, 2), (1, 0), (2, 0), (0, 1)]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "avgs-cache"))


def _trajectory() -> tuple[list[str], list[list[float]]]:
    """A 30 s descent from 1000 m to the ground, moving along HEADING_DEG and drifting a little."""
    cols = ["t_s", "north_m", "east_m", "alt_m", "vn_mps", "ve_mps", "vd_mps", "bias_n_mps", "bias_e_mps",
            "propellant_kg", "thrust_n"]
    h = math.radians(HEADING_DEG)
    rows = []
    for k in range(301):
        t = k * 0.1
        s = 1.0 - t / 30.0
        dr = 30.0 * (1.0 - s * s)  # downrange from the start, slowing down
        n = -15.0 + dr * math.cos(h) - 2.0 * math.sin(h) * (1 - s)
        e = -20.0 + dr * math.sin(h) + 2.0 * math.cos(h) * (1 - s)
        alt = 1000.0 * s * s
        v = 60.0 * s / 30.0
        rows.append([t, n, e, alt, v * math.cos(h), v * math.sin(h), 2000.0 * s / 30.0, 0.0, 0.0,
                     85.0 - 2.0 * t, 2000.0])
    return cols, rows


def _alt(t_s: float) -> float:
    return 1000.0 * (1.0 - t_s / 30.0) ** 2


def _write_run(d: Path, *, scans: bool = True, events: bool = True, sim: bool = True,
               choose: bool = True, n_cycles: int = 28) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    sc = load_scenario("paper-digital", {"surface": SURFACE})
    (d / "scenario.json").write_text(json.dumps({"scenario": sc.to_mapping(), "seed": SEED, "mode": "guided",
                                                 "lockstep": True, "overrides": []}, default=str))
    cols, rows = _trajectory()
    if sim:
        td = rows[-1]
        (d / "sim.json").write_text(json.dumps({
            "scenario": "paper-digital", "seed": SEED, "verdict": "safe", "reasons": [],
            "start": {"heading_deg": HEADING_DEG},
            "touchdown": {"x_m": td[1], "y_m": td[2], "vertical_speed_mps": 2.4,
                          "horizontal_speed_mps": 0.01, "slope_deg": 1.2, "max_obstacle_m": 0.05},
            "propellant_used_kg": 60.0,
            "surface": {"preset": "paper-digital", "shape": [241, 241], "spacing_m": 0.25,
                        "origin_ne_m": [-30.0, -30.0]},
            "trajectory": {"columns": cols, "rows": rows}}))
    rng = np.random.default_rng(7)
    if events:
        lines: list[dict[str, Any]] = [{"kind": "start", "cycle_s": 1.0}]
        for k in range(n_cycles + 1):
            active = 2 <= k <= n_cycles - 3
            cmds: dict[str, Any] = {"bias_vel_ne_mps": None, "landing_target_ne_m": None, "foms": None,
                                    "chosen_index": None, "pip_ne_m": None, "predicted_impact_ne_m": None,
                                    "time_to_go_s": None}
            if active:
                wob = 8.0 * math.exp(-k / 8.0)
                cmds.update(pip_ne_m=[5.0 + wob * math.sin(k), 10.0 + wob * math.cos(k)],
                            predicted_impact_ne_m=[4.0 + wob * math.cos(k), 9.0 - wob * math.sin(k)],
                            landing_target_ne_m=[3.0 + wob * math.cos(2 * k), 8.0 + wob],
                            chosen_index=list(CHOICES[k % len(CHOICES)]) if choose else None,
                            foms=rng.random((3, 3)).tolist(),
                            scan_request={"id": k, "center_tan": [0.0, 0.0], "half_width_tan": HALF_WIDTH_TAN})
            mode = "standby" if k < 2 else ("track" if active else "locked")
            lines.append({"kind": "cycle", "cycle": k, "t_us": k * 1_000_000, "mode": mode,
                          "scan_frame": k - 2 if k >= 3 else None, "commands": cmds})
        lines.insert(3, {"kind": "event", "t_us": 2_000_000, "event": "state", "text": "standby -> acquire",
                         "data": {"old": "standby", "new": "acquire"}})
        lines.append({"kind": "event", "t_us": 12_000_000, "event": "fallback", "text": "late scan",
                      "data": {}})
        lines.append({"kind": "event", "t_us": 5_000_000, "event": "site_refused",
                      "text": "subframe (0, 1) refused: outside the total field of view",
                      "data": {"index": [0, 1], "reason": "outside the total field of view"}})
        lines.append({"kind": "event", "t_us": (n_cycles - 2) * 1_000_000, "event": "state",
                      "text": "track -> locked", "data": {"old": "track", "new": "locked"}})
        lines.append({"kind": "stop", "cycles": n_cycles + 1})
        (d / "events.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    if scans:
        (d / "scans").mkdir(exist_ok=True)
        for frame in range(1, n_cycles - 3):
            t_us = (frame + 2) * 1_000_000
            sub = (0.5 + 0.2 * rng.standard_normal((3, 3, 100, 100))).astype(np.float32)
            np.savez(d / "scans" / f"scan_{frame:04d}.npz", subframes=sub, t_exposure_us=t_us,
                                request_id=frame, center_tan=np.zeros(2), half_width_tan=HALF_WIDTH_TAN)
    return d


def _image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} is not a readable image"
    return img


def _yellow_pixels(img: np.ndarray) -> int:
    r, g, b = (int(CHOICE_COLOR[k:k + 2], 16) for k in (1, 3, 5))
    diff = np.abs(img.astype(int) - np.array([b, g, r])).sum(axis=2)
    return int(np.count_nonzero(diff < 40))


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    """A complete run directory and its pictures, drawn once for the tests that look at them."""
    mp = pytest.MonkeyPatch()
    mp.setenv("AVGS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "avgs-cache"))
    try:
        d = _write_run(tmp_path_factory.mktemp("full") / "run")
        return d, make_run_plots(d)
    finally:
        mp.undo()


def test_a_full_run_directory_gives_the_three_pictures(full_run: tuple[Path, list[Path]]) -> None:
    d, out = full_run
    assert [p.name for p in out] == [TRAJECTORY_PNG, SENSOR_VIEWS_PNG, SITE_PATH_PNG]
    for p in out:
        assert p.parent == d and p.is_file()
        img = _image(p)
        assert img.shape[0] >= 600 and img.shape[1] >= 800, (p.name, img.shape)
        assert img.shape[0] <= 4000 and img.shape[1] <= 4000, (p.name, img.shape)
        assert float(img.std()) > 10.0, f"{p.name} looks blank"
    assert not list(d.glob("*.tmp.png"))


def test_the_chosen_subframes_are_outlined_only_when_there_is_a_choice(
        full_run: tuple[Path, list[Path]], tmp_path: Path) -> None:
    with_choice = _image(full_run[1][1])
    d = _write_run(tmp_path / "b", choose=False)
    without = _image(plot_sensor_views(load_run(d), d / SENSOR_VIEWS_PNG))  # type: ignore[arg-type]
    # 23 views, each with an outline (and most with an arrow) in the choice colour, against none.
    assert _yellow_pixels(with_choice) > 23 * 300
    assert _yellow_pixels(without) < 50


def test_a_partial_directory_still_gives_what_it_can(tmp_path: Path) -> None:
    d = _write_run(tmp_path / "partial", scans=False, events=False)
    out = make_run_plots(d)
    assert [p.name for p in out] == [TRAJECTORY_PNG, SITE_PATH_PNG]
    for p in out:
        assert _image(p).shape[0] >= 600
    # Scans and events but no simulator record (the simulator died): the views, and the chosen
    # sites over the map; no trajectory to draw.
    d2 = _write_run(tmp_path / "nosim", sim=False, n_cycles=10)
    assert [p.name for p in make_run_plots(d2)] == [SENSOR_VIEWS_PNG, SITE_PATH_PNG]


def test_an_empty_or_damaged_directory_never_raises(tmp_path: Path) -> None:
    assert make_run_plots(tmp_path / "does-not-exist") == []
    empty = tmp_path / "empty"
    empty.mkdir()
    assert make_run_plots(empty) == []
    d = _write_run(tmp_path / "damaged", n_cycles=10)
    (d / "sim.json").write_text("{not json")
    with open(d / "events.jsonl", "a") as f:
        f.write('{"kind": "cycle", "cycle": "x"}\n[1, 2]\n{"truncated": \n')
    (d / "scans" / "scan_0002.npz").write_bytes(b"garbage")
    np.savez(d / "scans" / "scan_0003.npz", subframes=np.zeros((5, 5), np.float32))
    (d / "scenario.json").write_text(json.dumps({"scenario": {"surface": {"preset": "no-such"}}}))
    out = make_run_plots(d)
    assert [p.name for p in out] == [SENSOR_VIEWS_PNG]  # 4 readable scans left; no trajectory, no map


def test_views_carry_the_altitude_and_side_at_exposure(full_run: tuple[Path, list[Path]]) -> None:
    from hil.plots import _load_view

    run = load_run(full_run[0])
    by_frame = {c.scan_frame: c for c in run.cycles if c.scan_frame is not None}
    frame, path = run.scans[4]
    v = _load_view(run, frame, path, by_frame)
    assert v is not None and v.t_s == pytest.approx(frame + 2)
    assert v.alt_m == pytest.approx(_alt(frame + 2), rel=1e-3)
    assert v.side_m == pytest.approx(2 * _alt(frame + 2) * HALF_WIDTH_TAN, rel=1e-3)
    assert v.cycle is not None and v.cycle.chosen_index == CHOICES[(frame + 2) % len(CHOICES)]
    assert v.refused == () and v.trouble is None
    refused = _load_view(run, *run.scans[2], by_frame)  # used by the cycle at 5 s
    assert refused is not None and refused.refused == ((0, 1),) and refused.trouble == "site refused"


def test_mosaic_puts_row_zero_on_top_and_column_zero_on_the_left() -> None:
    sub = np.zeros((3, 3, 4, 5), np.float32)
    for r in range(3):
        for c in range(3):
            sub[r, c] = 10 * r + c
    sub[0, 2, 1, 3] = -1.0
    img = mosaic(sub)
    assert img.shape == (12, 15)
    assert img[0, 14] == 2 and img[11, 0] == 20 and img[5, 7] == 11
    assert img[1, 2 * 5 + 3] == -1.0


def test_range_frame_is_along_the_first_horizontal_velocity(full_run: tuple[Path, list[Path]]) -> None:
    run = load_run(full_run[0])
    frame = range_frame(run)
    assert frame is not None
    assert math.degrees(frame.heading_rad) == pytest.approx(HEADING_DEG, abs=0.01)
    h = math.radians(HEADING_DEG)
    f = RangeFrame((1.0, 2.0), h)
    dr, cr = f.project(1.0 + 10 * math.cos(h), 2.0 + 10 * math.sin(h))
    assert float(dr) == pytest.approx(10.0) and float(cr) == pytest.approx(0.0, abs=1e-9)
    right = h + math.pi / 2  # to the right of the heading (clockwise from north)
    dr, cr = f.project(1.0 + 3 * math.cos(right), 2.0 + 3 * math.sin(right))
    assert float(dr) == pytest.approx(0.0, abs=1e-9) and float(cr) == pytest.approx(3.0)


def test_map_box_holds_the_points_and_stays_on_the_grid() -> None:
    from sim_bridge.surface.model import Surface

    s = Surface(np.zeros((101, 201), np.float32), np.ones((101, 201), np.float32), 0.5, (-25.0, -50.0))
    box = map_box(s, [0.0, 5.0], [-10.0, 10.0], margin_m=2.0, min_side_m=10.0)
    assert box is not None
    e0, e1, n0, n1 = box.extent(s)
    assert e0 <= -12.0 and e1 >= 12.0 and n0 <= -2.5 and n1 >= 7.5
    assert e1 - e0 < 26.0 and n1 - n0 < 12.0
    sq = map_box(s, [0.0, 5.0], [-10.0, 10.0], margin_m=2.0, min_side_m=10.0, square=True)
    assert sq is not None and (sq.i1 - sq.i0) == pytest.approx(sq.j1 - sq.j0, abs=2)
    clipped = map_box(s, [-100.0, 100.0], [-100.0, 100.0], margin_m=5.0, min_side_m=1.0)
    assert clipped is not None and (clipped.i0, clipped.i1, clipped.j0, clipped.j1) == (0, 101, 0, 201)
    assert map_box(s, [500.0], [500.0], margin_m=1.0, min_side_m=1.0) is None


def test_pick_keeps_the_first_and_last_and_the_order() -> None:
    assert _pick(5, MAX_VIEWS) == [0, 1, 2, 3, 4]
    p = _pick(100, MAX_VIEWS)
    assert p[0] == 0 and p[-1] == 99 and len(p) == MAX_VIEWS and p == sorted(set(p))


def test_the_map_uses_the_surface_seed_the_simulator_recorded(tmp_path: Path) -> None:
    from hil.plots import RunRecord, surface_seed

    run = RunRecord(tmp_path, scenario={"seed": 3}, sim={"seed": 3, "surface_seed": 9, "surface": {"seed": 11}})
    assert surface_seed(run) == 11
    run.sim = {"seed": 3, "surface_seed": 9}
    assert surface_seed(run) == 9
    run.sim = {"seed": 3}
    assert surface_seed(run, 5) == 5
    assert surface_seed(run) == 3


def test_plots_command_errors_name_the_directory(tmp_path: Path) -> None:
    from hil.cli import main

    assert main(["plots", str(tmp_path / "missing")]) == 2
    assert main(["plots", str(tmp_path)]) == 2


def test_pictures_drawn_in_parallel_are_the_serial_ones_pixel_for_pixel(
        full_run: tuple[Path, list[Path]], tmp_path: Path) -> None:
    d, out = full_run  # drawn in forked children (the default)
    parallel = {p.name: _image(p) for p in out}
    serial = make_run_plots(d, parallel=False)
    assert [p.name for p in serial] == [TRAJECTORY_PNG, SENSOR_VIEWS_PNG, SITE_PATH_PNG]
    for p in serial:
        assert np.array_equal(_image(p), parallel[p.name]), p.name


def test_a_drawing_child_that_fails_or_dies_costs_its_picture_only(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os
    import signal

    import hil.plots as plots

    def raises(run: Any, path: Path) -> Path:
        raise RuntimeError("boom")

    def dies(run: Any, path: Path) -> Path:
        path.write_bytes(b"half a picture")
        os.kill(os.getpid(), signal.SIGKILL)  # in the child it draws in
        raise AssertionError("not reached")

    d = _write_run(tmp_path / "run", n_cycles=10)
    pictures = dict(plots.PICTURES)
    monkeypatch.setattr(plots, "PICTURES", (("raises.png", raises), ("dies.png", dies),
                                            (SENSOR_VIEWS_PNG, pictures[SENSOR_VIEWS_PNG])))
    assert [p.name for p in make_run_plots(d)] == [SENSOR_VIEWS_PNG]
    # the first two ran in children (a SIGKILL here would have ended the test run), the last here
    assert (d / SENSOR_VIEWS_PNG).is_file() and not (d / "raises.png").exists()


def test_the_views_are_the_scans_pixel_for_pixel(tmp_path: Path) -> None:
    """Each view is its scan put on the picture unresampled: a scan of quadrants (black top left
    and bottom right, white elsewhere) comes out with its edges sharp on the pixel and upright."""
    from hil.plots import VIEW_GAP_PX, VIEW_HEADER_PX, VIEW_PX, VIEW_TITLE_PX

    d = _write_run(tmp_path / "run", choose=False)
    img = np.zeros((300, 300), np.float32)
    img[:150, 150:] = 1.0
    img[150:, :150] = 1.0
    sub = img.reshape(3, 100, 3, 100).transpose(0, 2, 1, 3)
    scans = sorted((d / "scans").glob("scan_*.npz"))
    for p in scans:
        with np.load(p) as z:
            t_us = int(z["t_exposure_us"])
        np.savez(p, subframes=sub, t_exposure_us=t_us, half_width_tan=HALF_WIDTH_TAN)
    out = plot_sensor_views(load_run(d), d / SENSOR_VIEWS_PNG)
    assert out is not None
    pic = _image(out)
    n = len(scans)
    cols = min(6, math.ceil(math.sqrt(n)))
    left = (pic.shape[1] - (cols * (VIEW_PX + VIEW_GAP_PX) - VIEW_GAP_PX)) // 2
    half = VIEW_PX // 2
    for k in (0, n - 1):  # the first view (no refusal, no trouble) and the last
        x0 = left + (k % cols) * (VIEW_PX + VIEW_GAP_PX)
        y0 = VIEW_HEADER_PX + (k // cols) * (VIEW_PX + VIEW_TITLE_PX) + VIEW_TITLE_PX
        tile = pic[y0:y0 + VIEW_PX, x0:x0 + VIEW_PX].astype(int)
        # away from the outline and the subframe grid lines (every VIEW_PX / 3)
        for rows, c_lo, c_hi in ((slice(90, 120), 0, 255), (slice(120, 150), 255, 0)):
            assert (tile[rows, 90:half] == c_lo).all(), (k, rows)
            assert (tile[rows, half:150] == c_hi).all(), (k, rows)
        assert (tile[10:70, 10:70] == 0).all() and (tile[10:70, 170:230] == 255).all(), k


def test_a_png_is_written_whole_or_not_at_all(tmp_path: Path) -> None:
    from hil.plots import _write_png

    path = tmp_path / "p.png"
    rgb = np.zeros((40, 60, 3), np.uint8)
    rgb[:, :, 0] = np.arange(60, dtype=np.uint8)[None, :]
    rgb[:, :, 1] = 200
    rgb[5, 7] = (1, 2, 3)
    assert _write_png(rgb, path) == path
    assert np.array_equal(_image(path), rgb)  # lossless, BGR as OpenCV reads it
    with pytest.raises(Exception):  # noqa: B017 - whatever the encoder raises
        _write_png(np.zeros((0, 0, 3), np.uint8), path)
    assert np.array_equal(_image(path), rgb)  # the last good picture stays
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.png"]


def _ink_box(buf: np.ndarray) -> tuple[int, int, int, int, int]:
    ink = 255 - buf[:, :, 0].astype(int)  # black text on white
    ys, xs = np.nonzero(ink > 40)
    return int(ys.min()), int(ys.max()), int(xs.min()), int(xs.max()), int(ink.sum())


@pytest.mark.parametrize("text, size, rotation", [("H 926 m   D 327 m", 9, 0), ("scan 25  t 34 s  (locked)", 8, 0),
                                                  ("altitude above ground (m)", 10, 90), ("two\nlines", 11, 0)])
def test_text_is_where_and_as_big_as_agg_draws_it(text: str, size: int, rotation: int) -> None:
    """The pictures' renderer draws each line of text in one piece: same size (so the same layout)
    and the same ink, within a pixel, as Agg's own glyph by glyph drawing."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from hil.plots import _figure, _Renderer

    bufs = []
    for fig in (_figure(3.0, 2.0), FigureCanvasAgg(Figure(figsize=(3.0, 2.0), dpi=100)).figure):
        fig.text(0.5, 0.5, text, fontsize=size, rotation=rotation, ha="center", va="center")
        fig.canvas.draw()
        bufs.append(np.asarray(fig.canvas.buffer_rgba()).copy())  # type: ignore[attr-defined]
    assert isinstance(_figure(1.0, 1.0).canvas.get_renderer(), _Renderer)  # type: ignore[attr-defined]
    assert _Renderer._fast
    fast, agg = _ink_box(bufs[0]), _ink_box(bufs[1])
    assert all(abs(a - b) <= 1 for a, b in zip(fast[:4], agg[:4], strict=True)), (fast, agg)
    assert fast[4] == pytest.approx(agg[4], rel=0.05)


@pytest.mark.parametrize("where", ["layout", "drawing"])
def test_text_falls_back_to_agg_when_the_fast_way_fails(where: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A Matplotlib without some FT2Font call, or whose Agg takes no bitmap: Agg's own text."""
    from dataclasses import replace

    from hil.plots import _figure, _Renderer

    line = _Renderer._line

    def broken(self: Any, *args: Any) -> Any:
        if where == "layout":
            raise AttributeError("no such FT2Font call")
        return replace(line(self, *args), bitmap=np.zeros((2, 2, 2)))  # type: ignore[arg-type]  # not a bitmap Agg takes

    monkeypatch.setattr(_Renderer, "_line", broken)
    monkeypatch.setattr(_Renderer, "_fast", True)
    fig = _figure(3.0, 2.0)
    fig.text(0.5, 0.5, "still drawn", fontsize=12, ha="center", va="center")
    fig.canvas.draw()
    assert not _Renderer._fast
    assert _ink_box(np.asarray(fig.canvas.buffer_rgba()))[4] > 10_000  # type: ignore[attr-defined]


def test_a_map_fills_its_axes_upright(tmp_path: Path) -> None:
    """The map artist puts its image (row 0 south) over the whole axes, north up."""
    from hil.plots import _AxesMap, _figure

    rgb = np.zeros((50, 80, 3), np.uint8)
    rgb[:25] = (255, 0, 0)  # south half red
    rgb[25:] = (0, 0, 255)  # north half blue
    fig = _figure(4.0, 3.0)
    ax = fig.add_axes((0.1, 0.1, 0.8, 0.8))
    ax.add_artist(_AxesMap(rgb))
    ax.set_axis_off()
    fig.canvas.draw()
    buf = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
    bb = ax.bbox
    top, bottom = buf.shape[0] - int(bb.y1) + 3, buf.shape[0] - int(bb.y0) - 3
    left, right = int(bb.x0) + 3, int(bb.x1) - 3
    assert (buf[top:top + 20, left:right, :3] == (0, 0, 255)).all()  # north at the top
    assert (buf[bottom - 20:bottom, left:right, :3] == (255, 0, 0)).all()
    assert (buf[top - 8, left:right, :3] == 255).all()  # nothing outside the axes
