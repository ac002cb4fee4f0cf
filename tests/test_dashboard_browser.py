"""The operator dashboard in a real browser: headless Chromium driven by Playwright.

1. The whole deployment (`mrcf up --no-mission`, as in tests/test_e2e_deployment.py): the
   page shows the 9 robots on the map; with the API token entered, construction-9 is
   uploaded through the page's file input; a coalition row with its leader shows up
   while the mission runs; a drop rate set through the controls is listed; a robot
   killed through the controls is greyed out on the map within 3 s; the mission reaches
   "completed"; a task added over REST and one cancelled show in the DAG and on the
   map while it runs (the arrival as a new node, the cancelled one greyed); the page
   logged no console error (but the browser's own report of the
   deliberately refused upload). Screenshots (running, completed) go to
   the test's directory; with MRCF_UPDATE_SCREENSHOT=1 the running one also replaces
   docs/figures/dashboard.png, the README's screenshot.
2. Responsiveness: `mrcf replay` over a simulated 30-robot, 200-task run at x10 speed;
   the page keeps rendering (window.__mrcfRenderStats) and the mean / max render time per
   update is printed (no timing threshold is asserted: machines differ).
3. The commander serves the page and every file of mission_commander/static/ (checked
   in 1), which ships as package data, references nothing external and builds no markup
   from strings.

Rules: Debian's /usr/bin/chromium only (never a downloaded browser), flags
--headless --no-sandbox --disable-gpu --disable-background-networking, a fresh profile
directory per test; waits poll against deadlines (Playwright's expect / wait_for); every
process is stopped in a finally.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import ConsoleMessage, Page, expect, sync_playwright

from mission_commander.routes.dashboard import STATIC_DIR
from services.devtools.testbed import ROOT, free_port, wait_for
from tests.deployment import TOKEN, Deployment, deployed, stop_process

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
MISSION = ROOT / "missions" / "construction-9.json"
HEAVY = ("r6", "r7", "r8", "r9")
FIGURE = ROOT / "docs" / "figures" / "dashboard.png"
VIEWPORT = {"width": 1400, "height": 900}

BAD_MISSION = {
    "name": "bad",
    "tasks": [{"id": "a", "kind": "k", "reqcap": ["sense"], "reqno": 0, "location": [1, 1],
               "work": 1}],
}  # fmt: skip
REJECTED_UPLOAD = re.compile(r"status of 422 .*/api/v1/missions\b")
# Drop a file on the mission drop zone, as a drag and drop from the desktop does.
DROP_FILE = """(text) => {
  const dt = new DataTransfer();
  dt.items.add(new File([text], 'bad.json', {type: 'application/json'}));
  const zone = document.querySelector('[data-testid="mission-drop"]');
  for (const type of ['dragover', 'drop']) {
    zone.dispatchEvent(new DragEvent(type, {dataTransfer: dt, bubbles: true, cancelable: true}));
  }
}"""


def test_debian_chromium_is_installed() -> None:
    """The browser tests need Debian's chromium (.ci/run installs it): never skip them."""
    assert CHROMIUM.exists(), "install Debian's chromium package (it gives /usr/bin/chromium)"


# --------------------------------------------------------------------------- helpers


@pytest.fixture
def deployment(tmp_path: Path) -> Iterator[Deployment]:
    with deployed(tmp_path) as dep:
        yield dep


@contextmanager
def browser(profile: Path) -> Iterator[tuple[Page, list[str]]]:
    """A page of a fresh headless Chromium, and the console errors and page errors it logs."""
    errors: list[str] = []

    def on_console(msg: ConsoleMessage) -> None:
        if msg.type == "error":
            errors.append(f"console error: {msg.text} ({msg.location})")

    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(profile),
            executable_path=str(CHROMIUM),
            args=FLAGS,
            headless=True,
            viewport=VIEWPORT,  # type: ignore[arg-type]
        )
        try:
            page = context.pages[0] if context.pages else context.new_page()
            page.on("console", on_console)
            page.on("pageerror", lambda exc: errors.append(f"page error: {exc}"))
            yield page, errors
        finally:
            context.close()


def map_marker(page: Page, robot: str) -> Any:
    return page.locator(f'#map [data-testid="robot-{robot}"]')


def render_stats(page: Page) -> dict[str, Any]:
    stats: dict[str, Any] = page.evaluate("() => ({...window.__mrcfRenderStats})")
    return stats


