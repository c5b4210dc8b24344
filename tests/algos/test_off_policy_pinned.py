"""Pinned results of the off-policy recipes: a refactor of the training loop must not change
a single bit.

Each case trains a shipped recipe (DDPG ``tuned`` and ``paper``, DDPG ``tuned`` with Gaussian
noise, TD3 and SAC ``default``) for a few hundred steps on the point-mass task with 4 sub-envs,
in two halves: the second half resumes from the first half's checkpoint. Along the way it
crosses the warm-up, wraps the replay buffer, logs, checkpoints and snapshots; TD3 and SAC use
a fractional ``updates_per_step`` (1.5 and 0.5) so the update budget carries over between
``env.step`` calls, and two cases save the buffer for an exact resume. The test compares a
sha256 of the final weights, of the final ``train_state.pt`` (optimizer moments, RNG states,
noise, ``num_updates``, the buffer) and of the logged rows (without the wall-clock columns)
with constants.

The constants were first recorded from the pre-refactor loops (commit b31b84d: one ``train``
loop copied in each of ddpg.py, td3.py and sac.py) with torch 2.13.0+cpu on an AMD EPYC (AVX2),
one intra-op thread, and were the same in separate runs; the shared loop reproduced every one.
They were re-recorded once, on purpose, when the optimizers moved from the multi-tensor to the
fused Adam (about 10 % of a DDPG update on a CPU): the same algorithm, other rounding, and the
optimizer's ``fused`` flag is part of the hashed train state. Same in separate runs again.

Bit identity depends on the CPU through torch's kernels, not through the network sizes: with
``ATEN_CPU_CAPABILITY=default`` (ATen's scalar kernels instead of AVX2) every hash changes. Of
the ops probed at these sizes (rand, randint, randn, Linear, mean, sum, var, tanh, exp, sqrt,
mse_loss) only ``torch.randn`` gave other bits: its vectorised normal sampler rounds
differently, and every case draws normals (OU/Gaussian exploration, TD3's target smoothing,
SAC's sampling). MKL's instruction set did not matter (``MKL_ENABLE_INSTRUCTIONS=SSE4_2`` or
``AVX``: same hashes). So the constants are kept per torch CPU capability (both recorded from
b31b84d, which agrees with the shared loop on each) and the test skips on another one (an
AVX-512 CPU); another torch version may also change them. To record them, run
``python tests/algos/test_off_policy_pinned.py`` (with ``ATEN_CPU_CAPABILITY=...`` as needed) on
the code to pin. The networks are tiny (16-16) and the runs short (about a second per case).
"""

from __future__ import annotations

import dataclasses
import hashlib
import sys
from pathlib import Path
from typing import Any

import pytest
import safetensors.torch
import torch

sys.path.insert(0, str(Path(__file__).parent))
from trivial_env import PointMassEnv  # noqa: E402

from uavrl.algos import PRESETS, ddpg, sac, td3  # noqa: E402

