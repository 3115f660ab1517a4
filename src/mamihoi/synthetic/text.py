"""One English sentence per sequence, from the action, the object's name and the transport path.

Directions are the person's own, at the moment the object starts moving: the object's displacement in that body
frame gives "forward" / "to the left" / "to the right" / "backward" (or combinations), and the change of the
body's heading over the transport gives "turning left / right" when it exceeds 30 degrees. A carry that keeps
its heading while the object goes sideways or behind says how the person walks ("stepping sideways", "walking
backwards"); a pull always says that the person pulls (or drags) it.
"""

from __future__ import annotations

import numpy as np

from mamihoi.synthetic.gait import forward_of_heading, left_of_heading

__all__ = ["direction_phrase", "turn_phrase", "describe", "GAITS"]

#: how the person walks the transport -> the words added to a carry's sentence
GAITS = {"forward": "", "sideways": " stepping sideways", "backwards": " walking backwards"}

_TEMPLATES = {
    "carry": ("Lift the {obj}, carry it {dir}{how} and put it down.",
              "Pick up the {obj}, move it {dir}{how}, then set it down.",
              "Carry the {obj} {dir}{how} and put it back on the floor."),
    "push": ("Push the {obj} {dir}.", "Push the {obj} {dir}, then let go of it.",
             "Walk while pushing the {obj} {dir}."),
    "pull": ("Pull the {obj} {dir}.", "Walk backwards and pull the {obj} {dir}.",
             "Drag the {obj} {dir} while walking backwards."),
}
_TURNING = {
    "carry": ("Lift the {obj}, carry it {dir} while turning {side}, and put it down.",
              "Pick up the {obj}, turn {side} while carrying it {dir}, then set it down."),
    "push": ("Push the {obj} {dir}, turning it to the {side}.",
             "Push the {obj} {dir} and steer it to the {side}."),
    "pull": ("Pull the {obj} {dir}, turning to the {side}.", "Walk backwards pulling the {obj} {dir} and turn {side}."),
}


def direction_phrase(displacement: np.ndarray, yaw: float) -> str:
    """Words for a floor ``displacement [2]`` seen by a body with ``yaw`` (rest facing -y, left +x)."""
    forward = float(displacement @ forward_of_heading(np.array(yaw)))
    left = float(displacement @ left_of_heading(np.array(yaw)))
    angle = np.degrees(np.arctan2(left, forward))
    side = "left" if angle > 0 else "right"
    a = abs(angle)
    if a <= 25:
        return "forward"
    if a <= 65:
        return f"forward and to the {side}"
    if a <= 115:
        return f"to the {side}"
    if a <= 155:
        return f"backward and to the {side}"
    return "backward"


def turn_phrase(yaw_change: float, threshold_deg: float = 30.0) -> str | None:
    """``"left"`` / ``"right"`` for a heading change beyond the threshold (counter-clockwise = left), else None."""
    if abs(np.degrees(yaw_change)) < threshold_deg:
        return None
    return "left" if yaw_change > 0 else "right"


def describe(action: str, object_display: str, displacement: np.ndarray, start_yaw: float, yaw_change: float,
             rng: np.random.Generator, gait: str = "forward") -> str:
    """A sentence for ``action`` on the object named ``object_display``.

    Args:
        displacement: ``[2]`` the object's floor displacement over the sequence, metres.
        start_yaw: the body's yaw when the object starts moving; yaw_change: its heading change while moving.
        rng: picks one of the phrasings.
        gait: how the person walks a carry (a key of :data:`GAITS`; pushes walk forward, pulls backwards).
    """
    if action not in _TEMPLATES:
        raise ValueError(f"describe: unknown action {action!r}; expected one of {sorted(_TEMPLATES)}")
    if gait not in GAITS:
        raise ValueError(f"describe: unknown gait {gait!r}; expected one of {sorted(GAITS)}")
    direction = direction_phrase(np.asarray(displacement, np.float64), float(start_yaw))
    side = turn_phrase(float(yaw_change))
    options = _TEMPLATES[action] if side is None else _TURNING[action]
    template = options[int(rng.integers(len(options)))]
    return template.format(obj=object_display, dir=direction, side=side, how=GAITS[gait] if action == "carry" else "")
