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

from hypothesis import HealthCheck, settings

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