NUM_ENVS = 4
SMALL = dict(
    steps=480,
    learning_starts=96,
    buffer_size=400,  # smaller than the run: the buffer wraps
    batch_size=32,
    actor_hidden=(16, 16),
    critic_hidden=(16, 16),
    log_every=80,
    checkpoint_every=160,
    snapshot_every=240,
)
# name -> (train module, algorithm, preset, extra overrides)
CASES: dict[str, tuple[Any, str, str, dict[str, Any]]] = {
    "ddpg-tuned": (ddpg, "ddpg", "tuned", {"save_buffer": True}),
    "ddpg-paper": (ddpg, "ddpg", "paper", {}),
    "ddpg-tuned-gaussian": (ddpg, "ddpg", "tuned", {"noise": ddpg.NoiseType.GAUSSIAN}),
    "td3-default": (td3, "td3", "default", {"updates_per_step": 1.5, "save_buffer": True}),
    "sac-default": (sac, "sac", "default", {"updates_per_step": 0.5}),
}
# torch's CPU capability -> {name: first 16 hex digits of the sha256 of (weights, train_state,
# logged rows)}; first recorded from commit b31b84d (the loops before the shared off_policy.py),
# re-recorded when Adam became the fused implementation (training.optimizer_kwargs): see the
# module docstring. DEFAULT = ATEN_CPU_CAPABILITY=default (ATen's scalar kernels).
PINNED: dict[str, dict[str, tuple[str, str, str]]] = {
    "AVX2": {
        "ddpg-paper": ("ffc5f3ec86ec3f56", "d941f67ed7715e9a", "0851b08e348acdf3"),
        "ddpg-tuned": ("aec609b451400c49", "3e70bba388d0c2b6", "7833da8334f3c9ad"),
        "ddpg-tuned-gaussian": ("87694140ebe3465f", "d8cf5478839894cc", "1ff3c789f8ac366d"),
        "sac-default": ("19e5a86a2531a4be", "897ffc0e5da87585", "431b0e8991bf807b"),
        "td3-default": ("0dd5e5001d3dc30f", "81c7bcb24e94e7ec", "02c1ba94f62f87eb"),
    },
    "DEFAULT": {
        "ddpg-paper": ("6d36464f537f3f05", "c3cda913ead62f03", "217d7617bef1e87a"),
        "ddpg-tuned": ("f871e3fc660b3085", "ea1b9e51698d2f88", "d5de06278f5073a5"),
        "ddpg-tuned-gaussian": ("9bbf5813e6ee5182", "c6d057037a20bdcc", "17ec2a1fbcd46e76"),
        "sac-default": ("25377d961f902112", "a7798b70f6ad021a", "df3ecd3725427ec8"),
        "td3-default": ("37349524b1c957f2", "e85c1f5834124b2c", "c361e0662a90b5f1"),
    },
}
UNTIMED = ("wall_time_s", "env_steps_per_s")


def _feed(h: Any, value: Any) -> None:
    """Hash ``value`` canonically: dicts by sorted key, tensors by dtype, shape and bytes."""
    if isinstance(value, dict):
        for key in sorted(value, key=str):
            h.update(f"<{key}>".encode())
            _feed(h, value[key])
    elif isinstance(value, list | tuple):
        h.update(b"[")
        for item in value:
            _feed(h, item)
        h.update(b"]")
    elif isinstance(value, torch.Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    else:
        h.update(repr(value).encode())


def digest(value: Any) -> str:
    h = hashlib.sha256()
    _feed(h, value)
    return h.hexdigest()[:16]


def run_case(name: str, tmp_path: Path) -> tuple[str, str, str]:
    module, algo, preset, extra = CASES[name]
    config = dataclasses.replace(PRESETS[algo][preset](), **SMALL, **extra)
    half = dataclasses.replace(config, steps=config.steps // 2)
    first = module.train(PointMassEnv(NUM_ENVS), half, out_dir=tmp_path / "a", progress=False)
    second = module.train(
        PointMassEnv(NUM_ENVS),
        config,
        out_dir=tmp_path / "b",
        progress=False,
        resume_from=first.checkpoint,
    )
    assert (first.env_steps, second.env_steps) == (half.steps, config.steps)
    weights = safetensors.torch.load_file(str(second.checkpoint / "model.safetensors"))
    state = torch.load(second.checkpoint / "train_state.pt", weights_only=True)
    rows = [{k: v for k, v in row.items() if k not in UNTIMED} for row in first.rows + second.rows]
    return digest(weights), digest(state), digest(rows)


@pytest.mark.parametrize("name", sorted(CASES))
def test_off_policy_recipe_is_bit_identical_to_the_pinned_run(name, tmp_path):
    capability = torch.backends.cpu.get_cpu_capability()
    if capability not in PINNED:
        pytest.skip(
            f"constants recorded for torch CPU capabilities {sorted(PINNED)}, not {capability}"
        )
    torch.set_num_threads(1)
    assert run_case(name, tmp_path) == PINNED[capability][name]


if __name__ == "__main__":  # print the constants of this code on this machine
    import tempfile

    torch.set_num_threads(1)
    print(f"    {torch.backends.cpu.get_cpu_capability()!r}: {{")
    for case in sorted(CASES):
        with tempfile.TemporaryDirectory() as tmp:
            print(f"        {case!r}: {run_case(case, Path(tmp))!r},")
    print("    },")
