"""Packet-level loss for real: two network namespaces joined by a veth pair, and ping.

Needs root and the Debian packages iproute2 (ip, tc), nftables (nft) and iputils-ping
(ping), which CI installs. The tc netem test takes the branch the kernel allows: whether
it has the netem qdisc is a property of the kernel, not of the packages.
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from netem import packet
from netem.packet import PacketError

detected = functools.cache(packet.detect)


def sh(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def ok(*cmd: str) -> str:
    proc = sh(*cmd)
    assert proc.returncode == 0, f"{' '.join(cmd)}: {proc.stderr}"
    return proc.stdout


@dataclass(frozen=True)
class Link:
    a: str  # namespace of end A (address 192.0.2.1, interface `dev_a`)
    b: str
    dev_a: str
    dev_b: str


@pytest.fixture()
def link() -> Iterator[Link]:
    tag = f"{os.getpid() % 100_000}"
    lk = Link(f"mrcf-t{tag}-a", f"mrcf-t{tag}-b", f"va{tag}", f"vb{tag}")
    try:
        ok("ip", "netns", "add", lk.a)
        ok("ip", "netns", "add", lk.b)
        ok("ip", "-n", lk.a, "link", "add", lk.dev_a, "type", "veth", "peer", "name", lk.dev_b)
        ok("ip", "-n", lk.a, "link", "set", lk.dev_b, "netns", lk.b)
        ok("ip", "-n", lk.a, "addr", "add", "192.0.2.1/24", "dev", lk.dev_a)
        ok("ip", "-n", lk.b, "addr", "add", "192.0.2.2/24", "dev", lk.dev_b)
        for ns, dev in ((lk.a, lk.dev_a), (lk.b, lk.dev_b)):
            ok("ip", "-n", ns, "link", "set", dev, "up")
            ok("ip", "-n", ns, "link", "set", "lo", "up")
        yield lk
    finally:
        sh("ip", "netns", "del", lk.a)
        sh("ip", "netns", "del", lk.b)


def loss_percent(lk: Link, count: int) -> float:
    out = sh(
        "ip", "netns", "exec", lk.a, "ping", "-q", "-n", "-c", str(count), "-i", "0.05",
        "-W", "1", "192.0.2.2",
    ).stdout  # fmt: skip
    match = re.search(r"([\d.]+)% packet loss", out)
    assert match, out
    return float(match.group(1))


def probe_namespaces() -> list[str]:
    return [n for n in ok("ip", "netns", "list").split() if n.startswith("mrcf-probe-")]


def test_detect_finds_nftables_and_leaves_nothing_behind() -> None:
    found = packet.detect()
    assert found.nftables, found.notes
    assert found.tc_netem or "tc_netem" in found.notes
    assert probe_namespaces() == []


def test_nftables_loss_across_a_veth_pair(link: Link) -> None:
    assert loss_percent(link, 5) == 0.0
    assert packet.apply_loss(link.dev_a, 0.5, netns=link.a, backend="nftables") == "nftables"
    rules = ok("ip", "netns", "exec", link.a, "nft", "list", "table", "inet", packet.TABLE)
    assert f'oifname "{link.dev_a}"' in rules and "< 5000" in rules
    assert 20.0 <= loss_percent(link, 40) <= 80.0

    # applying again replaces the rule instead of stacking a second one
    packet.apply_loss(link.dev_a, 1.0, netns=link.a, backend="nftables")
    assert loss_percent(link, 5) == 100.0

    assert packet.remove_loss(link.dev_a, netns=link.a, backend="nftables") is True
    assert loss_percent(link, 5) == 0.0
    assert packet.remove_loss(link.dev_a, netns=link.a, backend="nftables") is False
    tables = ok("ip", "netns", "exec", link.a, "nft", "list", "tables")
    assert packet.TABLE not in tables


def test_default_backend_is_the_detected_one(link: Link) -> None:
    found = detected()
    used = packet.apply_loss(link.dev_a, 0.0, netns=link.a)
    assert used == ("tc_netem" if found.tc_netem else "nftables")
    assert packet.remove_loss(link.dev_a, netns=link.a, backend=used) is True


def test_tc_netem_loses_packets_where_the_kernel_has_it_and_refuses_clearly_where_not(
    link: Link,
) -> None:
    """Both branches are real: which one runs depends on the host's kernel (this
    machine's has no netem qdisc; users' hosts usually do)."""
    if detected().tc_netem:
        assert packet.apply_loss(link.dev_a, 0.5, netns=link.a, backend="tc_netem") == "tc_netem"
        assert 20.0 <= loss_percent(link, 40) <= 80.0
        assert packet.remove_loss(link.dev_a, netns=link.a, backend="tc_netem") is True
        assert loss_percent(link, 5) == 0.0
    else:
        with pytest.raises(PacketError, match="tc qdisc replace"):
            packet.apply_loss(link.dev_a, 0.5, netns=link.a, backend="tc_netem")


@pytest.mark.parametrize(
    ("interface", "rate", "netns", "message"),
    [
        ("eth0; reboot", 0.5, None, "invalid interface name"),
        ("a-very-long-interface", 0.5, None, "invalid interface name"),
        ("eth0", 1.5, None, "rate must be within"),
        ("eth0", 0.5, "../etc", "invalid network namespace name"),
    ],
)
def test_bad_arguments_are_refused(
    interface: str, rate: float, netns: str | None, message: str
) -> None:
    with pytest.raises(PacketError, match=message):
        packet.apply_loss(interface, rate, netns=netns, backend="nftables")
