"""Starting Ray for ``--backend ray``: the user's cluster at ``--address``, or a local instance on loopback only.

Ray has no switch named "listen on 127.0.0.1": its gRPC servers (GCS, raylet, object manager, every worker's
and the driver's core worker) listen on all interfaces unless the node's IP address is ``127.0.0.1``, and
``ray.init`` replaces a loopback ``_node_ip_address`` by the machine's reachable address. The one setting that
keeps a node on loopback is ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (Ray's "no multi-node cluster" mode, the
default on macOS and Windows): with it the node's IP is ``127.0.0.1`` and every Ray process binds there.
:func:`start_ray` sets it for the ``ray.init`` that starts the local instance (and its child processes), and
refuses to go on if the node still came up on another address. See docs/cluster.md for real clusters.
"""

from __future__ import annotations

import ipaddress
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["start_ray", "is_loopback", "LOCAL_ONLY_ENV"]

#: Ray's environment variable that, set to ``0``, keeps a Ray node on 127.0.0.1 (no multi-node cluster).
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def is_loopback(ip: str) -> bool:
    """Whether ``ip`` (``127.x.x.x``, ``::1``, or IPv4-mapped ``::ffff:127.x.x.x``) is a loopback address."""
    try:
        addr = ipaddress.ip_address(ip.split("%", 1)[0])
    except ValueError:
        return False
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        addr = addr.ipv4_mapped
    return addr.is_loopback


@contextmanager
def _local_only() -> Iterator[None]:
    """Ray's local-only mode for the duration of the block: the environment variable (read by Ray at import and
    inherited by the processes it starts) and, when ``ray`` is imported already, the constant it was read into."""
    before = os.environ.get(LOCAL_ONLY_ENV)
    os.environ[LOCAL_ONLY_ENV] = "0"
    constants = sys.modules.get("ray._private.ray_constants")  # imported with ray
    had = getattr(constants, "ENABLE_RAY_CLUSTER", None)
    if constants is not None:
        constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(LOCAL_ONLY_ENV, None)
        else:
            os.environ[LOCAL_ONLY_ENV] = before
        if constants is not None and had is not None:
            constants.ENABLE_RAY_CLUSTER = had


def start_ray(address: str) -> bool:
    """Make Ray ready for tasks; return whether this call started it.

    Ray initialised already (by the caller): used as it is. ``address`` given: ``ray.init(address=address)``, the
    user's cluster as given. ``address`` empty: a new local instance (``address="local"``: neither ``RAY_ADDRESS``
    nor a cluster started with ``ray start`` on this machine is joined) whose processes all listen on 127.0.0.1,
    with no dashboard; a ValueError (Ray shut down again) if Ray put the node on another address (the CLI prints
    it as one line)."""
    import ray

    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        return True
    with _local_only():
        ray.init(address="local", include_dashboard=False, log_to_driver=False)
    node_ip = ray.util.get_node_ip_address()
    if not is_loopback(node_ip):
        ray.shutdown()
        raise ValueError(
            f"backend = 'ray' without an address: the local Ray instance came up on {node_ip}, not 127.0.0.1 "
            f"(Ray {ray.__version__} ignored {LOCAL_ONLY_ENV}=0); start a cluster as docs/cluster.md says and "
            "pass its --address"
        )
    return True
