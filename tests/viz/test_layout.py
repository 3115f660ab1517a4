"""Preview layout: framing contains every drawn point, titles fit, contact frames, small GIFs."""

from __future__ import annotations

import numpy as np
import pytest

from mamihoi.viz.layout import contact_frames, fit_view, frame_limits, title_width, wrap_title, write_gif


@pytest.mark.parametrize("seed", range(5))
def test_frame_limits_contain_every_point_with_margin_and_floor(seed) -> None:
    rng = np.random.default_rng(seed)
    joints = rng.normal(size=(30, 24, 3)) * rng.uniform(0.01, 3.0, size=3) + rng.normal(size=3) * 5
    cloud = rng.normal(size=(30, 50, 3)) + 2.0
    waypoints = rng.normal(size=(5, 3))
    waypoints[1:4, 2] = np.nan  # only xy given: not a point to frame
    lo, hi = frame_limits(joints, cloud, waypoints, margin=0.1, min_extent=0.6)
    points = np.concatenate([joints.reshape(-1, 3), cloud.reshape(-1, 3), waypoints[[0, 4]]])
    assert (points - 0.1 >= lo - 1e-12).all() and (points + 0.1 <= hi + 1e-12).all()
    assert lo[2] <= 0.0 and (hi - lo >= 0.6 - 1e-12).all()
    tight = points.max(0) + 0.1 - np.minimum(points.min(0) - 0.1, [np.inf, np.inf, 0.0])
    np.testing.assert_allclose(hi - lo, np.maximum(tight, 0.6))  # no more than needed
    with pytest.raises(ValueError, match="no finite point"):
        frame_limits(np.full((2, 3), np.nan))


@pytest.mark.parametrize("elevation, azimuth", [(22.0, -60.0), (10.0, 30.0), (60.0, 135.0)])
def test_fit_view_shows_every_point_and_fills_the_panel(elevation, azimuth) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d import proj3d

    rng = np.random.default_rng(1)
    points = rng.normal(size=(400, 3)) * [1.5, 0.3, 0.5] + [3.0, -2.0, 1.0]
    figure = Figure(figsize=(4, 3), dpi=50)
    FigureCanvasAgg(figure)
    axis = figure.add_axes((0.0, 0.0, 1.0, 1.0), projection="3d")
    axis.view_init(elev=elevation, azim=azimuth)
    lo, hi = frame_limits(points)
    fit_view(axis, lo, hi, fill=0.9)
    figure.canvas.draw()
    x, y, _ = proj3d.proj_transform(*points.T, axis.get_proj())
    pixels = axis.transData.transform(np.stack([x, y], axis=1))
    box = axis.bbox
    assert (pixels[:, 0] >= box.x0).all() and (pixels[:, 0] <= box.x1).all()
    assert (pixels[:, 1] >= box.y0).all() and (pixels[:, 1] <= box.y1).all()
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1)
    cx, cy, _ = proj3d.proj_transform(*corners, axis.get_proj())
    span = np.ptp(axis.transData.transform(np.stack([cx, cy], axis=1)), axis=0)
    # fills the panel (the projected box is a little off the axes centre, hence not exactly 0.9), never more
    assert 0.8 <= max(span[0] / box.width, span[1] / box.height) <= 0.9 + 1e-6


def test_wrapped_titles_fit_the_figure() -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    text = ("sub16_largebox_027: Lift the large box, turn around while turning right and carry it to the table "
            "by the window, then put it down gently WITHOUT dropping it on the floor")
    for width_inches in (2.5, 4.0, 7.2):
        lines = wrap_title(text, title_width(width_inches, 9.0)).split("\n")
        figure = Figure(figsize=(width_inches, 2), dpi=100)
        canvas = FigureCanvasAgg(figure)
        for line in lines:
            label = figure.text(0.5, 0.5, line, ha="center", fontsize=9)
            extent = label.get_window_extent(canvas.get_renderer())
            assert extent.x0 >= 0 and extent.x1 <= width_inches * 100, (width_inches, line)
    assert wrap_title("turning right", 40) == "turning right"  # short titles are kept whole
    wrapped = wrap_title(text, 30, max_lines=2).split("\n")
    assert len(wrapped) == 2 and all(len(line) <= 30 for line in wrapped) and wrapped[1].endswith("…")
    assert " ".join(wrap_title(text, 30, max_lines=10).split("\n")) == text  # nothing lost when it fits


def test_contact_frames_come_from_the_contact_channels() -> None:
    contacts = np.zeros((8, 4))
    contacts[2:5, 0] = 0.9  # left hand on frames 2, 3, 4
    contacts[6, 1] = 0.51
    contacts[:, 2] = 1.0  # left foot always down
    contacts[3, 3] = 0.5  # exactly the threshold: not contact
    marked = contact_frames(contacts, 8)
    assert [list(np.flatnonzero(marked[:, c])) for c in range(4)] == [[2, 3, 4], [6], list(range(8)), []]
    assert not contact_frames(None, 8).any() and contact_frames(None, 8).shape == (8, 4)
    with pytest.raises(ValueError, match=r"expected contacts \[8, 4\]"):
        contact_frames(contacts[:, :2], 8)


def test_gif_of_a_small_case_stays_small(tmp_path) -> None:
    import imageio.v3 as iio

    rng = np.random.default_rng(0)
    base = np.full((120, 160, 3), 255, dtype=np.uint8)
    images = []
    for t in range(20):  # a moving square on white: most pixels never change
        image = base.copy()
        image[40:60, 5 * t:5 * t + 20] = (30, 90, 220)
        image[100:104] = rng.integers(0, 255, size=(4, 160, 3))
        images.append(image)
    path = write_gif(tmp_path / "a.gif", images, fps=10, colours=16)
    read = iio.imread(path, index=None)
    assert read.shape == (20, 120, 160, 3)
    assert path.stat().st_size < 40_000  # 20 raw frames are 1.15 MB
    np.testing.assert_allclose(read[3, 50, 20], (30, 90, 220), atol=12)  # the square, in a palette colour
