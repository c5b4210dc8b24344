"""Suite-wide test settings.

Hypothesis runs derandomized by default (profile ``ci``): the same examples on every machine
and every run, so a green suite stays green and a failure reproduces. ``HYPOTHESIS_PROFILE=
explore`` draws fresh examples (and more of them) to hunt for new failures.

``compile_*="auto"`` stays eager for the whole suite (``UAVRL_COMPILE=off``, inherited by the
commands the tests start): with it, every new batch size of ``auto`` at hundreds of envs would
compile for tens of seconds. Tests of the compiled kernels ask for them with ``"on"``/``True``,
and ``tests/core/test_fastpath.py`` checks what ``auto`` chooses (it clears the variable).
"""

from __future__ import annotations

import os

os.environ.setdefault("UAVRL_COMPILE", "off")

import pytest  # noqa: E402
import torch  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
settings.register_profile(
    "explore",
    derandomize=False,
    deadline=None,
    max_examples=300,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="module")
def single_torch_thread():
    """One torch thread for a module of tiny-tensor tests (intra-op threads only add latency:
    on a 2-core CPU a 3x3 ``tril`` costs ~7 ms with two threads, ~1 us with one); restored
    after. Modules opt in with ``pytestmark = pytest.mark.usefixtures("single_torch_thread")``."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
