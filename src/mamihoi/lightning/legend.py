"""The legend printed under every metrics table (``metrics.md``): what each column is, its unit, which way is
better, and why the ground truth scored against itself gets the values it gets.

Units and directions are read from the metric classes of :mod:`mamihoi.metrics` (``output_names``,
``output_units``, ``higher_is_better_by_key``), so a legend cannot disagree with the numbers above it; only the
one-line descriptions are written here, and the tests fail when a metric class gains an output without one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from mamihoi.format.protocol import WAYPOINT_FRAMES

__all__ = ["ColumnInfo", "column_info", "metrics_legend", "DESCRIPTIONS", "GROUND_TRUTH_NOTES"]

#: where the metric definitions are documented
METRICS_DOCS = "docs/metrics.md (paper Appendix B)"

#: one line per output key of the metric classes: what the number measures
DESCRIPTIONS: dict[str, str] = {
    "Ts_cm": "object centre-of-mass error at the first frame, against the given start position",
    "Te_cm": "object centre-of-mass error at the last valid frame, against the given end position",
    "Txy_cm": f"object centre-of-mass xy error at the waypoint frames {WAYPOINT_FRAMES}",
    "Hfeet_cm": "foot height: mean toe height above the ground plane (paper protocol) or the floor height "
                "estimated from the static toes (reference protocol)",
    "FS_cm": "foot sliding: height-weighted horizontal sliding of ankles and toes near the floor, per frame",
    "Cprec": "contact precision: share of predicted contact frames that are ground-truth contact frames, "
             "per sequence (0 when no frame is predicted in contact)",
    "Crec": "contact recall: share of ground-truth contact frames predicted in contact, per sequence",
    "CF1": "contact F1: harmonic mean of Cprec and Crec, per sequence",
    "Cpct": "share of frames with predicted contact (compare with the ground-truth row)",
    "Phand_cm": "hand penetration: depth of the hand points inside the object",
    "Dhand_cm": "hand-object distance on the ground-truth contact frames",
    "TSR": "task success rate (heuristic): object within 20 cm of its goal at the end and a hand within 15 cm "
           "of it while it moves",
    "MPJPE_cm": "root-relative mean per-joint position error against the ground truth",
    "Troot_cm": "root joint position error against the ground truth",
    "Tobj_cm": "object centre-of-mass error against the ground truth, all frames",
    "Oobj": "object rotation error ||R_pred R_gt^T - I||_F against the ground truth",
}

_GT_CONTACT = ("the share of sequences with at least one contact frame: 1 on each such sequence, 0 on a "
               "sequence without contact (empty denominators score 0, as lijiaman/chois_release "
               "evaluation_metrics.py, compute_metrics, does)")

#: why the ground truth scored against itself (prediction = target) gets what it gets
GROUND_TRUTH_NOTES: dict[str, str] = {
    "Ts_cm": "0: the given positions are the ground truth's own",
    "Te_cm": "0: the given positions are the ground truth's own",
    "Txy_cm": "0: the given positions are the ground truth's own",
    "Hfeet_cm": "its own toe height (toe joints sit above the floor), not 0",
    "FS_cm": "the sliding already in the data",
    "Cprec": _GT_CONTACT,
    "Crec": _GT_CONTACT,
    "CF1": _GT_CONTACT,
    "Cpct": "the data's own contact share: the value a model should match",
    "Phand_cm": "the penetration already in the data",
    "Dhand_cm": "small: the data's own hands on its own contact frames",
    "TSR": "1 unless the data's own hands leave the moving object by more than 15 cm",
    "MPJPE_cm": "0: compared with itself",
    "Troot_cm": "0: compared with itself",
    "Tobj_cm": "0: compared with itself",
    "Oobj": "0: compared with itself",
}

_DIRECTION = {True: "higher is better", False: "lower is better", None: "no better direction"}
_ARROW = {True: "↑", False: "↓", None: "·"}


@dataclass(frozen=True)
class ColumnInfo:
    """Metadata of one output key. ``unit``: ``"cm"`` (metres x 100) or ``"dimensionless"``;
    ``higher_is_better``: True, False or None (neither); ``metric``: the class that computes it."""

    name: str
    unit: str
    higher_is_better: bool | None
    metric: str

    @property
    def direction(self) -> str:
        return _DIRECTION[self.higher_is_better]


def column_info() -> dict[str, ColumnInfo]:
    """Every output key of every metric class of :mod:`mamihoi.metrics`, with its unit and direction."""
    import mamihoi.metrics  # noqa: F401  (imports every metric class)
    from mamihoi.metrics._base import SequenceMeanMetric

    classes, stack = [], list(SequenceMeanMetric.__subclasses__())
    while stack:
        cls = stack.pop(0)
        classes.append(cls)
        stack.extend(cls.__subclasses__())
    info: dict[str, ColumnInfo] = {}
    for cls in classes:
        if len(cls.output_units) != len(cls.output_names):
            raise ValueError(f"{cls.__name__}: output_units and output_names differ in length")
        for name, factor in zip(cls.output_names, cls.output_units):
            unit = {100.0: "cm", 1.0: "dimensionless"}.get(float(factor))
            if unit is None:
                raise ValueError(f"{cls.__name__}.{name}: no unit label for the factor {factor}; add one to "
                                 "mamihoi.lightning.legend.column_info")
            info.setdefault(name, ColumnInfo(name, unit, cls.higher_is_better_by_key.get(name), cls.__name__))
    return info


def metrics_legend(columns: Sequence[str], *, ground_truth_row: bool = False) -> str:
    """Markdown legend of ``columns`` (keys like ``"Te_cm"`` or ``"test/Te_cm"``): one bullet per column with
    its unit, direction and meaning, the ground-truth notes when the table has a ground-truth row, and a pointer
    to the metric documentation."""
    info = column_info()
    lines = [f"Columns (↓ lower is better, ↑ higher is better, · neither; definitions: {METRICS_DOCS}):", ""]
    for column in columns:
        key = column.rsplit("/", 1)[-1]
        meta = info.get(key)
        if meta is None:
            lines.append(f"- `{column}`: not a mamihoi.metrics output")
            continue
        what = DESCRIPTIONS.get(key, f"see {meta.metric} in mamihoi.metrics")
        lines.append(f"- `{column}` {_ARROW[meta.higher_is_better]} ({meta.unit}, {meta.direction}): {what}.")
    if ground_truth_row:
        lines += ["", "The ground-truth row scores the ground truth against itself:", ""]
        lines += [f"- `{c}`: {GROUND_TRUTH_NOTES[c.rsplit('/', 1)[-1]]}." for c in columns
                  if c.rsplit("/", 1)[-1] in GROUND_TRUTH_NOTES]
    return "\n".join(lines) + "\n"
