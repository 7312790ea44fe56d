"""Whether the Ray cluster at ``--address`` answers, within a deadline.

``ray.init(address=...)`` retries an unreachable GCS for minutes ("Failed to get cluster ID from GCS
server"); a sweep checks the address first, so a typo or a stopped head node is one line after
``--connect-timeout`` seconds.
"""
from __future__ import annotations

import socket
import time

DEFAULT_CONNECT_TIMEOUT_S = 30.0
RAY_CLIENT_PORT = 10001  # ray://host without a port
GCS_PORT = 6379  # host without a port


def cluster_endpoint(address: str) -> tuple[str, int] | None:
    """The (host, port) that ``address`` names; None for "auto"/"local" (Ray finds those itself)."""
    text = address.strip()
    client = text.startswith("ray://")
    text = text.removeprefix("ray://")
    if text in ("auto", "local", ""):
        return None
    host, _, port = text.rpartition(":") if ":" in text else (text, "", "")
    if not port:
        return host, RAY_CLIENT_PORT if client else GCS_PORT
    if not port.isdigit():
        raise ValueError(f"--address {address}: the port must be a number, got {port!r}")
    return host.strip("[]"), int(port)


def wait_for_cluster(address: str, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> None:
    """Returns once the cluster's port accepts a connection; a ValueError after ``timeout_s`` seconds."""
    endpoint = cluster_endpoint(address)
    if endpoint is None:
        return
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection(endpoint, timeout=max(0.1, min(5.0, deadline - time.monotonic()))):
                return
        except OSError as error:
            if time.monotonic() >= deadline:
                raise ValueError(f"no Ray cluster answers at --address {address} within {timeout_s:g} s "
                                 f"({error.strerror or error}); start one (`ray start --head`), fix the address, "
                                 "or leave --address out to run Ray locally (--connect-timeout sets the wait)"
                                 ) from None
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
