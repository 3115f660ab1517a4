"""Hysteresis labels, sentences and subjects."""

import numpy as np
import pytest

from mamihoi.synthetic.labels import hysteresis
from mamihoi.synthetic.subjects import TEST_SUBJECTS, make_subject
from mamihoi.synthetic.text import describe, direction_phrase, turn_phrase
from mamihoi.synthetic.body import BodyGeometry


def _hysteresis_loop(d, on, off):
    state = d[0] < 0.5 * (on + off)
    out = []
    for x in d:
        if x < on:
            state = True
        elif x > off:
            state = False
        out.append(state)
    return np.array(out)


def test_hysteresis_matches_a_frame_loop():
    rng = np.random.default_rng(0)
    d = np.cumsum(rng.normal(0, 0.01, size=(500, 3)), axis=0) + 0.02
    got = hysteresis(d, 0.01, 0.03)
    for k in range(3):
        np.testing.assert_array_equal(got[:, k], _hysteresis_loop(d[:, k], 0.01, 0.03))
    with pytest.raises(ValueError, match="on < off"):
        hysteresis(d, 0.03, 0.01)


def test_directions_are_the_persons_own():
    # Body yaw 0 faces -y with the left at +x.
    assert direction_phrase(np.array([0.0, -1.0]), 0.0) == "forward"
    assert direction_phrase(np.array([1.0, 0.0]), 0.0) == "to the left"
    assert direction_phrase(np.array([-1.0, 0.0]), 0.0) == "to the right"
    assert direction_phrase(np.array([0.0, 1.0]), 0.0) == "backward"
    assert direction_phrase(np.array([0.7, -0.7]), 0.0) == "forward and to the left"
    # Turned by 90 degrees (facing +x), +x is forward.
    assert direction_phrase(np.array([1.0, 0.0]), np.pi / 2) == "forward"
    assert turn_phrase(np.radians(60)) == "left" and turn_phrase(np.radians(-60)) == "right"
    assert turn_phrase(np.radians(10)) is None


def test_sentences_name_the_action_and_object():
    rng = np.random.default_rng(0)
    s = describe("carry", "small box", np.array([1.0, 0.0]), 0.0, np.radians(70), rng)
    assert "small box" in s and "left" in s and s.endswith(".")
    s = describe("pull", "white chair", np.array([0.0, 1.0]), 0.0, 0.0, rng)
    assert "white chair" in s and "backward" in s and s.split()[0] in ("Pull", "Walk", "Drag")
    with pytest.raises(ValueError, match="unknown action"):
        describe("throw", "box", np.zeros(2), 0.0, 0.0, rng)


def test_a_carry_that_keeps_its_heading_says_how_the_person_walks():
    """Sideways or behind without turning: the sentence says "stepping sideways" / "walking backwards" next to the
    direction; a pull is a pull whatever the gait argument (its templates say so)."""
    rng = np.random.default_rng(0)
    for _ in range(6):  # every phrasing
        side = describe("carry", "large box", np.array([-1.0, 0.0]), 0.0, 0.0, rng, gait="sideways")
        assert "to the right stepping sideways" in side, side
        back = describe("carry", "large box", np.array([0.0, 1.0]), 0.0, 0.0, rng, gait="backwards")
        assert "backward walking backwards" in back, back
        pull = describe("pull", "white chair", np.array([0.0, 1.0]), 0.0, 0.0, rng, gait="backwards")
        assert pull.split()[0] in ("Pull", "Walk", "Drag") and "stepping" not in pull, pull
    with pytest.raises(ValueError, match="unknown gait"):
        describe("carry", "box", np.zeros(2), 0.0, 0.0, rng, gait="hopping")


def test_subjects_are_deterministic_and_varied():
    a, b = make_subject(3, seed=0), make_subject(3, seed=0)
    np.testing.assert_array_equal(a.rest_offsets, b.rest_offsets)
    others = [make_subject(i, seed=0) for i in range(1, 18)]
    heights = [BodyGeometry(s.rest_offsets).leg_length.mean() for s in others]
    assert np.ptp(heights) > 0.03
    assert {s.split for s in others} == {"train", "test"}
    assert all(s.split == "test" for s in others if s.subject_id in TEST_SUBJECTS)
    assert a.betas.shape == (1, 16) and a.rest_offsets.dtype == np.float32
    with pytest.raises(ValueError, match="1..17"):
        make_subject(18, seed=0)