# --------------------------------------------------------------------------- 1. live


def test_dashboard_follows_a_live_mission_and_its_controls_act(
    deployment: Deployment, tmp_path: Path
) -> None:
    dep = deployment
    check_served_files(dep.api)
    with browser(tmp_path / "profile") as (page, errors):
        page.goto(f"{dep.api}/")
        expect(page.get_by_test_id("conn")).to_have_text("live", timeout=20_000)
        markers = page.locator('#map [data-testid^="robot-"]')
        expect(markers).to_have_count(9, timeout=30_000)
        for i in range(1, 10):
            expect(map_marker(page, f"r{i}")).to_be_visible()

        # Controls need the token. A mission dropped on the drop zone that the commander
        # rejects: its 422 field/reason list shows next to the field.
        expect(page.get_by_test_id("mission-file")).to_be_disabled()
        page.get_by_test_id("token-input").fill(TOKEN)
        page.evaluate(DROP_FILE, json.dumps(BAD_MISSION))
        expect(page.get_by_test_id("control-result")).to_contain_text("bad.json: ready")
        page.get_by_test_id("mission-upload").click()
        expect(page.get_by_test_id("upload-errors")).to_contain_text(
            "tasks.0.reqno: task 'a': reqno must be >= 1", timeout=10_000
        )
        # Then construction-9 through the file input.
        page.get_by_test_id("mission-file").set_input_files(MISSION)
        upload = page.get_by_test_id("mission-upload")
        expect(upload).to_be_enabled(timeout=5_000)
        upload.click()
        expect(page.get_by_test_id("control-result")).to_contain_text("mission ", timeout=15_000)
        expect(page.get_by_test_id("upload-errors")).to_be_empty()
        state = page.get_by_test_id("mission-state")
        expect(state).to_have_text("running", timeout=60_000)

        # A coalition row with its leader, while the mission runs.
        leader = page.locator('#coalitions tr[data-testid^="coalition-"] td.leader').first
        expect(leader).to_have_text(re.compile(r"^r\d$"), timeout=60_000)
        assert state.inner_text() == "running"
        page.wait_for_function(
            "() => document.querySelectorAll('#map .robot.role-leader').length > 0",
            timeout=30_000,
        )
        # The DAG and the map show the 16 tasks; robots are linked to their tasks.
        expect(page.locator("#dag .node")).to_have_count(16)
        expect(page.locator("#map .task")).to_have_count(16)

        # A task arrives over REST (after push_a1) and one is cancelled: both show live.
        mission_id = dep.get("/api/v1/missions")[0]["id"]  # the newest: the one running
        arrival = {"id": "extra_find", "kind": "find", "reqcap": ["sense"], "reqno": 1}
        arrival |= {"location": [50, 50], "work": 3, "hard_deps": ["push_a1"]}
        r = httpx.post(
            f"{dep.api}/api/v1/missions/{mission_id}/tasks",
            json={"tasks": [arrival]},
            headers=dep.auth,
            timeout=10,
        )
        assert r.status_code == 202, r.text
        expect(page.locator("#dag .node")).to_have_count(17, timeout=10_000)
        expect(page.locator("#map .task")).to_have_count(17, timeout=10_000)
        expect(page.locator('#dag [data-testid="dag-extra_find"]')).to_have_count(1)
        r = httpx.delete(
            f"{dep.api}/api/v1/missions/{mission_id}/tasks/push_d3", headers=dep.auth, timeout=10
        )
        assert r.status_code == 202, r.text
        expect(page.locator("#dag .node.st-cancelled")).to_have_count(1, timeout=10_000)

        # A drop rate through the controls (the commander proxies it to the injector).
        page.get_by_test_id("drop-rate").fill("0.1")
        page.get_by_test_id("drop-target").select_option("*")
        page.get_by_test_id("drop-set").click()
        expect(page.get_by_test_id("faults")).to_contain_text(
            "drop 10% on all robots", timeout=10_000
        )

        # A few tasks achieved and a coalition with members at work: the README's screenshot.
        page.wait_for_function(
            "() => document.querySelectorAll('#dag .node.st-achieved').length >= 5"
            " && document.querySelectorAll('#map .link:not(.lead)').length > 0",
            timeout=120_000,
        )
        running_shot = tmp_path / "dashboard-running.png"
        page.screenshot(path=str(running_shot))
        if os.environ.get("MRCF_UPDATE_SCREENSHOT") == "1":
            FIGURE.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(running_shot, FIGURE)

        # Kill a robot through the controls: greyed out on the map within 3 s.
        robots = {r["id"]: r for r in dep.try_get("/api/v1/robots") or []}
        victim = next((h for h in HEAVY if robots.get(h, {}).get("task")), "r7")
        page.get_by_test_id("kill-target").select_option(victim)
        page.get_by_test_id("kill-robot").click()
        clicked = time.monotonic()
        expect(map_marker(page, victim)).to_have_class(re.compile(r"\bdead\b"), timeout=3_000)
        greyed_after = time.monotonic() - clicked
        assert greyed_after <= 3.0, f"{victim} greyed out only after {greyed_after:.1f} s"
        title = map_marker(page, victim).locator("title").text_content() or ""
        assert f"{victim} dead" in title and "died" in title, title
        expect(page.get_by_test_id("control-result")).to_contain_text(f"killed {victim}")
        expect(page.get_by_test_id(f"robot-row-{victim}")).to_have_class(re.compile(r"\bdead\b"))

        expect(state).to_have_text("completed", timeout=200_000)
        # 16 tasks, one arrived, one cancelled
        expect(page.locator("#dag .node.st-achieved")).to_have_count(16, timeout=10_000)
        expect(page.locator("#dag .node.st-cancelled")).to_have_count(1)
        page.get_by_test_id("log-filter-kind").fill("failure")
        expect(page.get_by_test_id("event-log")).to_contain_text(victim, timeout=5_000)
        page.get_by_test_id("log-filter-kind").fill("")
        expect(page.get_by_test_id("mission-abort")).to_be_disabled()
        page.screenshot(path=str(tmp_path / "dashboard-completed.png"))
        stats = render_stats(page)
        # The browser reports the deliberately rejected upload's 422 as a failed load.
        unexpected = [e for e in errors if not REJECTED_UPLOAD.search(e)]
        print(
            f"\nlive construction-9: {stats['count']} renders, mean {stats['meanMs']:.2f} ms,"
            f" max {stats['maxMs']:.1f} ms; {victim} greyed out {greyed_after:.2f} s after"
            f" the click; screenshots in {tmp_path}; {len(errors) - len(unexpected)} browser"
            " report(s) of the refused upload ignored"
        )
        assert not unexpected, "\n".join(unexpected)


