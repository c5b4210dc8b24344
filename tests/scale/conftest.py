"""One local Ray runtime for all of tests/scale: 2 CPUs, on loopback, no dashboard."""

from __future__ import annotations

import importlib.util
import os

import pytest

from uavrl.scale.backends import LOOPBACK_ENV, import_ray

# At collection, before anything imports Ray: the runtime it starts binds to 127.0.0.1.
os.environ.setdefault(LOOPBACK_ENV, "0")


@pytest.fixture(scope="session")
def ray_runtime():
    if importlib.util.find_spec("ray") is None:
        pytest.skip("ray is not installed (pip install 'uavrl[ray]')")
    ray = import_ray(local=True)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()
