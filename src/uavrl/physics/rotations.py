"""Batched quaternion helpers shared by every vehicle model.

Conventions (see DESIGN.md):

* Quaternions are scalar-first ``(w, x, y, z)`` Hamilton quaternions, shape ``(..., 4)``.
* A vehicle's attitude quaternion ``q`` maps **body FRD** vectors to **world NED** vectors:
  ``v_world = q ⊗ v_body ⊗ q*`` (:func:`quat_rotate`), equivalently ``v_world = R(q) v_body``
  with ``R`` from :func:`quat_to_rotation_matrix`.
* Euler angles are the aerospace ZYX sequence (yaw ``psi`` about world z-down, then pitch
  ``theta``, then roll ``phi``), in radians: ``q = q_z(psi) ⊗ q_y(theta) ⊗ q_x(phi)``.

Every function works on any leading batch shape and broadcasts the leading dims of its
arguments. For speed on CPU (these run many times per agent step on thousands of envs) the
bilinear maps are written as matmuls against small constant tables (see ``_bilinear``).
"""

from __future__ import annotations

import functools

import torch

__all__ = [
    "quat_conjugate",
    "quat_from_axis_angle",
    "quat_from_euler",
    "quat_identity",
    "quat_integrate",
    "quat_mul",
    "quat_normalize",
    "quat_rotate",
    "quat_rotate_inverse",
    "quat_to_euler",
    "quat_to_rotation_matrix",
    "quat_to_rotation_rows",
    "matrix_rotate",
    "matrix_rotate_inverse",
    "norm",
    "squared_norm",
]

# ---------------------------------------------------------------- constant tables
# Small-dim broadcasting and batched matmuls over (..., 3, 3) are slow on CPU, while a
# (..., k) @ (k, m) matmul against a constant table is one fast kernel. Every bilinear map
# below (Hamilton product, rotation matrix, matrix-vector product) is therefore written as
# ``((a @ A) * (b @ B)) @ T`` with constant 0/±1 tables built once per device and dtype.
_W, _X, _Y, _Z = 0, 1, 2, 3

# Hamilton product: out_i = sum_{j,k} coeff * q1_j q2_k.
_MUL_TERMS = (
    (0, _W, _W, 1), (0, _X, _X, -1), (0, _Y, _Y, -1), (0, _Z, _Z, -1),
    (1, _W, _X, 1), (1, _X, _W, 1), (1, _Y, _Z, 1), (1, _Z, _Y, -1),
    (2, _W, _Y, 1), (2, _X, _Z, -1), (2, _Y, _W, 1), (2, _Z, _X, 1),
    (3, _W, _Z, 1), (3, _X, _Y, 1), (3, _Y, _X, -1), (3, _Z, _W, 1),
)  # fmt: skip

# Rotation matrix (row-major entry e) of a unit quaternion: R_e = sum coeff * q_j q_k.
_ROT_TERMS = (
    (0, _W, _W, 1), (0, _X, _X, 1), (0, _Y, _Y, -1), (0, _Z, _Z, -1),  # R00
    (1, _X, _Y, 2), (1, _W, _Z, -2),  # R01
    (2, _X, _Z, 2), (2, _W, _Y, 2),  # R02
    (3, _X, _Y, 2), (3, _W, _Z, 2),  # R10
    (4, _W, _W, 1), (4, _X, _X, -1), (4, _Y, _Y, 1), (4, _Z, _Z, -1),  # R11
    (5, _Y, _Z, 2), (5, _W, _X, -2),  # R12
    (6, _X, _Z, 2), (6, _W, _Y, -2),  # R20
    (7, _Y, _Z, 2), (7, _W, _X, 2),  # R21
    (8, _W, _W, 1), (8, _X, _X, -1), (8, _Y, _Y, -1), (8, _Z, _Z, 1),  # R22
)  # fmt: skip


