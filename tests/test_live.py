"""The leader's live view (`--web HOST:PORT`) during a real mission on loopback."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from skyseg_edge.emulation.link import WIFI_A2A_RATE_BIT_S
from skyseg_edge.recording.reader import Recording
from skyseg_edge.recording.schemas import RADIO_TOPIC
from skyseg_edge.transport import free_loopback_ports
from swarm_support import random_weights, skyseg, start, stop_all, wait_for
from test_report import Page

pytest.importorskip("aiohttp")
pytestmark = pytest.mark.slow

FRAMES = 3


def _get(url: str, data: bytes | None = None) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, data=data), timeout=10) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as error:
        return error.code, error.read()


def _state(base: str) -> dict | None:
    try:
        return json.loads(_get(base + "state.json")[1])
    except (OSError, ValueError):
        return None


def _chromium():
    webdriver = pytest.importorskip("selenium.webdriver")
    if shutil.which("chromedriver") is None or shutil.which("chromium") is None:
        return None
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1300,1100"):
        options.add_argument(argument)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=webdriver.ChromeService(executable_path=shutil.which("chromedriver")),
                            options=options)


def _radio_checked(radio: dict, received_payload_bytes: int | None) -> dict[str, float]:
    """The busy fractions of a frame's radio channels under wifi-a2a; with the payload bytes the
    leader received from follower 1 in the frame, that link's busy time is their air time."""
    assert radio["link_profile"] == "wifi-a2a" and radio["window_device_ms"] > 0
    fractions = {c["channel"]: c["busy_fraction"] for c in radio["channels"]}
    assert set(fractions) <= {"leader->follower-1", "follower-1->leader", "radio leader"}, fractions
    assert all(0 <= f <= 1 for f in fractions.values()), fractions
    busy = {c["channel"]: c["busy_ms"] for c in radio["channels"]}
    assert all(busy[c] == pytest.approx(fractions[c] * radio["window_device_ms"]) for c in busy)
    if received_payload_bytes:
        air_ms = 8 * received_payload_bytes / WIFI_A2A_RATE_BIT_S * 1000
        assert busy["follower-1->leader"] == pytest.approx(air_ms, abs=0.01), (busy, air_ms)
        assert busy["radio leader"] >= busy["follower-1->leader"]
    return fractions


