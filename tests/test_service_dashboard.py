"""The dashboard in a real browser: Debian's Chromium, driven by Playwright, loads the page
from a running daemon (uvicorn on loopback, the daemon on the virtual bus fed a simulated
drive), sees its plots update from the live stream, uploads a model through the page's form
and sees it swapped in, and saves a screenshot (``HIL_DASHBOARD_SCREENSHOT=PATH`` keeps a
copy, e.g. for docs/img/dashboard.png).

scripts/test.sh installs Chromium (scripts/setup.sh --browser) and sets
HIL_REQUIRE_BROWSER=1, so in CI a missing browser fails instead of skipping.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from pathlib import Path

import pytest

from hil.canbus import make_bus
from hil.canbus.codec import Codec
from hil.canbus.contract import load_contract
from hil.canbus.drive_frames import sensor_frames
from hil.clock import MonotonicClock
from hil.trace.player import Player
from service.api.server import ApiServer
from service.config import DaemonConfig
from service.daemon import Daemon, open_runner
from tests.onnx_models import card_for, constant_model
from tests.waiting import wait_until

#: Against the wall clock (threads, processes, real sleeps): scripts/beside_busy_loop.sh
#: runs these beside a busy loop.
pytestmark = pytest.mark.realtime

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-quic"]
TOKEN = "dashboard-token"
DRIVE_S = 20.0


def _browser_or_skip() -> None:
    if not Path(CHROMIUM).is_file():
        if os.environ.get("HIL_REQUIRE_BROWSER") == "1":
            pytest.fail(f"HIL_REQUIRE_BROWSER=1 but {CHROMIUM} is missing "
                        "(scripts/setup.sh --browser installs it)")
        pytest.skip(f"{CHROMIUM} is not installed (scripts/setup.sh --browser)")


@pytest.mark.slow
def test_dashboard_updates_live_and_swaps_a_model_from_the_page(tmp_path):
    _browser_or_skip()
    from playwright.sync_api import sync_playwright

    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=DRIVE_S))
    frames = list(sensor_frames(record, Codec(load_contract())))
    config = DaemonConfig(interface="virtual", channel="dashboard-test", status_every_s=0)
    daemon = Daemon(config, open_runner(config))
    daemon.models.store_dir = tmp_path / "models"
    stop = threading.Event()
    worker = threading.Thread(target=daemon.run, args=(stop,))
    worker.start()
    assert daemon.started.wait(30)
    sensors = make_bus("virtual", "dashboard-test")
    player_stop = threading.Event()
    player = threading.Thread(target=Player(sensors, lambda: frames, MonotonicClock(),
                                            spin_s=0.0).run, args=(player_stop,))
    player.start()
    api = ApiServer(daemon, "127.0.0.1", 0, TOKEN)
    api.start()
    # The API's threads yield the core to the cycle (nice +10 against the test's own).
    base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    assert os.getpriority(os.PRIO_PROCESS, api.thread.native_id) == min(base + 10, 19)
    graph = constant_model(1.5)
    (tmp_path / "model.onnx").write_bytes(graph)
    (tmp_path / "model.json").write_bytes(card_for(graph))
    shot = tmp_path / "dashboard.png"
    try:
        url = f"http://127.0.0.1:{api.bound_port}/"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 1500})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(url)
            # Six uPlot charts, fed by the stream and redrawn as it arrives.
            page.wait_for_function("document.querySelectorAll('.uplot').length === 7")
            page.wait_for_function(
                "window.hilDashboard.updates > 40 && window.hilDashboard.draws > 10 && "
                "window.hilDashboard.last && window.hilDashboard.last.valid", timeout=30_000)
            first = page.evaluate("window.hilDashboard.last.cycles")
            time.sleep(0.5)
            later = page.evaluate("window.hilDashboard.last.cycles")
            assert later > first  # still live
            assert page.text_content("#state") == "valid"
            assert page.evaluate("window.hilDashboard.stats.cycles") > 0
            # Upload through the form; the page reports it and the daemon runs the new model.
            page.set_input_files("input[name=card]", str(tmp_path / "model.json"))
            page.set_input_files("input[name=onnx]", str(tmp_path / "model.onnx"))
            page.fill("input[name=token]", TOKEN)
            page.click("button[type=submit]")
            page.wait_for_function(
                "document.getElementById('upload-result').textContent.startsWith('accepted')")
            wait_until(lambda: daemon.models.swaps >= 1, timeout_s=10)
            assert daemon.models.swaps == 1 and daemon.models.active.source == "upload"
            version = f"0x{daemon.models.active.version:X}"
            page.wait_for_function(
                f"document.getElementById('model').textContent.includes('({version})')")
            # A shadow candidate beside it (through the API): the page shows its runs.
            import httpx

            shadow_graph = constant_model(0.8)
            resp = httpx.post(f"{url}model/shadow", headers={"Authorization": f"Bearer {TOKEN}"},
                              files={"card": ("model.json", card_for(shadow_graph)),
                                     "onnx": ("model.onnx", shadow_graph)}, timeout=30)
            assert resp.status_code == 202, resp.text
            page.wait_for_function("document.getElementById('model-card').textContent"
                                   ".includes(' runs, p99 ')", timeout=15_000)
            # And back to the bundled model with the page's rollback button.
            page.click("#rollback")
            page.wait_for_function(
                "document.getElementById('upload-result').textContent.startsWith('rolling')")
            wait_until(lambda: daemon.models.swaps >= 2, timeout_s=10)
            assert daemon.models.active.source == "rollback"
            time.sleep(3.0)  # the bundled model's predictions on the plots, the next polls
            page.screenshot(path=str(shot), full_page=True)
            assert not errors, errors
            browser.close()
    finally:
        api.stop()
        player_stop.set()
        player.join(30)
        stop.set()
        worker.join(30)
        sensors.shutdown()
    assert shot.stat().st_size > 30_000  # a rendered page, not a blank one
    keep = os.environ.get("HIL_DASHBOARD_SCREENSHOT")
    if keep:
        shutil.copy(shot, keep)
