"""The `ray_cluster` fixture: a real one-node Ray cluster for a test module.

``ray start --head --node-ip-address 127.0.0.1 --port 0 --num-cpus 2
--include-dashboard=false --disable-usage-stats --temp-dir /tmp/rayXXXX`` through
`collab.ray.cluster.LocalCluster`: every server on loopback, a private temp dir with a short
path (Ray's unix sockets need < 108 bytes), stopped at teardown by killing this cluster's
processes only (``ray stop --force`` would end every Ray cluster on the machine). The workers
inherit this process's environment (HF_HUB_OFFLINE, MUJOCO_GL from conftest).

Use it from a test module with ``pytest_plugins = ["ray_cluster"]``. Skipped, with the
reason, where ``ray`` is not importable.
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def ray_cluster():
    pytest.importorskip("ray", reason="the Ray tests need the `ray` package (pip install 'ray>=2.9')")
    from collab.ray.cluster import LocalCluster

    cluster = LocalCluster(num_cpus=2).start()
    try:
        yield cluster
    finally:
        cluster.stop()
