"""Windows of a generated set show manipulation, and the sentences say what the motion does.

Everything is measured from the files on disk (``read_fullbody``), the way a model sees the data.
"""

import re

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from mamihoi.data.fullbody import read_fullbody
from mamihoi.data.objects import mesh_path
from mamihoi.synthetic import generate_dataset, get_object
from mamihoi.synthetic.text import describe, direction_phrase, turn_phrase
from mamihoi.synthetic.window_stats import (
    SECTORS, WindowInteraction, dataset_window_stats, directions, main, max_sector_share, summarize,
    window_interaction,
)

WINDOW, STRIDE, MIN_LENGTH = 120, 30, 30  # WindowConfig defaults


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("windows")
    generate_dataset(root, num_sequences=48, seed=0, sdf_grid_dim=8, test_fraction=0.25)
    return root


@pytest.fixture(scope="module")
def data(root):
    return read_fullbody(root)


def _centres(root, record) -> np.ndarray:
    """Object centre ``[T, 3]``: scale * R @ (rest vertex mean) + t, the vertex mean taken from the .obj file."""
    mean = trimesh.load(mesh_path(root, record.object_name), force="mesh", process=False).vertices.mean(0)
    return record.obj_scale * np.einsum("tij,j->ti", record.obj_rot, mean) + record.obj_trans


def _windows(num_frames: int, train: bool) -> list[tuple[int, int]]:
    """(start, valid length) of one sequence's windows: test = the first window; train = starts every STRIDE
    frames while at least MIN_LENGTH frames remain (the padded tail windows of ``WindowConfig``)."""
    if not train:
        return [(0, min(num_frames, WINDOW))]
    return [(s, min(num_frames - s, WINDOW)) for s in range(0, num_frames - MIN_LENGTH + 1, STRIDE)]


def test_window_measures_match_a_loop_over_windows(root, data):
    stats = dataset_window_stats(root)
    for split in ("train", "test"):
        s = stats[split]
        expected = []
        for i, record in enumerate(data.splits[split]):
            centre = _centres(root, record)
            hand = record.contacts[:, :2].max(axis=1) > 0.5
            for start, length in _windows(record.num_frames, split == "train"):
                c = centre[start:start + length]
                distance = max(float(np.linalg.norm(p - c[0])) for p in c)
                floor = [float(np.linalg.norm(p[:2] - c[0, :2])) for p in c]
                move = c[int(np.argmax(floor)), :2] - c[0, :2]
                # the release's heading rule: the floor direction of the pelvis' x axis (its left); forward is
                # that turned by -90 degrees
                left = Rotation.from_rotvec(record.root_orient[start]).apply([1.0, 0.0, 0.0])[:2]
                forward = np.array([left[1], -left[0]])
                angle = np.degrees(np.arctan2(move @ left, move @ forward))  # from forward, counter-clockwise
                expected.append((i, start, length, hand[start:start + length].mean(), distance, max(floor), angle))
        got = list(zip(s.seq_index, s.start, s.length, s.contact_fraction, s.displacement, s.floor_displacement,
                       s.direction))
        assert len(got) == len(expected)
        for g, e in zip(got, expected):
            assert g[:3] == e[:3]
            np.testing.assert_allclose(g[3:6], e[3:6], atol=1e-5)
            if e[5] > 0.05:  # the angle of a window that moves the object on the floor
                assert abs((g[6] - e[6] + 180.0) % 360.0 - 180.0) < 0.01, (g, e)


def test_most_windows_show_contact_and_a_moving_object(root):
    stats = dataset_window_stats(root)
    assert len(stats["test"].seq_index) == 12
    for split in ("train", "test"):
        row = summarize(stats[split], contact_fraction=0.2, displacement=0.3)
        assert row.contact_share >= 0.7, (split, row)
        assert row.displaced_share >= 0.6, (split, row)


def _body_axes(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """(forward, left) floor axes of a body turned by ``yaw`` about +z from the rest pose (facing -y, left +x),
    by rotating the rest axes (independent of ``mamihoi.synthetic.gait``)."""
    turn = Rotation.from_euler("z", yaw)
    return turn.apply([0.0, -1.0, 0.0])[:2], turn.apply([1.0, 0.0, 0.0])[:2]


#: a displacement at this angle (degrees, counter-clockwise from the body's forward) is described so: the centre of
#: each word's sector, where no threshold is in doubt
_KNOWN_DIRECTIONS = {0.0: "forward", 45.0: "forward and to the left", 90.0: "to the left",
                     135.0: "backward and to the left", 180.0: "backward", -135.0: "backward and to the right",
                     -90.0: "to the right", -45.0: "forward and to the right"}


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -150.0])
def test_direction_phrase_of_known_geometry(yaw_deg):
    """A displacement built at a known angle in the body frame gets that angle's words, whichever way the body
    faces; a straight carry along +x by a body facing +x is "forward", and seen by the rest pose "to the left"."""
    forward, left = _body_axes(np.radians(yaw_deg))
    for angle, words in _KNOWN_DIRECTIONS.items():
        a = np.radians(angle)
        move = 1.5 * (np.cos(a) * forward + np.sin(a) * left)
        assert direction_phrase(move, np.radians(yaw_deg)) == words, (yaw_deg, angle)
    along_x = np.array([2.0, 0.0])
    assert direction_phrase(along_x, np.radians(90.0)) == "forward"
    assert direction_phrase(along_x, 0.0) == "to the left"
    assert direction_phrase(along_x, np.pi) == "to the right"


