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
3. The commander serves the page and every file of mission_commander/static/ and its
   vendor/ folder (checked in 1), which ship as package data, reference nothing external
   and build no markup from strings.
4. Layout, labels and the queue, on the deployment: a 40-task mission whose sites sit in
   tight clusters runs, two more uploaded meanwhile are queued. The vendored layout
   library is what the page loaded (window.dagre, its pinned version); the DAG's 40 node
   boxes overlap nowhere, with every dependency drawn (soft ones dashed); the map's
   visible labels (task sites and robots, read as the browser draws them at several
   renders while the robots move) overlap nowhere and most task labels are shown; the
   queue lists both queued missions with their positions, and moves up when the first is
   aborted; the task with deadline 0 is marked late on the DAG and the map.

Rules: Debian's /usr/bin/chromium only (never a downloaded browser), flags
--headless --no-sandbox --disable-gpu --disable-background-networking, a fresh profile
directory per test; waits poll against deadlines (Playwright's expect / wait_for); every
process is stopped in a finally.
"""

from __future__ import annotations

import fnmatch
import json
import os
import random
import re
import shutil
import subprocess
import sys
import time
import tomllib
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
DAGRE_VERSION = "3.1.5"  # mission_commander/static/vendor/README.md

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
        expect(page.locator('#dag .edge.hard[data-edge="push_a1>extra_find"]')).to_have_count(1)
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
            f" max {stats['maxMs']:.1f} ms (by view, ms total:"
            f" { {k: round(v, 1) for k, v in stats['views'].items()} });"
            f" {victim} greyed out {greyed_after:.2f} s after"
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


def static_files() -> list[Path]:
    """Every file of mission_commander/static/, its vendor/ folder included."""
    return sorted(p for p in STATIC_DIR.rglob("*") if p.is_file() and "__pycache__" not in p.parts)


def check_served_files(api: str) -> None:
    """The commander serves the page and every file of mission_commander/static/."""
    page = httpx.get(f"{api}/", timeout=5)
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert 'src="static/app.js"' in page.text
    assert 'src="static/vendor/dagre.min.js"' in page.text
    for path in static_files():
        name = path.relative_to(STATIC_DIR).as_posix()
        r = httpx.get(f"{api}/static/{name}", timeout=5)
        assert r.status_code == 200 and r.content == path.read_bytes(), name
        if path.suffix in (".js", ".css"):
            kind = "javascript" if path.suffix == ".js" else "text/css"
            assert kind in r.headers["content-type"], (path.name, r.headers["content-type"])
    config = httpx.get(f"{api}/api/v1/dashboard/config", timeout=5).json()
    assert config == {"mode": "live", "auth": True, "faults": True, "tick_s": 0.1}
    refused = httpx.post(f"{api}/api/v1/dashboard/faults", json={"type": "kill"}, timeout=5)
    assert refused.status_code == 401  # the proxy checks the token too


def shipped(path: str, patterns: list[str]) -> bool:
    """Whether a package-data glob takes `path` (a `*` stays within one folder, `**` not)."""
    folder, _, name = path.rpartition("/")
    for pattern in patterns:
        if "**" in pattern:
            if fnmatch.fnmatch(path, pattern.replace("**/", "*")):
                return True
            continue
        p_folder, _, p_name = pattern.rpartition("/")
        if p_folder == folder and fnmatch.fnmatch(name, p_name):
            return True
    return False


def test_page_files_ship_with_the_package() -> None:
    """Every file of the page is package data (a wheel, the compose image), vendor/ too."""
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["mission_commander"]
    names = {p.relative_to(STATIC_DIR).as_posix() for p in static_files()}
    # setuptools' package-data globs do not descend into folders: each needs its pattern.
    unshipped = [n for n in sorted(names) if not shipped(f"static/{n}", patterns)]
    assert not unshipped, (
        f"not package data (pyproject.toml [tool.setuptools.package-data] mission_commander"
        f" = {patterns}): {unshipped}"
    )


def test_page_files_load_nothing_external() -> None:
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert '"static/*"' in pyproject
    names = {p.relative_to(STATIC_DIR).as_posix() for p in static_files()}
    assert {"index.html", "app.js", "style.css", "map.js", "dag.js", "labels.js"} <= names
    assert {"vendor/dagre.min.js", "vendor/LICENSE.dagre", "vendor/README.md"} <= names
    assert DAGRE_VERSION in (STATIC_DIR / "vendor" / "README.md").read_text()
    for path in static_files():
        text = path.read_text(encoding="utf-8")
        # No URL but the SVG namespace; no markup built from strings.
        assert not re.search(r"https?://(?!www\.w3\.org/2000/svg)", text), path.name
        assert not re.search(r"innerHTML|outerHTML|insertAdjacentHTML|document\.write", text), (
            path.name
        )


# --------------------------------------------------------------------------- 4. layout


CLUSTER = [(0.0, 0.0), (3.0, 1.0), (1.0, 3.5), (4.0, 4.0), (-2.0, 2.5)]  # tight: labels collide


def clustered_mission(tasks: int = 40, seed: int = 3) -> dict[str, Any]:
    """`tasks` tasks (push, for any of construction-9's robots) in layers of 5, each layer's
    sites in one tight cluster of the 100 x 100 world (a square's label would cover its
    neighbours'), hard dependencies on the layer before, some soft ones; no team (the live
    robots). t00 has deadline 0: it is late from the first step on. The work makes it run
    for minutes: it must still run when the test ends (it is aborted), or the queued one
    would take its place."""
    rng = random.Random(seed)
    centres = [(15 + 23 * (i % 4), 25 + 45 * (i // 4)) for i in range(8)]
    out: list[dict[str, Any]] = []
    for j in range(tasks):
        layer = j // 5
        cx, cy = centres[layer % len(centres)]
        dx, dy = CLUSTER[j % 5]
        before = [f"t{k:02d}" for k in range(max(0, (layer - 1) * 5), layer * 5)]
        hard = sorted(rng.sample(before, min(len(before), rng.randint(1, 2)))) if before else []
        rest = [t for t in before if t not in hard]
        soft = [rng.choice(rest)] if rest and rng.random() < 0.3 else []
        task: dict[str, Any] = {
            "id": f"t{j:02d}", "kind": "push", "reqcap": ["push"], "reqno": rng.choice([1, 2]),
            "location": [cx + dx, cy + dy], "work": rng.randint(30, 60),
            "hard_deps": hard, "soft_deps": soft,
        }  # fmt: skip
        if j == 0:
            task["deadline"] = 0
        out.append(task)
    return {"name": "clustered-40", "tasks": out}


BOXES = """(selector) => [...document.querySelectorAll(selector)].map((el) => {
  const b = el.getBoundingClientRect();
  const owner = el.closest('[data-task],[data-robot]');
  return {id: owner ? (owner.dataset.task || owner.dataset.robot) : '', x0: b.left, y0: b.top,
          x1: b.right, y1: b.bottom};
}).filter((b) => b.x1 - b.x0 > 0 && b.y1 - b.y0 > 0)"""
TOLERANCE_PX = 0.5
LABEL_STATE = """() => [...document.querySelectorAll('#map .task text.label')].slice(0, 3).map(
  (el) => ({x: el.getAttribute('x'), y: el.getAttribute('y'), cls: el.getAttribute('class'),
            font: el.getAttribute('font-size'), len: el.getComputedTextLength(),
            box: el.getBoundingClientRect().toJSON(),
            viewBox: el.ownerSVGElement.getAttribute('viewBox')}))"""


def overlapping(boxes: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """The pairs of boxes that overlap by more than TOLERANCE_PX both ways."""
    pairs = []
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            dx = min(a["x1"], b["x1"]) - max(a["x0"], b["x0"])
            dy = min(a["y1"], b["y1"]) - max(a["y0"], b["y0"])
            if dx > TOLERANCE_PX and dy > TOLERANCE_PX:
                pairs.append((a["id"], b["id"]))
    return pairs


def submit(dep: Deployment, body: dict[str, Any]) -> dict[str, Any]:
    r = httpx.post(f"{dep.api}/api/v1/missions", json=body, headers=dep.auth, timeout=10)
    assert r.status_code == 202, r.text
    answer: dict[str, Any] = r.json()
    return answer


def test_dashboard_dag_layout_map_labels_and_queue(deployment: Deployment, tmp_path: Path) -> None:
    dep = deployment
    mission = clustered_mission()
    first = submit(dep, mission)
    assert first["state"] == "distributing", first
    queued = [
        submit(dep, json.loads(MISSION.read_text())),
        submit(dep, json.loads(MISSION.read_text()) | {"name": "construction-9-again"}),
    ]
    assert [q["state"] for q in queued] == ["queued", "queued"], queued
    with browser(tmp_path / "profile") as (page, errors):
        page.goto(f"{dep.api}/")
        expect(page.get_by_test_id("conn")).to_have_text("live", timeout=20_000)
        expect(page.get_by_test_id("mission-name")).to_have_text("clustered-40", timeout=20_000)

        # The layout library is the vendored one, at its pinned version.
        assert page.evaluate("() => typeof window.dagre") == "object"
        assert page.evaluate("() => window.dagre.version") == DAGRE_VERSION

        # The DAG: 40 nodes, no two boxes overlapping, every dependency an edge.
        nodes = page.locator("#dag .node")
        expect(nodes).to_have_count(40, timeout=30_000)
        hard = sum(len(t["hard_deps"]) for t in mission["tasks"])
        soft = sum(len(t["soft_deps"]) for t in mission["tasks"])
        expect(page.locator("#dag .edge.hard")).to_have_count(hard)
        expect(page.locator("#dag .edge.soft")).to_have_count(soft)
        dag = page.evaluate(BOXES, "#dag .node rect.box")
        assert len(dag) == 40, dag
        assert not overlapping(dag), overlapping(dag)
        widths = sorted(b["x1"] - b["x0"] for b in dag)
        assert widths[0] >= 50, f"DAG nodes drawn {widths[0]:.0f} px wide: not readable"
        # Ranks run left to right: each task right of its hard dependencies.
        x = {b["id"]: b["x0"] for b in dag}
        for t in mission["tasks"]:
            for d in t["hard_deps"]:
                assert x[d] < x[t["id"]], (d, t["id"])

        # The map: the visible labels never overlap, at several renders while robots move.
        expect(page.locator("#map .task")).to_have_count(40)
        expect(page.get_by_test_id("mission-state")).to_have_text("running", timeout=60_000)
        shown_tasks = 0
        for _ in range(5):
            count = page.evaluate("() => window.__mrcfRenderStats.count")
            page.wait_for_function(
                f"() => window.__mrcfRenderStats.count > {count + 3}", timeout=10_000
            )
            labels = page.evaluate(BOXES, "#map text.label")
            bad = overlapping(labels)
            assert not bad, f"overlapping map labels: {bad}"
            tasks_shown = [b for b in labels if b["id"].startswith("t")]
            shown_tasks = len(tasks_shown)
            if shown_tasks < 36:
                page.screenshot(path=str(tmp_path / "dashboard-labels-missing.png"))
            assert shown_tasks >= 36, f"only {shown_tasks} of 40 task labels placed: " + json.dumps(
                page.evaluate(LABEL_STATE)
            )
            assert len(labels) - shown_tasks >= 5, "robot labels missing"

        # The queue: both queued missions with their positions; the first leaves, the
        # second moves up.
        queue = page.get_by_test_id("queue")
        expect(queue).to_be_visible()
        one = page.get_by_test_id(f"queue-item-{queued[0]['id']}")
        two = page.get_by_test_id(f"queue-item-{queued[1]['id']}")
        expect(one).to_have_text("#1 construction-9", timeout=10_000)
        expect(two).to_have_text("#2 construction-9-again", timeout=10_000)
        r = httpx.post(
            f"{dep.api}/api/v1/missions/{queued[0]['id']}/abort", headers=dep.auth, timeout=10
        )
        assert r.status_code == 202, r.text
        expect(one).to_have_count(0, timeout=10_000)
        expect(two).to_have_text("#1 construction-9-again", timeout=10_000)
        expect(page.get_by_test_id("mission-name")).to_have_text("clustered-40")

        # The late task (deadline 0) is marked on the DAG and the map, counted in the header.
        expect(page.locator('#dag .node.late[data-task="t00"]')).to_have_count(1, timeout=20_000)
        expect(page.locator('#map .task.late[data-task="t00"]')).to_have_count(1)
        expect(page.get_by_test_id("mission-facts")).to_contain_text("late")
        expect(page.get_by_test_id("mission-name")).to_have_text("clustered-40")
        expect(page.get_by_test_id("mission-state")).to_have_text("running")
        page.screenshot(path=str(tmp_path / "dashboard-clustered-40.png"))
        print(f"\nclustered-40: {shown_tasks} of 40 task labels placed; screenshot in {tmp_path}")
        for mid in (queued[1]["id"], first["id"]):
            httpx.post(f"{dep.api}/api/v1/missions/{mid}/abort", headers=dep.auth, timeout=10)
        assert not errors, "\n".join(errors)
