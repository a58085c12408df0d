"""Which DDS domains have a participant on this machine's network: the test graphs and the
benchmarks take a domain only if none has (no rclpy needed).

An RTPS participant of domain ``d`` binds UDP ports from ``7400 + 250 d`` on (the discovery
multicast port, then two unicast ports per participant; the RTPS specification's default
port mapping, which Fast DDS and Cyclone DDS follow). ``/proc/net/udp`` lists every socket of
the network namespace, of every user and container sharing it, where a process's environment
(``ROS_DOMAIN_ID``) is readable for one's own processes only.
"""

from __future__ import annotations

import pathlib

PORT_BASE = 7400
"""RTPS port of domain 0 (``PB``)."""
PORTS_PER_DOMAIN = 250
"""Ports between two domains (``DG``)."""


def bound_udp_ports() -> set[int]:
    """The local port of every UDP socket of this network namespace (IPv4 and IPv6)."""
    ports = set()
    for name in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            lines = pathlib.Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            ports.add(int(line.split()[1].rsplit(':', 1)[1], 16))
    return ports


def domains_bound() -> set[int]:
    """The domains some process holds RTPS ports of (a port above the RTPS range counts for
    the domain it would belong to: a domain is never taken on doubt)."""
    return {
        (port - PORT_BASE) // PORTS_PER_DOMAIN for port in bound_udp_ports() if port >= PORT_BASE
    }