def _bilinear_tables(
    terms: tuple[tuple[int, int, int, int], ...], dim_a: int, dim_b: int, dim_out: int
) -> tuple[list[list[float]], list[list[float]], list[list[float]]]:
    """Tables (A, B, T) with out = ((a @ A) * (b @ B)) @ T over the distinct (j, k) pairs."""
    pairs = sorted({(j, k) for _, j, k, _ in terms})
    a = [[0.0] * len(pairs) for _ in range(dim_a)]
    b = [[0.0] * len(pairs) for _ in range(dim_b)]
    t = [[0.0] * dim_out for _ in range(len(pairs))]
    for p, (j, k) in enumerate(pairs):
        a[j][p] = 1.0
        b[k][p] = 1.0
    for out, j, k, coeff in terms:
        t[pairs.index((j, k))][out] += coeff
    return a, b, t


def _matvec_terms(transpose: bool) -> tuple[tuple[int, int, int, int], ...]:
    # a = flattened R (9), b = v (3): out_i = sum_j R_ij v_j  (or R_ji v_j if transposed)
    return tuple(
        (i, 3 * j + i if transpose else 3 * i + j, j, 1) for i in range(3) for j in range(3)
    )


_TABLES = {
    "mul": _bilinear_tables(_MUL_TERMS, 4, 4, 4),
    "rot": _bilinear_tables(_ROT_TERMS, 4, 4, 9),
    "mv": _bilinear_tables(_matvec_terms(False), 9, 3, 3),
    "mtv": _bilinear_tables(_matvec_terms(True), 9, 3, 3),
}


