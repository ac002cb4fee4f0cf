"""compose.sites.yaml in containers: two sites, a router at each, the robots split between
them (`make sites-test`; part of `make test`).

One deployment (compose.yaml with compose.sites.yaml layered on it: router-a, router-b,
site-a with the world, the commander, the fault injector and r1-r5, site-b with r6-r9),
built and taken down by tests/containers.py's `deploy`, and three checks in turn, each
with construction-9 (seed 1) run to completion and its merged trace validated:

1. Across the sites, no faults: the routers' link carries site b's robots to the world and
   the commander at site a.
2. The routers' link cut for 15 s (router-b taken off site-a and router-a off site-b:
   each site keeps its router, its clients and its own robots) and restored: the
   commander sees site b's robots lost while the cut lasts and site a's alive, the
   precautions fire on the robots (warnings in the trace, while the cut lasts), and once
   the link is back the mission completes.
3. A router's process SIGKILLed (`docker kill --signal KILL`, after which the engine
   leaves the container down: a site's router gone, not one back within a second), KILLS
   times, each in a mission of its own run to completion: first router-b, whose robots
   (site b's) fail over to router-a, their second endpoint; then router-a, on which every
   robot (and the world and the commander) now is, then router-b again, and so on. Before
   each kill, each robot's one TCP link (its container's /proc/net/tcp) is to the router
   about to be killed or to the other; after it, to the other, and still so once the
   killed router is started again. Measured: the seconds from the kill command until the
   state of each robot that was on it reaches the commander again (a step at least FRESH
   steps past the one the commander had at the kill; GET /robots, polled every POLL_S); a
   kill's figure is its last robot's, and the median and worst of the KILLS are printed.

First, in a deployment of its own (before the module's, so that the two never run at
once), README § Across two hosts or sites as one machine can run it: host A is
compose.yaml without site b's robots, its router published; host B is local processes, a
router linked to host A's and r6-r9 listing it first; construction-9 runs to completion
with r6-r9 reaching the commander through the routers' link, and its trace, r6-r9's
included (streamed from host B to the recorder), is valid.

Figures (build, healthy, steps, the cut's, the failover times: each kill's, their median
and worst) are printed (`-s`).
"""

from __future__ import annotations

import socket
import statistics
import time
from collections.abc import Iterator
from functools import partial
from pathlib import Path

import pytest
import yaml

from services.devtools.testbed import ROOT, ProcessSet, free_port, poll, wait_for
from services.protocol.ports import ZENOH_PORT
from tests.containers import (
    Compose,
    achieved,
    completed,
    deploy,
    run,
    upload,
    valid_trace,
)

SITE_A = ("r1", "r2", "r3", "r4", "r5")
SITE_B = ("r6", "r7", "r8", "r9")
ROUTERS = ("router-a", "router-b")
OTHER = {"router-a": "router-b", "router-b": "router-a"}
KILLS = 5
READ_TCP = "import sys; sys.stdout.write(open('/proc/net/tcp').read())"
CUT_S = 15.0
POLL_S = 0.05
FRESH = 3  # steps (0.3 s): a state sent after the kill, not one on its way at the kill


@pytest.fixture(scope="module")
def sites(engine: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Compose]:
    files = [ROOT / "compose.yaml", ROOT / "compose.sites.yaml"]
    with deploy(tmp_path_factory.mktemp("sites"), files, prefix="mrcfsites") as dep:
        yield dep


def _alive(dep: Compose, robots: tuple[str, ...]) -> dict[str, bool]:
    rb = dep.robots()
    return {r: bool(rb.get(r, {}).get("alive")) for r in robots}


def _networks(dep: Compose, service: str) -> set[str]:
    return set(dep.container(service)["NetworkSettings"]["Networks"])


def _mission_step(dep: Compose, mission_id: str) -> int:
    m = dep.try_get(f"/api/v1/missions/{mission_id}")
    return int(m["steps"]) if m is not None else 0


