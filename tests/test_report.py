"""`skyseg-edge report RUN_DIR`: one self-contained HTML page of a real mission's folder."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser

import pytest

from swarm_support import random_weights, skyseg

pytestmark = pytest.mark.slow

FRAMES = 2


class Page(HTMLParser):
    """What the tests look at in the page: every tag with its attributes, and the text."""

    def __init__(self, text: str):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)

    def all(self, tag: str) -> list[dict]:
        return [attrs for name, attrs in self.tags if name == tag]


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    """An L-F mission over wifi-a2a, its second frame's record then marked as the leader marks a
    frame whose result missed its deadline (a missed deadline is not reproducible in a test),
    and an evaluation and a bench result beside it."""
    out = tmp_path_factory.mktemp("mission")
    leader, follower = random_weights(tmp_path_factory.mktemp("weights"))
    completed = subprocess.run(
        skyseg("swarm", "--followers", "1", "--frames", str(FRAMES), "--out", str(out), "--quiet", "--insecure",
               "--leader-weights", str(leader), "--follower-weights", str(follower), "--link", "wifi-a2a"),
        capture_output=True, text=True, timeout=240)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    # The second frame marked degraded, as the leader marks a frame whose result missed its deadline.
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    records[1]["degraded"] = True
    records[1]["cells"][0]["arrived"] = False
    (out / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (out / "eval.json").write_text(json.dumps({"tables": {"overall": [{"method": "SkySeg L-3F", "clean": 78.09}]},
                                               "titles": {"overall": "Overall mIoU"}}))
    (out / "bench").mkdir()
    (out / "bench" / "latency-1.json").write_text(json.dumps({"suite": "latency", "title": "End-to-end latency",
                                                              "result": {"ideal": {"p50_ms": 554.5}}, "plots": []}))
    return out


@pytest.fixture(scope="module")
def page(mission):
    completed = subprocess.run(skyseg("report", str(mission)), capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr
    return (mission / "report.html").read_text()


def test_the_page_needs_no_network_to_be_viewed(page):
    parsed = Page(page)
    for tag, attrs in parsed.tags:
        for name, value in attrs.items():
            if name in ("src", "srcset", "data", "action") or name.endswith("href"):
                assert value.startswith(("data:", "#")), (tag, name, value[:80])
        assert tag not in ("script", "link", "iframe"), tag
    assert all(target.startswith("#") for target in re.findall(r"url\(([^)]*)\)", page)), "only the charts' own clip paths"
    assert "@import" not in page


def test_the_page_has_the_summary_latency_on_both_clocks_bytes_per_link_and_the_results(mission, page):
    summary = json.loads((mission / "summary.json").read_text())
    text = " ".join(Page(page).text)
    for heading in ("Summary", "Classes", "Latency per stage", "Bytes per link", "Radio air time", "Frames",
                    "Evaluation and bench results"):
        assert heading in text
    assert page.count("<svg") == 3, "the stage, frame and link charts, inline"
    for stage in summary["latency_ms"]:
        assert stage in text
    assert f"{summary['latency_ms']['e2e']['device_p50']:,.2f}" in text
    result = summary["leader_bytes"]["received"]["by_link"]["follower-1->leader"]["payload_bytes"]
    assert f"{result:,}" in text and "leader->follower-1" in text
    assert "Overall mIoU" in text and "78.09" in text and "End-to-end latency" in text and "554.50" in text
    for name in ("background", "water", "vehicle"):
        assert name in text


def test_the_gallery_shows_every_frame_with_its_cells_and_marks_the_degraded_ones(mission, page):
    parsed = Page(page)
    images = [attrs for attrs in parsed.all("img") if attrs.get("alt", "").startswith("frame ")]
    assert [i["alt"] for i in images] == [f"frame {f}" for f in range(FRAMES)]
    assert all(i["src"].startswith("data:image/png;base64,") for i in images)
    frames = [attrs for attrs in parsed.all("div") if attrs.get("id", "").startswith("frame-")]
    assert [f["class"] for f in frames] == ["frame", "frame degraded"]
    text = " ".join(parsed.text)
    assert text.count("DEGRADED") == 1 and "follower 1: cell" in text and "missing" in text
    assert '<a href="#frame-1">1</a>' in page


def test_the_radio_table_is_the_missions_busy_time_over_all_its_windows():
    from skyseg_edge.report.page import radio_rows

    def record(window_ms, busy_ms):
        return {"radio": {"link_profile": "wifi-a2a", "window_device_ms": window_ms, "channels": [
            {"channel": "radio leader", "busy_ms": busy_ms, "busy_fraction": busy_ms / window_ms}]}}

    # 900 busy ms over 1000 and 100 over 3000: 1000 / 4000 = 0.25, where the mean of the fractions is 0.4667.
    assert radio_rows([record(1000.0, 900.0), record(3000.0, 100.0)]) == [["radio leader", 1000.0, 0.25, 0.9]]
    assert radio_rows([{"radio": {}}, {}]) == []


def test_a_folder_without_a_mission_is_one_error_line(tmp_path):
    completed = subprocess.run(skyseg("report", str(tmp_path)), capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2 and completed.stderr.count("\n") == 1 and "holds no mission" in completed.stderr


def test_the_page_renders_in_headless_chromium_without_console_errors(mission, page, tmp_path):
    webdriver = pytest.importorskip("selenium.webdriver")
    driver_path = shutil.which("chromedriver")
    if driver_path is None or shutil.which("chromium") is None:
        pytest.skip("needs Debian's chromium and chromium-driver")
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1300,2000"):
        options.add_argument(argument)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=webdriver.ChromeService(executable_path=driver_path), options=options)
    try:
        driver.get((mission / "report.html").as_uri())
        loaded = driver.execute_script(
            "return Array.from(document.images).map(i => i.complete && i.naturalWidth > 0)")
        assert loaded and all(loaded)
        assert driver.execute_script("return document.querySelectorAll('svg').length") == 3
        errors = [entry for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]
        assert not errors, errors
        driver.save_screenshot(str(tmp_path / "report.png"))
    finally:
        driver.quit()