# --------------------------------------------------------------------------- 2. 30 x 200


def big_mission(robots: int = 30, tasks: int = 200, seed: int = 7) -> dict[str, Any]:
    """A random layered mission: `tasks` tasks in layers of 20 (up to 2 hard dependencies
    among the two layers before, sometimes a soft one in the same layer), `robots` robots
    with one or two of four capabilities, on a 200 x 200 world."""
    rng = random.Random(seed)
    caps = ["sense", "push", "lift", "heavy"]
    team = [
        {
            "id": f"r{i + 1}",
            "capabilities": sorted({caps[i % 4], rng.choice(caps)}),
            "speed": rng.choice([0.8, 1.0, 1.5]),
            "start": [round(rng.uniform(0, 200), 1), round(rng.uniform(0, 200), 1)],
        }
        for i in range(robots)
    ]
    out: list[dict[str, Any]] = []
    for j in range(tasks):
        layer_start = (j // 20) * 20
        earlier = [t["id"] for t in out[max(0, layer_start - 40) : layer_start]]
        hard = sorted(rng.sample(earlier, min(len(earlier), rng.randint(0, 2))))
        same = [t["id"] for t in out[layer_start:j]]
        soft = [rng.choice(same)] if same and rng.random() < 0.15 else []
        out.append(
            {
                "id": f"t{j:03d}",
                "kind": "k",
                "reqcap": [rng.choice(caps)],
                "reqno": rng.choice([1, 1, 2, 3]),
                "location": [round(rng.uniform(0, 200), 1), round(rng.uniform(0, 200), 1)],
                "work": rng.randint(2, 6),
                "hard_deps": hard,
                "soft_deps": soft,
            }
        )
    return {"name": "big-30x200", "tasks": out, "team": team}


def test_dashboard_stays_responsive_with_30_robots_and_200_tasks(tmp_path: Path) -> None:
    mission = tmp_path / "big.json"
    mission.write_text(json.dumps(big_mission()))
    trace = tmp_path / "big.jsonl"
    sim = subprocess.run(
        [sys.executable, "-m", "services.devtools.cli", "sim", "--mission", str(mission),
         "--seed", "1", "--loss", "0.1", "--trace", str(trace)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert sim.returncode == 0, sim.stdout + sim.stderr
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.devtools.cli", "replay", str(trace),
         "--mission", str(mission), "--port", str(port), "--paused"],
        cwd=ROOT,
        stdout=(tmp_path / "replay.log").open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip
    try:

        def up() -> dict[str, Any] | None:
            try:
                body: dict[str, Any] = httpx.get(f"{base}/api/v1/replay", timeout=2).json()
                return body
            except (httpx.HTTPError, ValueError):
                return None

        status = wait_for("the replay server", up, 120)
        steps = int(status["steps"])
        with browser(tmp_path / "profile") as (page, errors):
            page.goto(f"{base}/")
            expect(page.locator('#map [data-testid^="robot-"]')).to_have_count(30, timeout=30_000)
            expect(page.locator("#dag .node")).to_have_count(200, timeout=30_000)
            expect(page.get_by_test_id("replay-bar")).to_be_visible()
            # Count from here: the first layout of 200 nodes is not an update.
            first = render_stats(page)
            before = page.evaluate(
                "() => ({...Object.assign(window.__mrcfRenderStats, {maxMs: 0, views: {}})})"
            )
            page.get_by_test_id("replay-speed").select_option("10")
            page.get_by_test_id("replay-play").click()
            expect(page.get_by_test_id("replay-play")).to_have_text("pause", timeout=5_000)
            target = min(steps, 400)  # 40 s of mission time: 4 s of updates at x10
            wait_for(
                f"the replay to reach step {target}",
                lambda: (s := up()) is not None and s["step"] >= target,
                60,
            )
            page.wait_for_function(
                f"() => window.__mrcfRenderStats.count > {before['count'] + 10}", timeout=10_000
            )
            stats = render_stats(page)
            page.screenshot(path=str(tmp_path / "dashboard-30x200.png"))
            renders = stats["count"] - before["count"]
            mean = (stats["totalMs"] - before["totalMs"]) / max(1, renders)
            print(
                f"\n30 robots x 200 tasks at x10: {renders} renders for"
                f" {stats['messages'] - before['messages']} stream messages; render time per"
                f" update mean {mean:.2f} ms, max {stats['maxMs']:.1f} ms (the first layout"
                f" and snapshot before: max {first['maxMs']:.1f} ms); by view (ms total):"
                f" { {k: round(v, 1) for k, v in stats['views'].items()} }"
            )
            assert renders > 10, stats
            assert not errors, "\n".join(errors)
    finally:
        leftovers = stop_process(proc, set())
        assert not leftovers


# --------------------------------------------------------------------------- 3. files


def check_served_files(api: str) -> None:
    """The commander serves the page and every file of mission_commander/static/."""
    page = httpx.get(f"{api}/", timeout=5)
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert 'src="static/app.js"' in page.text
    for path in sorted(STATIC_DIR.iterdir()):
        r = httpx.get(f"{api}/static/{path.name}", timeout=5)
        assert r.status_code == 200 and r.content == path.read_bytes(), path.name
        if path.suffix in (".js", ".css"):
            kind = "javascript" if path.suffix == ".js" else "text/css"
            assert kind in r.headers["content-type"], (path.name, r.headers["content-type"])
    config = httpx.get(f"{api}/api/v1/dashboard/config", timeout=5).json()
    assert config == {"mode": "live", "auth": True, "faults": True, "tick_s": 0.1}
    refused = httpx.post(f"{api}/api/v1/dashboard/faults", json={"type": "kill"}, timeout=5)
    assert refused.status_code == 401  # the proxy checks the token too


def test_page_files_ship_with_the_package_and_load_nothing_external() -> None:
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert 'mission_commander = ["static/*"]' in pyproject
    names = {p.name for p in STATIC_DIR.iterdir()}
    assert {"index.html", "app.js", "style.css", "map.js", "dag.js"} <= names
    for path in STATIC_DIR.iterdir():
        text = path.read_text(encoding="utf-8")
        # No URL but the SVG namespace; no markup built from strings.
        assert not re.search(r"https?://(?!www\.w3\.org/2000/svg)", text), path.name
        assert not re.search(r"innerHTML|outerHTML|insertAdjacentHTML|document\.write", text), (
            path.name
        )