def test_two_hosts_as_the_readme_runs_them(engine: None, tmp_path: Path) -> None:
    """README § Across two hosts or sites, on one machine: host A is compose.yaml without
    site b's robots, its router published (compose.router-port.yaml); host B is local
    processes with the README's variables: a router linked to A's (MRCF_ZENOH_CONNECT)
    and r6-r9 listing it first and A's second. Names differ only where one machine must
    stand for two (localhost and a port each instead of the hosts' names)."""
    files = [ROOT / "compose.yaml", ROOT / "compose.router-port.yaml"]
    host_a = ["credentials", "router", "world", "commander", "faults", *SITE_A]
    with deploy(tmp_path, files, robots=5, prefix="mrcfhosts", services=host_a) as dep:
        creds = dep.data / "credentials"
        port_b = free_port()
        host_b = ProcessSet(tmp_path / "host-b", {})
        try:
            host_b.start(
                "router",
                "-m",
                "services.router",
                env={
                    "MRCF_ZENOH_ENDPOINT": f"tls/0.0.0.0:{port_b}",
                    "MRCF_ZENOH_AUTH_DIR": str(creds / "router"),
                    "MRCF_ZENOH_CONNECT": dep.zenoh.replace("127.0.0.1", "localhost"),
                },
            )
            for robot in SITE_B:
                host_b.start(
                    robot,
                    "-m",
                    "robot_agent",
                    *_command(robot),
                    env={
                        "MRCF_ZENOH_ENDPOINT": f"tls/localhost:{port_b},{dep.zenoh}",
                        "MRCF_ZENOH_CREDENTIALS": str(creds / robot / "zenoh.json"),
                        "MRCF_DATA_DIR": str(tmp_path / "host-b" / robot),
                    },
                )
            wait_for(
                "site b's robots (host B) alive at the commander",
                lambda: all(_alive(dep, SITE_B).values()),
                60,
                every=0.5,
            )
            mission_id = upload(dep)
            done = completed(dep, mission_id)
            dep.figures["steps_two_hosts"] = done["steps"]
            valid_trace(dep, mission_id, tmp_path)
            sources = dep.get(f"/api/v1/missions/{mission_id}/trace")["sources"]
            assert set(SITE_B) <= set(sources), sorted(sources)
        finally:
            host_b.close()


def test_a_mission_across_the_sites(sites: Compose, tmp_path: Path) -> None:
    dep = sites
    a, b = dep.network("site-a"), dep.network("site-b")
    for router in ("router-a", "router-b"):
        assert _networks(dep, router) == {a, b}, router
    for r in SITE_A:
        assert _networks(dep, r) == {a}, r
    for r in SITE_B:
        assert _networks(dep, r) == {b}, r
    # Each robot on its own site's router (its one link), and site b's reach the commander
    # at site a through the routers' link only.
    linked = _linked_to(dep, SITE_A + SITE_B)
    assert linked == {r: {"router-a"} for r in SITE_A} | {r: {"router-b"} for r in SITE_B}
    assert all(_alive(dep, SITE_A + SITE_B).values())
    mission_id = upload(dep)
    done = completed(dep, mission_id)
    dep.figures["steps_sites"] = done["steps"]
    valid_trace(dep, mission_id, tmp_path)


def _cut(dep: Compose) -> None:
    run("docker", "network", "disconnect", "-f", dep.network("site-a"), _id(dep, "router-b"))
    run("docker", "network", "disconnect", "-f", dep.network("site-b"), _id(dep, "router-a"))


def _heal(dep: Compose) -> None:
    for net, router in (("site-a", "router-b"), ("site-b", "router-a")):
        if dep.network(net) not in _networks(dep, router):
            run(
                "docker",
                "network",
                "connect",
                "--alias",
                router,
                dep.network(net),
                _id(dep, router),
            )


def _id(dep: Compose, service: str) -> str:
    cid: str = dep.container(service)["Id"]
    return cid


