"""The opt-in held-out shapes of the synthetic generator: only in the test split, new geometry, graspable."""

import numpy as np

from mamihoi.data.fullbody import read_fullbody
from mamihoi.synthetic import CATALOG, generate_dataset
from mamihoi.synthetic.objects import unseen_objects


def test_unseen_shapes_only_in_test_split(tmp_path):
    summary = generate_dataset(tmp_path, num_sequences=6, seed=1, sdf_grid_dim=8, test_fraction=0.5,
                               unseen_objects=2)
    data = read_fullbody(tmp_path)
    train = {r.object_name for r in data.splits["train"]}
    test = {r.object_name for r in data.splits["test"]}
    assert summary.unseen_objects and set(summary.unseen_objects) <= test
    assert not train & set(summary.unseen_objects)
    assert all((tmp_path / "captured_objects" / f"{n}_cleaned_simplified.obj").is_file() for n in test)


def test_unseen_shapes_are_stretched_catalogue_objects():
    specs = unseen_objects(3, seed=0)
    assert len({s.name for s in specs}) == 3 and all("_" not in s.name for s in specs)
    for spec in specs:
        base = CATALOG[spec.name.split("unseen")[0]]
        stretch = (spec.bounds()[1] - spec.bounds()[0]) / (base.bounds()[1] - base.bounds()[0])
        assert not np.allclose(stretch, stretch[0], atol=1e-3)  # new proportions, not a uniform rescale
        # a point of each grasp lies on the stretched surface (|SDF| ~ 0): the grasp rules moved with the shape
        for action in spec.actions:
            assert np.abs(spec.sdf(spec.grasp(action).points)).max() < 1e-6
    assert unseen_objects(0) == ()
