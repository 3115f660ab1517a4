import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mamihoi.body import rotations as R


def random_rotations(n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=g, dtype=dtype)
    return R.quaternion_to_matrix(q)


def is_rotation(m: torch.Tensor, atol=1e-6) -> bool:
    eye = torch.eye(3, dtype=m.dtype).expand_as(m)
    return torch.allclose(m @ m.transpose(-1, -2), eye, atol=atol) and torch.allclose(
        torch.linalg.det(m), torch.ones(m.shape[:-2], dtype=m.dtype), atol=atol
    )


def test_axis_angle_matches_scipy_including_tiny_angles():
    from scipy.spatial.transform import Rotation

    g = torch.Generator().manual_seed(3)
    direction = torch.nn.functional.normalize(torch.randn(400, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = torch.cat([torch.rand(200, generator=g, dtype=torch.float64) * math.pi,
                       10.0 ** -torch.linspace(2, 9, 200, dtype=torch.float64)])  # across the Taylor switch
    aa = direction * angle[:, None]
    expected = torch.from_numpy(Rotation.from_rotvec(aa.numpy()).as_matrix())
    torch.testing.assert_close(R.axis_angle_to_matrix(aa), expected, atol=1e-13, rtol=0)
    batched = aa.reshape(4, 100, 3)  # leading dimensions are kept
    assert R.axis_angle_to_matrix(batched).shape == (4, 100, 3, 3)


def test_axis_angle_known_values():
    m = R.axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    expected = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    assert torch.allclose(m, expected, atol=1e-12)
    assert torch.allclose(R.axis_angle_to_matrix(torch.zeros(3)), torch.eye(3))


def test_rotation_z_matches_axis_angle():
    angles = torch.linspace(-3, 3, 7, dtype=torch.float64)
    aa = torch.stack([torch.zeros_like(angles), torch.zeros_like(angles), angles], -1)
    assert torch.allclose(R.rotation_z(angles), R.axis_angle_to_matrix(aa), atol=1e-12)
    assert R.rotation_z(0.3).shape == (3, 3)


def test_matrix_axis_angle_round_trip_random_and_edge_cases():
    m = random_rotations(500)
    assert torch.allclose(R.axis_angle_to_matrix(R.matrix_to_axis_angle(m)), m, atol=1e-10)
    # near zero, exactly pi and near pi about several axes
    axes = torch.nn.functional.normalize(torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, -2, 3]],
                                                      dtype=torch.float64), dim=-1)
    for angle in (0.0, 1e-9, 1e-5, 1e-3, math.pi - 1e-6, math.pi):
        aa = axes * angle
        back = R.matrix_to_axis_angle(R.axis_angle_to_matrix(aa))
        assert torch.allclose(R.axis_angle_to_matrix(back), R.axis_angle_to_matrix(aa), atol=1e-9)
        if angle < 3.0:
            assert torch.allclose(back, aa, atol=1e-9)
        assert torch.allclose(back.norm(dim=-1), torch.full((4,), angle, dtype=torch.float64), atol=1e-6)


def test_gradients_finite_at_identity():
    aa = torch.zeros(2, 3, requires_grad=True)
    R.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()
    m = torch.eye(3).repeat(2, 1, 1).requires_grad_(True)
    R.matrix_to_axis_angle(m).sum().backward()
    assert torch.isfinite(m.grad).all()


def test_quaternion_round_trip_and_sign():
    m = random_rotations(300, seed=1)
    q = R.matrix_to_quaternion(m)
    assert (q[:, 0] >= 0).all()
    assert torch.allclose(R.quaternion_to_matrix(q), m, atol=1e-12)
    # Known quaternion: 90 degrees about z.
    qz = torch.tensor([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], dtype=torch.float64)
    assert torch.allclose(R.quaternion_to_matrix(qz), R.rotation_z(torch.tensor(math.pi / 2, dtype=torch.float64)),
                          atol=1e-12)
    # Half-turn about x: w = 0.
    half = torch.diag(torch.tensor([1.0, -1, -1], dtype=torch.float64))
    assert torch.allclose(R.matrix_to_quaternion(half).abs(), torch.tensor([0.0, 1, 0, 0], dtype=torch.float64))