def test_turn_phrase_and_sentence_of_a_quarter_turn():
    """A heading change of +90 degrees (counter-clockwise seen from above) is a left turn, -90 a right one, 10
    degrees none; the sentence of a forward carry with a left quarter turn says both."""
    assert turn_phrase(np.pi / 2) == "left" and turn_phrase(-np.pi / 2) == "right"
    assert turn_phrase(np.radians(10.0)) is None
    rng = np.random.default_rng(0)
    for _ in range(8):  # every phrasing
        text = describe("carry", "box", np.array([2.0, 0.0]), np.pi / 2, np.pi / 2, rng)
        assert "box" in text and _DIRECTION.findall(_TURN.sub("", text)) == ["forward"], text
        assert _TURN.search(text).group(1) == "left", text
        straight = describe("push", "box", np.array([0.0, 1.0]), 0.0, 0.0, rng)
        assert _TURN.search(straight) is None and _DIRECTION.findall(straight) == ["backward"], straight


def _means(words: str, angle: float) -> bool:
    """Whether ``words`` can describe a displacement at ``angle`` degrees (counter-clockwise from forward): the
    quadrants the words name, wider than any threshold the generator may pick."""
    side = {"left": 1.0, "right": -1.0}.get(words.rsplit(" ", 1)[-1], 0.0)
    if words == "forward":
        return abs(angle) < 45.0
    if words == "backward":
        return abs(angle) > 135.0
    if words.startswith("forward and"):
        return 0.0 < side * angle < 90.0
    if words.startswith("backward and"):
        return 90.0 < side * angle < 180.0
    return 45.0 < side * angle < 135.0  # "to the left / right"


_TURN = re.compile(r"(?:turn(?:ing)?(?: it)?|steer it) (?:to the )?(left|right)")
_DIRECTION = re.compile(r"\b(forward and to the (?:left|right)|backward and to the (?:left|right)|to the (?:left|right)"
                        r"|forward|backward)\b")


def test_sentences_match_what_the_motion_does(root, data):
    actions = set()
    for record in data.splits["train"] + data.splits["test"]:
        text = record.text
        assert get_object(record.object_name).display in text
        action = ("carry" if re.match(r"(Lift|Pick up|Carry) ", text) else
                  "push" if re.match(r"(Push|Walk while pushing) ", text) else
                  "pull" if re.match(r"(Pull|Walk backwards|Drag) ", text) else None)
        assert action is not None, text
        actions.add(action)
        centre = _centres(root, record)
        held = np.flatnonzero(record.contacts[:, :2].max(axis=1) > 0.5)
        first, last = held[0], held[-1]
        # The person's frame at the grasp: the pelvis' left axis (rest +x; facing is rest -y).
        left = Rotation.from_rotvec(record.root_orient[first]).apply([1.0, 0.0, 0.0])[:2]
        left /= np.linalg.norm(left)
        forward = np.array([left[1], -left[0]])
        move = centre[last, :2] - centre[first, :2]
        angle = np.degrees(np.arctan2(move @ left, move @ forward))
        assert np.linalg.norm(move) > 0.3, text
        assert abs(centre[-1, 2] - centre[0, 2]) < 0.01, text  # put down / left on the floor where it stood
        pelvis = record.trans[last, :2] - record.trans[first, :2]
        if action == "carry":
            assert centre[:, 2].max() - centre[0, 2] > 0.10, text  # lifted
            if "stepping sideways" in text:  # the person moves within 45 degrees of their own side (+ slack)
                assert abs(pelvis @ forward) < 0.75 * np.linalg.norm(pelvis), text
            if "walking backwards" in text:
                assert pelvis @ forward < -0.3, text
        else:
            assert np.ptp(centre[:, 2]) < 0.01, text  # stays on the floor
            assert (pelvis @ forward > 0.2) == (action == "push"), text  # pulling: the person walks backwards
            assert (abs(angle) < 90) == (action == "push"), text
        turn = _TURN.search(text)
        rest = _TURN.sub("", text)
        words = _DIRECTION.findall(rest)
        assert len(words) == 1, text
        assert _means(words[0], angle), (text, angle)
        yaw = np.unwrap(np.arctan2(record.obj_rot[:, 1, 0], record.obj_rot[:, 0, 0]))
        change = np.degrees(yaw[last] - yaw[first])
        if turn is None:
            assert abs(change) < 35.0, (text, change)
        else:
            assert abs(change) > 25.0 and (change > 0) == (turn.group(1) == "left"), (text, change)
    assert actions == {"carry", "push", "pull"}
    texts = " ".join(r.text for r in data.splits["train"] + data.splits["test"])
    assert "stepping sideways" in texts and "walking backwards" in texts


