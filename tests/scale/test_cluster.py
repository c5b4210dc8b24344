"""``--address HOST:PORT`` joins a running multi-node Ray cluster: two nodes of one CPU each,
started on loopback by Ray's own test utility (:class:`ray.cluster_utils.Cluster`) in a helper
process; ``uavrl reproduce`` joins it as a user would and its two trials run on both nodes."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

from uavrl.scale.backends import LOOPBACK_ENV

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed"),
]

HELPER = """
import sys
from ray.cluster_utils import Cluster

cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
cluster.add_node(num_cpus=1)
cluster.wait_for_nodes()
print(cluster.address, flush=True)
sys.stdin.read()  # until the test closes stdin
cluster.shutdown()
"""


@pytest.fixture
def two_node_cluster():
    env = {**os.environ, LOOPBACK_ENV: "0"}
    helper = subprocess.Popen([sys.executable, "-c", HELPER], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
    try:
        address = helper.stdout.readline().strip()
        assert address.startswith("127.0.0.1:"), address
        yield address
    finally:
        helper.stdin.close()
        try:
            helper.wait(timeout=120)
        except subprocess.TimeoutExpired:
            helper.kill()


def test_reproduce_joins_a_two_node_cluster_and_uses_both_nodes(two_node_cluster, tmp_path):
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "uavrl", "reproduce", "iot-collection", "--seeds", "2",
            "--budget-steps", "64", "--num-envs", "4", "--set", "rollout_steps=16",
            "--eval-args", "--layouts A --episodes 1", "--backend", "ray",
            "--address", two_node_cluster, "--out", str(out), "--json"]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, env={**os.environ})
    assert done.returncode == 0, done.stderr[-3000:]
    outcome = json.loads(done.stdout.strip().splitlines()[-1])
    assert outcome["failed"] == {} and len(outcome["ran"]) == 2
    results = [json.loads(p.read_text()) for p in out.glob("trials/*/result.json")]
    nodes = {r["ray_node_id"] for r in results}
    assert len(nodes) == 2 and None not in nodes  # one CPU per node: one trial on each
    assert (out / "report.md").is_file()