@functools.lru_cache(maxsize=64)
def _tables(name: str, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
    return tuple(torch.tensor(m, dtype=dtype, device=device) for m in _TABLES[name])


@functools.lru_cache(maxsize=64)
def _ones_column(k: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    return torch.ones(k, 1, dtype=dtype, device=device)


@functools.lru_cache(maxsize=64)
def _conj_sign(device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    return torch.tensor((1.0, -1.0, -1.0, -1.0), dtype=dtype, device=device)


def _bilinear(name: str, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ta, tb, tt = _tables(name, a.device, a.dtype)
    return torch.matmul(torch.matmul(a, ta) * torch.matmul(b, tb), tt)


def squared_norm(v: torch.Tensor) -> torch.Tensor:
    """``|v|^2`` along the last dim, keeping it: ``(..., k) -> (..., 1)``."""
    return torch.matmul(v * v, _ones_column(v.shape[-1], v.device, v.dtype))


def norm(v: torch.Tensor) -> torch.Tensor:
    """``|v|`` along the last dim, keeping it: ``(..., k) -> (..., 1)``."""
    return torch.sqrt(squared_norm(v))


def quat_identity(*shape: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Identity quaternions ``(1, 0, 0, 0)`` of shape ``(*shape, 4)``."""
    q = torch.zeros(*shape, 4, dtype=dtype, device=device)
    q[..., 0] = 1.0
    return q


def quat_mul(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 ⊗ q2``; ``(..., 4)`` x ``(..., 4)`` -> ``(..., 4)``.

    Composition: if ``q1`` maps frame B to A and ``q2`` maps C to B, ``q1 ⊗ q2`` maps C to A.
    """
    return _bilinear("mul", q1, q2)


def quat_conjugate(q: torch.Tensor) -> torch.Tensor:
    """Conjugate ``(w, -x, -y, -z)``, the inverse of a unit quaternion; ``(..., 4)``."""
    return q * _conj_sign(q.device, q.dtype)


def quat_normalize(q: torch.Tensor, eps: float = 1e-24) -> torch.Tensor:
    """``q / |q|`` along the last dim; ``(..., 4)`` (works for any last-dim size)."""
    return q * torch.rsqrt(squared_norm(q).clamp_min(eps))


def quat_to_rotation_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrix ``R`` of unit quaternions ``(..., 4)`` -> ``(..., 3, 3)``.

    ``R @ v_body = v_world``: the columns of ``R`` are the body FRD axes in world NED.
    Assumes ``|q| = 1`` (the homogeneous quadratic form is used).
    """
    return _bilinear("rot", q, q).unflatten(-1, (3, 3))


def quat_to_rotation_rows(
    q: tuple[torch.Tensor, ...],
) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], ...]:
    """The rows of ``R(q)`` from the components ``(w, x, y, z)`` of a unit quaternion, each a
    tensor of any (equal) shape: ``rows[i][j] = R_ij``. The per-component ("column") form
    used by compiled physics; same matrix as :func:`quat_to_rotation_matrix`."""
    w, x, y, z = q
    return (
        (w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z),
    )


def matrix_rotate(rot: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``rot @ v`` for ``(..., 3, 3)`` matrices and ``(..., 3)`` vectors -> ``(..., 3)``."""
    return _bilinear("mv", rot.flatten(-2), v)


def matrix_rotate_inverse(rot: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``rot^T @ v`` for ``(..., 3, 3)`` matrices and ``(..., 3)`` vectors -> ``(..., 3)``."""
    return _bilinear("mtv", rot.flatten(-2), v)


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Body-frame vectors to the world frame, ``R(q) v``: ``(..., 4), (..., 3) -> (..., 3)``."""
    return matrix_rotate(quat_to_rotation_matrix(q), v)


def quat_rotate_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """World-frame vectors to the body frame, ``R(q)^T v``: ``(..., 4), (..., 3) -> (..., 3)``."""
    return matrix_rotate_inverse(quat_to_rotation_matrix(q), v)


def quat_from_euler(
    roll: torch.Tensor | float, pitch: torch.Tensor | float, yaw: torch.Tensor | float
) -> torch.Tensor:
    """Quaternion (body FRD -> world NED) from ZYX Euler angles (rad): ``(...) x 3 -> (..., 4)``.

    ``q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll)``. Inputs broadcast; the dtype and device are
    those of the first tensor argument (float32 if all are Python numbers).
    """
    angles = [a if isinstance(a, torch.Tensor) else None for a in (roll, pitch, yaw)]
    ref = next((a for a in angles if a is not None), None)
    dtype = ref.dtype if ref is not None and ref.is_floating_point() else torch.float32
    device = ref.device if ref is not None else None
    roll, pitch, yaw = torch.broadcast_tensors(
        *(torch.as_tensor(a, dtype=dtype, device=device) for a in (roll, pitch, yaw))
    )
    half = torch.stack((roll, pitch, yaw), dim=-1) * 0.5
    c, s = torch.cos(half), torch.sin(half)
    cr, cp, cy = c.unbind(-1)
    sr, sp, sy = s.unbind(-1)
    return torch.stack(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ),
        dim=-1,
    )


def quat_to_euler(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """ZYX Euler angles ``(roll, pitch, yaw)`` in rad of unit quaternions ``(..., 4)``.

    Each output has shape ``(...)``; roll and yaw in ``(-pi, pi]``, pitch in ``[-pi/2, pi/2]``
    (the argument of ``asin`` is clamped, so gimbal lock gives a finite answer).
    """
    w, x, y, z = q.unbind(-1)
    roll = torch.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = torch.asin(torch.clamp(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quat_from_axis_angle(rotvec: torch.Tensor) -> torch.Tensor:
    """Quaternions ``exp(rotvec / 2)`` of rotation vectors (axis * angle, rad).

    Shapes ``(..., 3) -> (..., 4)``. Smooth at zero angle (uses ``sinc``), no division by the angle.
    """
    angle = norm(rotvec)
    half = 0.5 * angle
    # sin(half) / angle = 0.5 * sinc(half / pi) with torch.sinc(x) = sin(pi x) / (pi x).
    vec = rotvec * (0.5 * torch.sinc(half * (1.0 / torch.pi)))
    return torch.cat((torch.cos(half), vec), dim=-1)


def quat_integrate(
    q: torch.Tensor, omega_body: torch.Tensor, dt: float | torch.Tensor
) -> torch.Tensor:
    """Attitude after rotating at constant body rate ``omega_body`` for ``dt`` seconds.

    Args:
        q: ``(..., 4)`` unit quaternions, body -> world.
        omega_body: ``(..., 3)`` rad/s, angular velocity in the body frame (FRD for vehicles).
        dt: seconds, a float or a tensor broadcastable to ``(..., 1)``.

    Returns:
        ``(..., 4)``: ``q ⊗ exp(omega dt / 2)``, the exact solution of ``q' = q ⊗ (0, omega)/2``
        for constant ``omega``, renormalised to remove float round-off drift.
    """
    return quat_normalize(quat_mul(q, quat_from_axis_angle(omega_body * dt)))