def test_the_routers_link_cut_for_15_s(sites: Compose, tmp_path: Path) -> None:
    dep = sites
    mission_id = upload(dep)
    wait_for("three tasks achieved", lambda: achieved(dep, mission_id, 3), 120, every=0.2)
    step_cut = _mission_step(dep, mission_id)
    t0 = time.monotonic()
    _cut(dep)
    try:
        assert _networks(dep, "router-a") == {dep.network("site-a")}
        assert _networks(dep, "router-b") == {dep.network("site-b")}
        # Site b is a partition away: its robots' liveliness goes from site a (after a
        # lease), site a's robots stay.
        wait_for(
            "site b's robots lost at the commander",
            lambda: not any(_alive(dep, SITE_B).values()),
            CUT_S - 1,
            every=0.2,
        )
        dep.figures["cut_seen_s"] = round(time.monotonic() - t0, 2)
        while time.monotonic() - t0 < CUT_S:
            alive = _alive(dep, SITE_A + SITE_B)
            assert all(alive[r] for r in SITE_A), alive
            assert not any(alive[r] for r in SITE_B), alive
            time.sleep(0.5)  # a watch over the cut's 15 s, checking as it goes
    finally:
        _heal(dep)
    step_heal = _mission_step(dep, mission_id)
    t1 = time.monotonic()
    wait_for(
        "site b's robots back at the commander",
        lambda: all(_alive(dep, SITE_B).values()),
        60,
        every=0.2,
    )
    dep.figures["cut_back_s"] = round(time.monotonic() - t1, 2)
    done = completed(dep, mission_id)
    dep.figures["steps_cut"] = done["steps"]
    trace = valid_trace(dep, mission_id, tmp_path)
    # The precautions took the cut as what it is: peers gone silent or lost.
    during = [
        e
        for e in trace
        if e["ev"] == "warning" and step_cut <= int(e.get("step", -1)) <= step_heal + 30
    ]
    dep.figures["cut_warnings"] = sorted({str(e.get("precaution")) for e in during})
    dep.figures["cut_warnings_by_site"] = {
        "a": sum(e.get("robot") in SITE_A for e in during),
        "b": sum(e.get("robot") in SITE_B for e in during),
    }
    assert during, "no precaution fired while the routers' link was cut"


def _router_ips(dep: Compose) -> dict[str, str]:
    """Each router's addresses (on every network it is on) -> its name."""
    return {
        net["IPAddress"]: router
        for router in ROUTERS
        for net in dep.container(router)["NetworkSettings"]["Networks"].values()
    }


def _linked_to(dep: Compose, robots: tuple[str, ...]) -> dict[str, set[str]]:
    """The routers each robot has an established TCP link to (its container's
    /proc/net/tcp: remote port ZENOH_PORT, state 01), by name."""
    ips = _router_ips(dep)
    out: dict[str, set[str]] = {}
    for robot in robots:
        table = run("docker", "exec", _id(dep, robot), "python", "-c", READ_TCP)
        peers: set[str] = set()
        for line in table.splitlines()[1:]:
            remote, state = line.split()[2:4]
            host, port = remote.split(":")
            if state == "01" and int(port, 16) == ZENOH_PORT:
                ip = socket.inet_ntoa(bytes.fromhex(host)[::-1])  # little-endian
                peers.add(ips.get(ip, ip))
        out[robot] = peers
    return out


def _failover(dep: Compose, victim: str, robots: tuple[str, ...]) -> dict[str, float]:
    """SIGKILL `victim`'s process while `robots` are on it (`docker kill`: the engine then
    leaves it down, as a site whose router host went away); the seconds until each robot's
    state is at the commander again (a step FRESH past the commander's at the kill)."""
    cid = _id(dep, victim)
    at_kill = {r: dep.robots()[r]["step"] for r in robots}
    assert all(s is not None for s in at_kill.values()), at_kill
    t0 = time.monotonic()
    run("docker", "kill", "--signal", "KILL", cid)
    back: dict[str, float] = {}

    def all_back() -> bool:
        rb = dep.robots()
        now = time.monotonic()
        for r in robots:
            step = rb.get(r, {}).get("step")
            if r not in back and step is not None and step >= at_kill[r] + FRESH:
                back[r] = now - t0
        return len(back) == len(robots)

    wait_for(f"{victim}'s robots' states at the commander again", all_back, 60, every=POLL_S)
    assert not dep.container(victim)["State"]["Running"], f"{victim} came back meanwhile"
    return back


