"""Dryden turbulence (MIL-F-8785C low altitude) and discrete gusts."""

from __future__ import annotations

import math

import pytest
import torch

from uavrl.physics.wind import (
    FT,
    KNOT,
    TurbulenceLevel,
    dryden_psd,
    dryden_reset,
    dryden_scales,
    dryden_step,
    one_minus_cosine_gust,
    turbulence_to_ned,
)

pytestmark = pytest.mark.usefixtures("single_torch_thread")


def test_levels_are_the_spec_w20():
    assert TurbulenceLevel.LIGHT.w20 == pytest.approx(15 * KNOT)
    assert TurbulenceLevel.MODERATE.w20 == pytest.approx(30 * KNOT)
    assert TurbulenceLevel.SEVERE.w20 == pytest.approx(45 * KNOT)


def test_scales_follow_the_low_altitude_formulas():
    h_ft = 100.0
    l_uv, l_w, s_uv, s_w = dryden_scales(torch.tensor([h_ft * FT]), TurbulenceLevel.SEVERE)
    k = 0.177 + 0.000823 * h_ft
    assert float(l_w[0]) == pytest.approx(100 * FT, rel=1e-5)
    assert float(l_uv[0]) == pytest.approx(h_ft / k**1.2 * FT, rel=1e-5)
    assert float(s_w[0]) == pytest.approx(0.1 * 45 * KNOT, rel=1e-5)
    assert float(s_uv[0]) == pytest.approx(0.1 * 45 * KNOT / k**0.4, rel=1e-5)


def _run(n, steps, dt, seed, level=TurbulenceLevel.MODERATE, airspeed=30.0, alt=20 * FT):
    g = torch.Generator().manual_seed(seed)
    st = dryden_reset(n, g)
    va, h = torch.full((n,), airspeed), torch.full((n,), alt)
    out = torch.empty(steps, n, 3)
    for k in range(steps):
        st, out[k] = dryden_step(st, va, h, level, dt, g)
    return out


@pytest.fixture(scope="module")
def long_run():
    return _run(512, 2048, 0.05, seed=7)


def _welch(x: torch.Tensor, dt: float, seg: int) -> tuple[torch.Tensor, torch.Tensor]:
    """One-sided PSD per rad/s, averaged over envs and Hann-windowed segments; x (T, N)."""
    xs = x.T.double().reshape(x.shape[1], -1, seg)
    xs = xs - xs.mean(-1, keepdim=True)
    win = torch.hann_window(seg, periodic=True, dtype=torch.float64)
    spec = torch.fft.rfft(xs * win, dim=-1).abs().pow(2).mean((0, 1))
    psd = spec * dt / win.pow(2).sum() / math.pi  # two-sided per Hz -> one-sided per rad/s
    omega = torch.fft.rfftfreq(seg, dt).double() * 2 * math.pi
    return omega, psd


@pytest.mark.parametrize("component", [0, 2])
def test_sample_psd_and_variance_match_dryden(long_run, component):
    alt = torch.tensor([20 * FT])
    l_uv, l_w, s_uv, s_w = (float(t[0]) for t in dryden_scales(alt, TurbulenceLevel.MODERATE))
    sigma, length, name = (s_uv, l_uv, "u") if component == 0 else (s_w, l_w, "w")
    x = long_run[..., component]
    assert float(x.var()) == pytest.approx(sigma**2, rel=0.10)
    omega, psd = _welch(x, 0.05, 512)
    ref = dryden_psd(omega, sigma, length, 30.0, name)
    for lo, hi in ((0.5, 1.0), (1.0, 3.0), (3.0, 10.0)):
        band = (omega >= lo) & (omega < hi)
        ratio = float(psd[band].mean() / ref[band].mean())
        assert ratio == pytest.approx(1.0, abs=0.15), (name, lo, hi, ratio)


def test_lateral_variance(long_run):
    alt = torch.tensor([20 * FT])
    s_uv = float(dryden_scales(alt, TurbulenceLevel.MODERATE)[2][0])
    assert float(long_run[..., 1].var()) == pytest.approx(s_uv**2, rel=0.10)


def test_same_seed_same_gusts_and_none_level_is_calm():
    a = _run(16, 50, 0.01, seed=3)
    b = _run(16, 50, 0.01, seed=3)
    c = _run(16, 50, 0.01, seed=4)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert torch.equal(_run(4, 5, 0.01, 0, TurbulenceLevel.NONE), torch.zeros(5, 4, 3))


def test_one_minus_cosine_gust_and_rotation():
    x = torch.tensor([-1.0, 0.0, 5.0, 10.0, 20.0])
    v = one_minus_cosine_gust(x, 4.0, 10.0)
    assert torch.allclose(v, torch.tensor([0.0, 0.0, 2.0, 4.0, 4.0]), atol=1e-6)
    vec = one_minus_cosine_gust(x, torch.tensor([[0.0, 0.0, -2.0]]).expand(5, 3), 10.0)
    assert vec.shape == (5, 3) and float(vec[2, 2]) == pytest.approx(-1.0)
    ned = turbulence_to_ned(torch.tensor([[1.0, 2.0, 3.0]]), math.pi / 2)  # axis east
    assert torch.allclose(ned, torch.tensor([[-2.0, 1.0, 3.0]]), atol=1e-6)
