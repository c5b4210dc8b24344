"""Quaternion helpers against hand-derived rotations and reference formulas."""

from __future__ import annotations

import math

import pytest
import torch

from uavrl.physics.rotations import (
    matrix_rotate,
    matrix_rotate_inverse,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_euler,
    quat_identity,
    quat_integrate,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_rotate_inverse,
    quat_to_euler,
    quat_to_rotation_matrix,
    quat_to_rotation_rows,
)

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("single_torch_thread")


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _random_quats(n: int, seed: int = 0, dtype=F64) -> torch.Tensor:
    return quat_normalize(torch.randn(n, 4, generator=_gen(seed), dtype=dtype))


def _hamilton_reference(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    return torch.stack(
        (
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ),
        dim=-1,
    )


def _euler_matrix_reference(roll: float, pitch: float, yaw: float) -> torch.Tensor:
    """R = Rz(yaw) Ry(pitch) Rx(roll), written out element by element."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    rz = torch.tensor([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]], dtype=F64)
    ry = torch.tensor([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]], dtype=F64)
    rx = torch.tensor([[1, 0, 0], [0, cr, -sr], [0, sr, cr]], dtype=F64)
    return rz @ ry @ rx


def test_hamilton_product_matches_reference_formula():
    a, b = _random_quats(50, 1), _random_quats(50, 2)
    torch.testing.assert_close(quat_mul(a, b), _hamilton_reference(a, b), atol=1e-12, rtol=0)
    # i * j = k, j * i = -k
    i = torch.tensor([0.0, 1, 0, 0], dtype=F64)
    j = torch.tensor([0.0, 0, 1, 0], dtype=F64)
    torch.testing.assert_close(quat_mul(i, j), torch.tensor([0.0, 0, 0, 1], dtype=F64))
    torch.testing.assert_close(quat_mul(j, i), torch.tensor([0.0, 0, 0, -1], dtype=F64))


def test_hand_checked_rotations_in_ned_frd():
    ex = torch.tensor([1.0, 0.0, 0.0], dtype=F64)
    ey = torch.tensor([0.0, 1.0, 0.0], dtype=F64)
    # yaw +90 deg: nose (body x) points east
    q = quat_from_euler(0.0, 0.0, math.pi / 2).double()
    torch.testing.assert_close(quat_rotate(q, ex), ey, atol=1e-7, rtol=0)
    # pitch +30 deg (nose up): body x -> (cos30, 0, -sin30) in NED (up is -z)
    q = quat_from_euler(0.0, math.radians(30), 0.0).double()
    expected = torch.tensor([math.cos(math.radians(30)), 0.0, -0.5], dtype=F64)
    torch.testing.assert_close(quat_rotate(q, ex), expected, atol=1e-7, rtol=0)
    # roll +90 deg (right wing down): body y (right) -> world down
    q = quat_from_euler(math.pi / 2, 0.0, 0.0).double()
    torch.testing.assert_close(
        quat_rotate(q, ey), torch.tensor([0.0, 0.0, 1.0], dtype=F64), atol=1e-7, rtol=0
    )


def test_euler_quaternion_round_trip():
    g = _gen(3)
    n = 500
    roll = (torch.rand(n, generator=g, dtype=F64) * 2 - 1) * math.pi * 0.999
    pitch = (torch.rand(n, generator=g, dtype=F64) * 2 - 1) * (math.pi / 2 - 0.05)
    yaw = (torch.rand(n, generator=g, dtype=F64) * 2 - 1) * math.pi * 0.999
    q = quat_from_euler(roll, pitch, yaw)
    assert q.dtype == F64
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(n, dtype=F64))
    r2, p2, y2 = quat_to_euler(q)
    torch.testing.assert_close(r2, roll, atol=1e-9, rtol=0)
    torch.testing.assert_close(p2, pitch, atol=1e-9, rtol=0)
    torch.testing.assert_close(y2, yaw, atol=1e-9, rtol=0)
    # quaternion -> euler -> quaternion, up to the double cover sign
    qs = _random_quats(500, 4)
    back = quat_from_euler(*quat_to_euler(qs))
    dots = (back * qs).sum(-1).abs()
    torch.testing.assert_close(dots, torch.ones(500, dtype=F64), atol=1e-9, rtol=0)


def test_euler_matches_zyx_matrix_product():
    for roll, pitch, yaw in [(0.3, -0.2, 1.1), (-2.5, 1.2, -3.0), (0.0, 0.0, 0.0)]:
        q = quat_from_euler(
            torch.tensor(roll, dtype=F64),
            torch.tensor(pitch, dtype=F64),
            torch.tensor(yaw, dtype=F64),
        )
        torch.testing.assert_close(
            quat_to_rotation_matrix(q),
            _euler_matrix_reference(roll, pitch, yaw),
            atol=1e-12,
            rtol=0,
        )


def test_gimbal_lock_is_finite():
    q = quat_from_euler(0.2, math.pi / 2, 0.1)
    roll, pitch, yaw = quat_to_euler(q)
    assert all(bool(torch.isfinite(a)) for a in (roll, pitch, yaw))
    assert abs(float(pitch) - math.pi / 2) < 1e-3


def test_rotate_matches_rotation_matrix_and_sandwich_product():
    q = _random_quats(100, 5)
    v = torch.randn(100, 3, generator=_gen(6), dtype=F64)
    rot = quat_to_rotation_matrix(q)
    ref = (rot @ v.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(quat_rotate(q, v), ref, atol=1e-12, rtol=0)
    torch.testing.assert_close(matrix_rotate(rot, v), ref, atol=1e-12, rtol=0)
    pure = torch.cat((torch.zeros(100, 1, dtype=F64), v), dim=-1)
    sandwich = _hamilton_reference(_hamilton_reference(q, pure), quat_conjugate(q))
    torch.testing.assert_close(quat_rotate(q, v), sandwich[:, 1:], atol=1e-12, rtol=0)
    # inverse rotation = transpose
    ref_inv = (rot.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(quat_rotate_inverse(q, v), ref_inv, atol=1e-12, rtol=0)
    torch.testing.assert_close(matrix_rotate_inverse(rot, v), ref_inv, atol=1e-12, rtol=0)
    torch.testing.assert_close(quat_rotate_inverse(q, quat_rotate(q, v)), v, atol=1e-12, rtol=0)
    # proper orthogonal
    eye = torch.eye(3, dtype=F64).expand(100, 3, 3)
    torch.testing.assert_close(rot @ rot.transpose(-1, -2), eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(rot), torch.ones(100, dtype=F64))


def test_rotation_rows_equal_the_rotation_matrix():
    """The per-component form (compiled physics) gives the same R as the table form."""
    q = _random_quats(100, 7)
    rot = quat_to_rotation_matrix(q)
    rows = quat_to_rotation_rows(tuple(q.unbind(-1)))
    torch.testing.assert_close(
        torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2), rot, atol=1e-12, rtol=0
    )


def test_components_contiguous_keeps_values_and_stores_columns():
    from uavrl.physics.batched_state import components_contiguous

    t = torch.arange(12.0).reshape(4, 3)
    out = components_contiguous(t)
    assert torch.equal(out, t) and out.shape == (4, 3) and out.stride() == (1, 4)
    assert components_contiguous(out).data_ptr() == out.data_ptr()  # already stored so


def test_composition_matches_matrix_product():
    a, b = _random_quats(20, 7), _random_quats(20, 8)
    torch.testing.assert_close(
        quat_to_rotation_matrix(quat_mul(a, b)),
        quat_to_rotation_matrix(a) @ quat_to_rotation_matrix(b),
        atol=1e-12,
        rtol=0,
    )


def test_leading_batch_shapes_broadcast():
    q = _random_quats(6, 9).reshape(2, 3, 4)
    v = torch.randn(2, 3, 3, generator=_gen(10), dtype=F64)
    assert quat_rotate(q, v).shape == (2, 3, 3)
    assert quat_to_rotation_matrix(q).shape == (2, 3, 3, 3)
    assert quat_mul(q, q[0, 0]).shape == (2, 3, 4)
    assert quat_integrate(q, v, 0.01).shape == (2, 3, 4)
    assert quat_identity(2, 5).shape == (2, 5, 4)


def test_axis_angle_hand_values():
    # 90 deg about z: (cos 45, 0, 0, sin 45); zero rotation: identity
    q = quat_from_axis_angle(torch.tensor([0.0, 0.0, math.pi / 2], dtype=F64))
    s = math.sqrt(0.5)
    torch.testing.assert_close(q, torch.tensor([s, 0, 0, s], dtype=F64))
    q0 = quat_from_axis_angle(torch.zeros(3, dtype=F64))
    torch.testing.assert_close(q0, torch.tensor([1.0, 0, 0, 0], dtype=F64))


def test_integrate_constant_rate_equals_analytic_rotation():
    omega = torch.tensor([0.3, -0.5, 0.8], dtype=F64)
    q0 = quat_from_euler(torch.tensor(0.1, dtype=F64), 0.2, -0.4)
    dt, steps = 1.0 / 240.0, 480
    q = q0.clone()
    for _ in range(steps):
        q = quat_integrate(q, omega, dt)
    t = dt * steps
    # analytic: q0 ⊗ (cos(|w| t / 2), sin(|w| t / 2) w / |w|)
    rate = math.sqrt(0.3**2 + 0.5**2 + 0.8**2)
    axis = omega / rate
    delta = torch.cat(
        (torch.tensor([math.cos(rate * t / 2)], dtype=F64), axis * math.sin(rate * t / 2))
    )
    torch.testing.assert_close(q, _hamilton_reference(q0, delta), atol=1e-10, rtol=0)


def test_integrate_pure_yaw_rate_gives_yaw_angle():
    q = quat_identity(1, dtype=F64)
    r = torch.tensor([[0.0, 0.0, 0.5]], dtype=F64)  # 0.5 rad/s about body z (down)
    for _ in range(240):
        q = quat_integrate(q, r, 1.0 / 240.0)
    roll, pitch, yaw = quat_to_euler(q)
    assert abs(float(yaw) - 0.5) < 1e-9 and abs(float(roll)) < 1e-9 and abs(float(pitch)) < 1e-9


def test_unit_norm_kept_over_ten_thousand_float32_integrations():
    g = _gen(11)
    q = quat_normalize(torch.randn(64, 4, generator=g))
    omega = (torch.rand(64, 3, generator=g) * 2 - 1) * 10.0  # up to 10 rad/s per axis
    for _ in range(10_000):
        q = quat_integrate(q, omega, 1.0 / 240.0)
    assert q.dtype == torch.float32
    assert float((q.norm(dim=-1) - 1).abs().max()) < 1e-5