def test_first_windows_show_the_action_named(root, data):
    """A test window is a sequence's first 4 s: nearly all of them must already show the sentence's verb
    happening (hands on the object for >= 20 % of it; lifted > 10 cm, or pushed / pulled > 20 cm)."""
    shown = []
    for record in data.splits["test"]:
        centre = _centres(root, record)[:WINDOW]
        hand = record.contacts[:WINDOW, :2].max(axis=1) > 0.5
        if record.text.startswith(("Lift", "Pick up", "Carry")):
            moved = centre[:, 2].max() - centre[0, 2] > 0.10
        else:
            moved = np.linalg.norm(centre[:, :2] - centre[0, :2], axis=-1).max() > 0.2
        shown.append(bool(hand.mean() >= 0.2 and moved))
    assert np.mean(shown) >= 0.9, shown


def test_command_line_prints_a_row_per_split(root, capsys):
    assert main(["--root", str(root)]) == 0
    out = capsys.readouterr().out
    stats = dataset_window_stats(root)
    for split in ("train", "test"):
        row = summarize(stats[split])
        line = next(line for line in out.splitlines() if line.startswith(split))
        assert line.split()[1:3] == [str(row.windows), f"{100 * row.contact_share:.1f}"]


def test_max_sector_share_is_the_best_placement_of_the_sector():
    """Against a brute force over placements every 0.1 degree (the best sector starts at an angle, so 0.1-degree
    angles make the grid exact), on the circle: a cluster across +-180 counts as one."""
    rng = np.random.default_rng(0)
    for angles in (np.round(rng.uniform(-180, 180, 50), 1), np.round(rng.normal(175, 20, 40), 1),
                   np.array([-179.0, 179.0, 0.0]), np.array([10.0])):
        starts = np.arange(0.0, 360.0, 0.1)
        off = np.mod(angles[None] - starts[:, None] + 1e-9, 360.0)
        brute = float((off <= 90.0 + 2e-9).sum(1).max() / len(angles))
        assert max_sector_share(angles) == pytest.approx(brute), angles
    assert max_sector_share(np.array([-179.0, 179.0, 0.0])) == pytest.approx(2 / 3)
    assert max_sector_share(np.array([])) == 0.0


def test_direction_shares_count_the_windows_that_move_on_the_floor():
    """Only windows moving > 30 cm across the floor count (a lift does not); each sector is centred on its
    direction (+-45 degrees)."""
    floor = np.array([0.5, 0.5, 0.5, 0.5, 0.1, 0.9])
    angle = np.array([10.0, -40.0, 90.0, 180.0, 90.0, -100.0])
    stats = WindowInteraction(seq_index=np.zeros(6, int), start=np.zeros(6, int), length=np.full(6, 120),
                              contact_fraction=np.ones(6), displacement=np.maximum(floor, 0.6),
                              floor_displacement=floor, direction=angle, seq_names=["s"])
    d = directions(stats, displacement=0.3)
    assert d.moving == 5 and list(d.shares) == list(SECTORS)
    assert d.shares == pytest.approx({"forward": 0.4, "left": 0.2, "backward": 0.2, "right": 0.2})
    assert d.max_sector == pytest.approx(0.4)


def test_objects_move_in_every_direction_relative_to_the_body(root):
    """No 90-degree sector holds more than 40 % of the windows that move the object > 30 cm on the floor (a data
    set where nearly every window moved it ahead of the body taught a model to push forward whatever the path);
    pulls and backward carries, sideways carries to either side each hold at least 10 %."""
    stats = dataset_window_stats(root)
    moving = np.concatenate([s.direction[s.floor_displacement > 0.3] for s in stats.values()])
    assert len(moving) > 200
    assert max_sector_share(moving) <= 0.40
    for split, s in stats.items():
        shares = directions(s).shares
        assert min(shares.values()) >= 0.10 or split == "test", (split, shares)


def test_an_empty_split_is_a_clear_error(data):
    empty = type(data)(root=data.root, splits={"train": data.splits["train"], "test": []})
    with pytest.raises(ValueError, match="split 'test' has no sequences"):
        window_interaction(empty, "test", {})