def test_the_live_page_follows_a_flying_mission_read_only(tmp_path):
    """Over wifi-a2a, recorded: the page shows the radio's busy fraction of each frame, the
    recording carries the same, and the page says when the mission is done."""
    (tmp_path / "weights").mkdir()
    leader, follower = random_weights(tmp_path / "weights")
    port = free_loopback_ports(1)[0]
    base = f"http://127.0.0.1:{port}/"
    out = tmp_path / "out"
    swarm = start(skyseg("swarm", "--followers", "1", "--frames", str(FRAMES), "--out", str(out),
                         "--quiet", "--insecure", "--no-pictures", "--leader-weights", str(leader),
                         "--follower-weights", str(follower), "--web", f"127.0.0.1:{port}",
                         "--link", "wifi-a2a", "--record", str(out / "mission.mcap")), tmp_path / "swarm.log")
    browser = None
    try:
        wait_for(lambda: _state(base) is not None or swarm.poll() is not None, 120, "the live view")
        status, page = _get(base)
        assert status == 200 and b"skyseg-edge live" in page
        for tag, attrs in Page(page.decode()).tags:  # nothing loads from elsewhere
            for name, value in attrs.items():
                if name in ("src", "href"):
                    assert value.startswith("data:"), (tag, name, value)
        assert _get(base, data=b"x")[0] == 405 and _get(base + "state.json", data=b"x")[0] == 405, "read-only"
        browser = _chromium()
        if browser is not None:
            browser.get(base)
        frames_seen = []
        wait_for(lambda: (s := _state(base)) is not None and s["frame"] is not None, 180, "a first frame")
        first = _state(base)
        assert first["state"] == "flying" and first["followers_expected"] == 1 and first["followers_alive"] == [1]
        assert {s["stage"] for s in first["stages"]} >= {"leader_inference", "fusion", "e2e"}
        assert any(link["link"] == "follower-1->leader" for link in first["links"])
        _radio_checked(first["radio"], None)
        status, png = _get(base + "fused.png")
        assert status == 200 and cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).shape == (800, 1200, 3)
        if browser is not None:
            wait_for(lambda: browser.execute_script(
                "const i = document.getElementById('fused'); return i.complete && i.naturalWidth > 0"), 30,
                "the page to show the latest fused map")
        states_seen = []
        while swarm.poll() is None and (state := _state(base)) is not None:
            states_seen.append(state)
            if not frames_seen or frames_seen[-1] != state["frame"]:
                frames_seen.append(state["frame"])
                if browser is not None and state["frame"] > first["frame"]:
                    wait_for(lambda: f"frame {state['frame']} of" in browser.find_element("id", "status").text
                             or swarm.poll() is not None, 30, "the page to update")
                    browser.save_screenshot(str(tmp_path / "live.png"))
            time.sleep(0.2)
        assert len(frames_seen) >= 2 and frames_seen == sorted(frames_seen), frames_seen
        done = states_seen[-1]
        assert done["state"] == "done" and done["frame"] == FRAMES - 1, [s["state"] for s in states_seen]
        assert swarm.wait(timeout=120) == 0, (tmp_path / "swarm.log").read_text()[-2000:]
        if browser is not None:
            status = browser.find_element("id", "status").text
            assert status.startswith(f"done, frame {FRAMES - 1} of {FRAMES}"), status
            assert "radio leader" in browser.find_element("id", "radio").text
            # The page stopped polling once the mission was done: no poll failed after the leader left.
            errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
            assert not errors, errors
    finally:
        if browser is not None:
            browser.quit()
        stop_all([swarm])
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert done["radio"] == records[-1]["radio"]
    shared = []
    for record in records:
        received = record["leader_bytes"]["received"]["by_link"].get("follower-1->leader", {})
        in_time = not record["degraded"] and not record["late_results"]  # no result across two windows
        shared.append(_radio_checked(record["radio"], received.get("payload_bytes") if in_time else None)
                      .get("radio leader", 0.0))
    assert max(shared) > 0.01, shared  # the results took air time: the figure is not a constant zero
    with Recording(out / "mission.mcap") as recording:
        recorded = [json.loads(data) for data in recording.viewer_messages(RADIO_TOPIC)]
    assert recorded == [{"frame": r["frame"], **r["radio"]} for r in records]


def test_a_live_view_beyond_loopback_without_tls_is_refused_before_anything_starts(tmp_path):
    completed = subprocess.run(skyseg("leader", "--web", "0.0.0.0:8080", "--out", str(tmp_path)),
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2 and completed.stderr.count("\n") == 1
    assert "only over TLS" in completed.stderr and not (tmp_path / "status.json").exists()


def test_with_the_swarms_identities_the_page_is_served_over_tls_with_the_leaders_certificate(tmp_path):
    import ssl

    from skyseg_edge.certs import identity_files, issue_swarm
    from skyseg_edge.live.server import LiveView, tls_context

    issue_swarm(tmp_path, swarm="skyseg", followers=1)
    identity = identity_files(tmp_path, "leader")
    view = LiveView("127.0.0.1", 0, swarm="skyseg", frames=1, followers=1,
                    ssl_context=tls_context(identity.certificate, identity.private_key))
    view.start()
    try:
        trusting = ssl.create_default_context(cafile=str(identity.ca_certificate))
        with urllib.request.urlopen(f"https://127.0.0.1:{view.port}/state.json", context=trusting, timeout=10) as reply:
            assert json.loads(reply.read())["state"] == "waiting"
        with pytest.raises(urllib.error.URLError, match="CERTIFICATE_VERIFY_FAILED"):
            urllib.request.urlopen(f"https://127.0.0.1:{view.port}/", context=ssl.create_default_context(), timeout=10)
        with pytest.raises((urllib.error.URLError, ConnectionError)):
            urllib.request.urlopen(f"http://127.0.0.1:{view.port}/", timeout=10)
    finally:
        view.close()