def test_quaternion_multiply_is_matrix_product():
    a, b = torch.randn(10, 4, dtype=torch.float64), torch.randn(10, 4, dtype=torch.float64)
    assert torch.allclose(R.quaternion_to_matrix(R.quaternion_multiply(a, b)),
                          R.quaternion_to_matrix(a) @ R.quaternion_to_matrix(b), atol=1e-12)


def test_axis_angle_quaternion_consistent():
    aa = torch.randn(50, 3, dtype=torch.float64)
    assert torch.allclose(R.quaternion_to_matrix(R.axis_angle_to_quaternion(aa)), R.axis_angle_to_matrix(aa),
                          atol=1e-12)


def test_rot6d_round_trip_and_layout():
    m = random_rotations(200, seed=2)
    six = R.matrix_to_rot6d(m)
    assert torch.equal(six[:, :3], m[:, 0, :]) and torch.equal(six[:, 3:], m[:, 1, :])
    assert torch.allclose(R.rot6d_to_matrix(six), m, atol=1e-12)
    # Noisy 6D input still gives a proper rotation.
    noisy = six + 0.1 * torch.randn_like(six)
    assert is_rotation(R.rot6d_to_matrix(noisy), atol=1e-10)


def test_slerp_endpoints_midpoint_and_shortest_arc():
    q0 = R.axis_angle_to_quaternion(torch.tensor([0.0, 0, 0], dtype=torch.float64))
    q1 = R.axis_angle_to_quaternion(torch.tensor([0.0, 0, 2.0], dtype=torch.float64))
    assert torch.allclose(R.quaternion_slerp(q0, q1, 0.0), q0, atol=1e-12)
    assert torch.allclose(R.quaternion_slerp(q0, q1, 1.0), q1, atol=1e-12)
    mid = R.quaternion_slerp(q0, q1, torch.tensor(0.5, dtype=torch.float64))
    assert torch.allclose(R.quaternion_to_axis_angle(mid), torch.tensor([0.0, 0, 1.0], dtype=torch.float64),
                          atol=1e-12)
    # -q1 is the same rotation: slerp must take the short way and give the same midpoint rotation.
    mid_neg = R.quaternion_slerp(q0, -q1, 0.5)
    assert torch.allclose(R.quaternion_to_matrix(mid_neg), R.quaternion_to_matrix(mid), atol=1e-12)
    # Identical inputs (sin(theta) = 0) stay finite.
    assert torch.allclose(R.quaternion_slerp(q1, q1, 0.3), q1, atol=1e-12)
    # Batched t.
    ts = torch.linspace(0, 1, 5, dtype=torch.float64)
    out = R.quaternion_slerp(q0.expand(5, 4), q1.expand(5, 4), ts)
    assert torch.allclose(R.quaternion_to_axis_angle(out)[:, 2], 2.0 * ts, atol=1e-12)


def test_shape_errors_name_argument():
    with pytest.raises(ValueError, match="axis_angle"):
        R.axis_angle_to_matrix(torch.zeros(4))
    with pytest.raises(ValueError, match="rot6d"):
        R.rot6d_to_matrix(torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r"\[\.\.\., 3, 3\]"):
        R.matrix_to_quaternion(torch.zeros(3, 4))


vec3 = st.tuples(*[st.floats(-math.pi, math.pi, allow_nan=False) for _ in range(3)])


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_hypothesis_axis_angle_round_trip(v):
    aa = torch.tensor(v, dtype=torch.float64)
    m = R.axis_angle_to_matrix(aa)
    assert is_rotation(m, atol=1e-10)
    assert torch.allclose(R.axis_angle_to_matrix(R.matrix_to_axis_angle(m)), m, atol=1e-9)
    assert torch.allclose(R.quaternion_to_matrix(R.matrix_to_quaternion(m)), m, atol=1e-9)
    assert torch.allclose(R.rot6d_to_matrix(R.matrix_to_rot6d(m)), m, atol=1e-9)
    if aa.norm() < math.pi - 1e-3:
        assert torch.allclose(R.matrix_to_axis_angle(m), aa, atol=1e-8)
