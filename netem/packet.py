"""Packet-level loss on a network interface, with tc netem or nftables, as the host allows.

The default, always available, is message-level loss: every agent's netem layer
(robot_agent/drop.py) drops coordination messages by the injector's rules, so a 30% rule loses
30% of messages. Packet loss is different: Zenoh runs over TCP, which retransmits lost
segments, so a lossy link delivers every message, late (retransmission timeouts, head-of-
line blocking, bursts of latency, at worst a lease expiry). This backend therefore emulates
a bad link, not message loss; use it to test timing and lease behaviour, and the message
layer to test the precautions.

Rules:
- `detect()` probes in a throwaway network namespace (`mrcf-probe-<pid>-<hex>`) with a
  dummy interface (a veth pair where the kernel has no dummy driver): tc_netem is true
  when `tc qdisc add dev X root netem loss 1%` works there, nftables when an nft table
  with `numgen random mod 10000 < N drop` loads there. The namespace is deleted in every
  case, so the probe leaves nothing behind. Both are false when namespaces cannot be made
  (no root, no `ip`).
- `apply_loss(interface, rate, netns=None)` drops each packet leaving `interface` (egress
  only, like tc netem) with probability `rate`; for a lossy link both ways apply it at
  both ends. It replaces that interface's previous loss. `netns` names a namespace from
  `ip netns list`; None is the injector's own.
- tc netem: `tc qdisc replace dev IF root netem loss P%` (this replaces the interface's
  root qdisc); removal deletes the root qdisc, restoring the kernel default.
- nftables: table `inet mrcf_netem`, one base chain per interface (`loss_IF`, hooked at
  postrouting) holding `oifname "IF" numgen random mod 10000 < N drop` (0.01% steps;
  rate 1 is a plain `oifname "IF" drop`);
  removal deletes the chain, and the table once it is empty.
- The backend is chosen by `backend=`, else tc_netem when detected (true netem), else
  nftables. Every failure raises PacketError naming the command and its stderr.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

Backend = Literal["tc_netem", "nftables"]
TABLE = "mrcf_netem"
NFT_SCALE = 10_000

_IFNAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,14}$")
_NETNS = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
_TIMEOUT_S = 15.0


class PacketError(RuntimeError):
    """A packet-level operation the host refused; the message has the command and why."""


@dataclass(frozen=True, slots=True)
class Detection:
    tc_netem: bool
    nftables: bool
    notes: dict[str, str] = field(default_factory=dict)  # why a backend is unavailable


def _run(cmd: Sequence[str], stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(
            list(cmd), input=stdin, capture_output=True, text=True, timeout=_TIMEOUT_S
        )
    except FileNotFoundError:
        return subprocess.CompletedProcess(list(cmd), 127, "", f"{cmd[0]}: not installed")
    except subprocess.TimeoutExpired:
        return subprocess.CompletedProcess(list(cmd), 124, "", f"timed out after {_TIMEOUT_S} s")


def _check(cmd: Sequence[str], stdin: str | None = None) -> str:
    proc = _run(cmd, stdin)
    if proc.returncode != 0:
        raise PacketError(f"`{' '.join(cmd)}` failed: {(proc.stderr or proc.stdout).strip()}")
    return proc.stdout


def _in(netns: str | None, *cmd: str) -> list[str]:
    return ["ip", "netns", "exec", netns, *cmd] if netns else list(cmd)


def _why(proc: subprocess.CompletedProcess[str]) -> str:
    text = (proc.stderr or proc.stdout).strip()
    return text.splitlines()[-1] if text else f"exit status {proc.returncode}"


# --------------------------------------------------------------------- nftables


def _chain(interface: str) -> str:
    if re.fullmatch(r"[A-Za-z0-9_]+", interface):
        return f"loss_{interface}"
    return f"loss_x{interface.encode().hex()}"


def _nft_script(interface: str, rate: float) -> str:
    chain = _chain(interface)
    threshold = round(rate * NFT_SCALE)
    # numgen yields 0..NFT_SCALE-1, so a threshold of NFT_SCALE is out of range: drop all
    sample = "" if threshold >= NFT_SCALE else f"numgen random mod {NFT_SCALE} < {threshold} "
    return (
        f"add table inet {TABLE}\n"
        f"add chain inet {TABLE} {chain} "
        "{ type filter hook postrouting priority 0; policy accept; }\n"
        f"flush chain inet {TABLE} {chain}\n"
        f'add rule inet {TABLE} {chain} oifname "{interface}" {sample}drop\n'
    )


# --------------------------------------------------------------------- detection


def detect() -> Detection:
    """Probe, in a throwaway network namespace, which packet backends this host offers."""
    notes: dict[str, str] = {}
    if shutil.which("ip") is None:
        notes["tc_netem"] = notes["nftables"] = "`ip` (iproute2) is not installed"
        return Detection(False, False, notes)
    ns = f"mrcf-probe-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    made = _run(["ip", "netns", "add", ns])
    if made.returncode != 0:
        notes["tc_netem"] = notes["nftables"] = f"cannot create a network namespace: {_why(made)}"
        return Detection(False, False, notes)
    try:
        dev = "probe0"
        link = _run(["ip", "-n", ns, "link", "add", dev, "type", "dummy"])
        if link.returncode != 0:
            link = _run(
                ["ip", "-n", ns, "link", "add", dev, "type", "veth", "peer", "name", "probe1"]
            )
        if link.returncode != 0:
            notes["tc_netem"] = notes["nftables"] = f"cannot create a probe link: {_why(link)}"
            return Detection(False, False, notes)
        _run(["ip", "-n", ns, "link", "set", dev, "up"])

        tc = _run(_in(ns, "tc", "qdisc", "add", "dev", dev, "root", "netem", "loss", "1%"))
        tc_ok = tc.returncode == 0
        if tc_ok:
            _run(_in(ns, "tc", "qdisc", "del", "dev", dev, "root"))
        else:
            notes["tc_netem"] = f"netem qdisc refused: {_why(tc)}"

        nft = _run(_in(ns, "nft", "-f", "-"), _nft_script(dev, 0.01))
        nft_ok = nft.returncode == 0
        if nft_ok:
            _run(_in(ns, "nft", "delete", "table", "inet", TABLE))
        else:
            notes["nftables"] = f"nft numgen drop refused: {_why(nft)}"
        return Detection(tc_ok, nft_ok, notes)
    finally:
        _run(["ip", "netns", "del", ns])


# --------------------------------------------------------------------- apply / remove


def _validate(interface: str, netns: str | None) -> None:
    if not _IFNAME.match(interface):
        raise PacketError(f"invalid interface name {interface!r}")
    if netns is not None and not _NETNS.match(netns):
        raise PacketError(f"invalid network namespace name {netns!r}")


def _choose(backend: Backend | None) -> Backend:
    if backend is not None:
        return backend
    found = detect()
    if found.tc_netem:
        return "tc_netem"
    if found.nftables:
        return "nftables"
    raise PacketError(
        "no packet-level backend on this host: "
        + "; ".join(f"{k}: {v}" for k, v in sorted(found.notes.items()))
    )


def apply_loss(
    interface: str, rate: float, netns: str | None = None, backend: Backend | None = None
) -> Backend:
    """Drop packets leaving `interface` with probability `rate`; returns the backend used."""
    _validate(interface, netns)
    if not 0.0 <= rate <= 1.0:
        raise PacketError(f"rate must be within [0, 1], got {rate}")
    used = _choose(backend)
    if used == "tc_netem":
        percent = f"{rate * 100:.4f}%"
        _check(
            _in(netns, "tc", "qdisc", "replace", "dev", interface, "root", "netem", "loss", percent)
        )
    else:
        _check(_in(netns, "nft", "-f", "-"), _nft_script(interface, rate))
    return used


def remove_loss(interface: str, netns: str | None = None, backend: Backend | None = None) -> bool:
    """Remove the loss `apply_loss` put on `interface`; returns whether there was any."""
    _validate(interface, netns)
    used = _choose(backend)
    if used == "tc_netem":
        shown = _check(_in(netns, "tc", "qdisc", "show", "dev", interface, "root"))
        if "netem" not in shown:
            return False
        _check(_in(netns, "tc", "qdisc", "del", "dev", interface, "root"))
        return True
    chain = _chain(interface)
    if _run(_in(netns, "nft", "list", "chain", "inet", TABLE, chain)).returncode != 0:
        return False
    _check(_in(netns, "nft", "delete", "chain", "inet", TABLE, chain))
    table = _run(_in(netns, "nft", "list", "table", "inet", TABLE))
    if table.returncode == 0 and "chain " not in table.stdout:
        _check(_in(netns, "nft", "delete", "table", "inet", TABLE))
    return True