def _all_on(dep: Compose, robots: tuple[str, ...], router: str, seen: dict[str, set[str]]) -> bool:
    """Whether every robot's one link is to `router` (the table read into `seen`)."""
    seen.update(_linked_to(dep, robots))
    return all(v == {router} for v in seen.values())


def _started(dep: Compose, service: str) -> None:
    """`docker start` the service's container and wait until it is healthy."""
    run("docker", "start", _id(dep, service))
    wait_for(
        f"{service} running and healthy",
        lambda: dep.container(service)["State"].get("Health", {}).get("Status") == "healthy",
        120,
        every=0.5,
    )


def test_a_router_killed_its_robots_fail_over(sites: Compose, tmp_path: Path) -> None:
    dep = sites
    robots = SITE_A + SITE_B
    victim = "router-b"
    worst: list[float] = []  # per kill: its last robot's state back at the commander
    every: list[float] = []  # per robot and kill
    for n in range(KILLS):
        survivor = OTHER[victim]
        linked = _linked_to(dep, robots)
        on_victim = tuple(r for r in robots if linked[r] == {victim})
        # The first kill is site b's router with site b's robots on it; each later one the
        # router every robot failed over to at the kill before.
        assert on_victim == (SITE_B if n == 0 else robots), linked
        assert all(linked[r] == {survivor} for r in robots if r not in on_victim), linked
        mission_id = upload(dep)
        wait_for("three tasks achieved", partial(achieved, dep, mission_id, 3), 120, every=0.2)
        back = _failover(dep, victim, on_victim)
        worst.append(max(back.values()))
        every.extend(back.values())
        dep.figures.setdefault("failover", []).append(
            {
                "killed": victim,
                "robots": len(on_victim),
                "median_s": round(statistics.median(back.values()), 2),
                "last_s": round(max(back.values()), 2),
            }
        )
        # Through the other router: every robot's one link is to the survivor (a socket to
        # the dead router that heard no FIN may linger a moment: polled), and still is
        # once the victim is back (nothing moves them to it).
        seen: dict[str, set[str]] = {}
        across = partial(_all_on, dep, robots, survivor, seen)
        assert poll(across, 10, every=0.5), f"not all on {survivor}: {seen}"
        _started(dep, victim)
        linked = _linked_to(dep, robots)
        assert all(v == {survivor} for v in linked.values()), linked
        done = completed(dep, mission_id)
        dep.figures.setdefault("steps_failover", []).append(done["steps"])
        valid_trace(dep, mission_id, tmp_path)
        victim = survivor
    dep.figures["failover_median_s"] = round(statistics.median(worst), 2)
    dep.figures["failover_worst_s"] = round(max(worst), 2)
    dep.figures["failover_robot_median_s"] = round(statistics.median(every), 2)
    print(
        f"\nfailover after a router's SIGKILL, {KILLS} kills (router-b, router-a, ...), the "
        f"seconds until the last of its robots' states reaches the commander through the "
        f"other router: median {statistics.median(worst):.2f} s, worst {max(worst):.2f} s "
        f"(each: {', '.join(f'{w:.2f}' for w in worst)}; per robot: median "
        f"{statistics.median(every):.2f} s)"
    )


def _command(robot: str) -> list[str]:
    """compose.yaml's arguments of `robot`'s agent (after `python -m robot_agent`)."""
    compose = yaml.safe_load((ROOT / "compose.yaml").read_text())
    command: str = compose["services"][robot]["command"]
    return command.split()[3:]
