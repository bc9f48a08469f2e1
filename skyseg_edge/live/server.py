"""`LiveView`: the leader's live page, served read-only by aiohttp from a background thread.

Routes (GET only; anything else is 405):

- `/` — the page: the latest fused map with the selected cells, the followers alive, the
  frame's stages on both clocks, the bytes per link and the busy fraction of the leader's radio
  channels; a small inline script polls `/state.json` every `POLL_MS`, reloads the picture when
  a new frame is in, and stops polling once the mission is over (`done`, `failed`). Nothing is
  loaded from elsewhere;
- `/state.json` — the latest state: `state` (`waiting`, `flying`, then `done` once the leader
  has written its summary, or `failed`), `frame`, `frames`, `followers_alive`,
  `followers_expected`, `degraded`, `miou`, `cells`, `stages`, `links` and `radio` (the frame
  record's: `link_profile`, `window_device_ms`, `channels`);
- `/fused.png` — the latest fused map in the class palette, the cells boxed in their follower's
  colour; encoded when first asked for, once per frame, on the server's thread.

The leader only hands over references (`update`), so the frame's path never waits for an
encoder or a client. Closed in a final state, the server first serves it for `FINAL_STATE_S`,
so that a page polling every `POLL_MS` shows that the mission is over. Where it listens (`check_web_address`): a loopback address as it is; any
other only over TLS with the leader's certificate of the swarm (`--secure DIR`), else refused.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import ssl
import threading
import time
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from skyseg_edge.data import colorize

log = logging.getLogger(__name__)

#: How often the page asks for the state.
POLL_MS = 500
#: The states after which nothing changes: the page stops polling.
FINAL_STATES = ("done", "failed")
#: How long a closing server still serves a final state: two polls of the page.
FINAL_STATE_S = 2 * POLL_MS / 1000
DEFAULT_HOST = "127.0.0.1"
INSTALL_HINT = "pip install 'skyseg-edge[web]'"


class WebAddressError(ValueError):
    """A `--web` value that is not HOST:PORT, or a non-loopback host without TLS."""


def parse_web_address(text: str) -> tuple[str, int]:
    """`HOST:PORT`, `:PORT` or `PORT` (host: loopback) -> (host, port)."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else ""
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise WebAddressError(f"expected HOST:PORT (port 0-65535), got {text!r}")
    return host or DEFAULT_HOST, int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_web_address(text: str, secure_dir: str | None) -> tuple[str, int, bool]:
    """(host, port, tls) for `--web text`: TLS when `secure_dir` names the swarm's identities;
    WebAddressError for a host beyond loopback without them."""
    host, port = parse_web_address(text)
    if not is_loopback(host) and not secure_dir:
        raise WebAddressError(f"{host} is not a loopback address: a live view beyond this machine is served only "
                              "over TLS with the leader's certificate (--secure DIR)")
    return host, port, bool(secure_dir)


def tls_context(certificate: Path, key: Path) -> ssl.SSLContext:
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.load_cert_chain(certificate, key)
    return context


PAGE = """<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>skyseg-edge live</title><link rel="icon" href="data:,"><style>
body { font: 14px/1.4 system-ui, sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; } td, th { border: 1px solid #ddd; padding: .15em .5em; } td.n { text-align: right; }
#fused { max-width: 100%; width: 900px; border: 1px solid #888; } .bad { color: #d62728; font-weight: bold; }
.cols { display: flex; gap: 2em; flex-wrap: wrap; }
</style></head><body>
<h1>skyseg-edge live: swarm <span id="swarm"></span></h1>
<p id="status">waiting for the first state</p>
<img id="fused" alt="latest fused map">
<div class="cols"><div><h2>Stages (ms)</h2><table id="stages"></table></div>
<div><h2>Bytes per link</h2><table id="links"></table></div>
<div><h2>Radio air time</h2><p id="radio-window"></p><table id="radio"></table></div></div>
<script>
let shown = null;
function rows(table, head, items) {
  table.replaceChildren();
  const header = table.insertRow();
  head.forEach(h => { const th = document.createElement("th"); th.textContent = h; header.appendChild(th); });
  items.forEach(item => { const row = table.insertRow();
    item.forEach((v, i) => { const cell = row.insertCell(); cell.textContent = v; if (i) cell.className = "n"; }); });
}
async function poll() {
  try {
    const state = await (await fetch("state.json", {cache: "no-store"})).json();
    document.getElementById("swarm").textContent = state.swarm;
    const status = document.getElementById("status");
    status.textContent = state.state + (state.frame === null ? "" : ", frame " + state.frame + " of " + state.frames)
      + ", followers alive " + JSON.stringify(state.followers_alive) + " of " + state.followers_expected
      + (state.miou === null ? "" : ", mIoU " + state.miou.toFixed(2) + "%") + (state.degraded ? ", DEGRADED" : "");
    status.className = state.degraded ? "bad" : "";
    if (state.frame !== null && state.frame !== shown) {
      shown = state.frame;
      document.getElementById("fused").src = "fused.png?frame=" + state.frame;
    }
    rows(document.getElementById("stages"), ["stage", "wall", "device"],
         state.stages.map(s => [s.stage, s.wall_ms.toFixed(1), s.device_ms.toFixed(1)]));
    rows(document.getElementById("links"), ["link", "direction", "messages", "payload bytes"],
         state.links.map(l => [l.link, l.direction, l.messages, l.payload_bytes.toLocaleString()]));
    const radio = state.radio.channels || [];
    document.getElementById("radio-window").textContent = radio.length === 0 ? "" : "link " + state.radio.link_profile
      + ", busy over the last " + state.radio.window_device_ms.toFixed(0) + " device ms";
    rows(document.getElementById("radio"), ["channel", "busy ms", "busy"],
         radio.map(c => [c.channel, c.busy_ms.toFixed(1), (100 * c.busy_fraction).toFixed(1) + "%"]));
    if (FINAL_STATES.includes(state.state)) return;
  } catch (error) {
    document.getElementById("status").textContent = "the leader is gone (" + error + ")";
  }
  setTimeout(poll, POLL_MS);
}
const POLL_MS = {poll_ms};
const FINAL_STATES = {final_states};
poll();
</script></body></html>
"""


class LiveView:
    """The live page on `host`:`port` (`ssl_context`: HTTPS). `start()` binds (OSError if it
    cannot), `update(...)` hands over a frame, `close()` stops the server."""

    def __init__(self, host: str, port: int, *, swarm: str, frames: int, followers: int,
                 ssl_context: ssl.SSLContext | None = None):
        try:
            from aiohttp import web
        except ImportError:
            raise RuntimeError(f"the live view needs aiohttp: {INSTALL_HINT}") from None
        self._web = web
        self.host, self.port, self._ssl = host, port, ssl_context
        self._lock = threading.Lock()
        self._state = {"swarm": swarm, "state": "waiting", "frame": None, "frames": frames, "followers_alive": [],
                       "followers_expected": followers, "degraded": False, "miou": None, "cells": [], "stages": [],
                       "links": [], "radio": {}}
        self._fused: tuple[np.ndarray, list] | None = None
        self._png: tuple[int, bytes] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner = None
        self._thread: threading.Thread | None = None

    # -- the leader's side -----------------------------------------------------------------

    def set_state(self, state: str, followers_alive: Sequence[int] | None = None) -> None:
        with self._lock:
            self._state["state"] = state
            if followers_alive is not None:
                self._state["followers_alive"] = sorted(followers_alive)

    def update(self, record: dict, fused: np.ndarray,
               cells: Sequence[tuple[int, tuple[int, int, int, int], bool, tuple[int, int, int]]],
               num_classes: int) -> None:
        """Frame `record` is fused: its fused labels (H, W) of `num_classes` classes and cells
        (follower id, box on the fused map, arrived, RGB colour)."""
        links = [{"link": link, "direction": direction, "messages": tally["messages"],
                  "payload_bytes": tally["payload_bytes"]}
                 for direction, views in record.get("leader_bytes", {}).items()
                 for link, tally in views.get("by_link", {}).items()]
        with self._lock:
            self._state.update(
                state="flying", frame=record["frame"], followers_alive=record["followers_alive"],
                degraded=record["degraded"], miou=record["miou"],
                cells=[{"follower": f, "box": list(box), "arrived": arrived} for f, box, arrived, _ in cells],
                stages=[{"stage": s, "wall_ms": t["wall_ms"], "device_ms": t["device_ms"]}
                        for s, t in record["stages"].items()],
                links=links, radio=record.get("radio", {}))
            self._fused = (fused, list(cells), num_classes)

    # -- the server ------------------------------------------------------------------------

    def state(self) -> dict:
        with self._lock:
            return json.loads(json.dumps(self._state))

    def fused_png(self) -> bytes | None:
        with self._lock:
            fused, frame = self._fused, self._state["frame"]
            if fused is None:
                return None
            if self._png is not None and self._png[0] == frame:
                return self._png[1]
        labels, cells, num_classes = fused
        picture = colorize(labels, num_classes)
        for follower_id, (x0, y0, x1, y1), arrived, colour in cells:
            cv2.rectangle(picture, (x0 + 2, y0 + 2), (x1 - 3, y1 - 3), colour, 6 if arrived else 2)
            cv2.putText(picture, f"F{follower_id}" + ("" if arrived else " missing"), (x0 + 10, y0 + 36),
                        cv2.FONT_HERSHEY_SIMPLEX, 1.0, colour, 2)
        encoded, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
        data = png.tobytes()
        with self._lock:
            self._png = (frame, data)
        return data

    def _app(self):
        web = self._web

        async def page(_request):
            page = PAGE.replace("{poll_ms}", str(POLL_MS)).replace("{final_states}", json.dumps(FINAL_STATES))
            return web.Response(text=page, content_type="text/html")

        async def state(_request):
            return web.json_response(self.state(), headers={"Cache-Control": "no-store"})

        async def fused(_request):
            data = await asyncio.get_running_loop().run_in_executor(None, self.fused_png)
            if data is None:
                raise web.HTTPNotFound(text="no frame fused yet")
            return web.Response(body=data, content_type="image/png", headers={"Cache-Control": "no-store"})

        app = web.Application()
        app.router.add_get("/", page, allow_head=True)
        app.router.add_get("/state.json", state, allow_head=True)
        app.router.add_get("/fused.png", fused, allow_head=True)
        return app

    def start(self) -> None:
        """Bind and serve from a background thread; OSError if the address cannot be bound."""
        started = threading.Event()
        failure: list[BaseException] = []

        def serve() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                self._runner = self._web.AppRunner(self._app(), access_log=None)
                loop.run_until_complete(self._runner.setup())
                site = self._web.TCPSite(self._runner, self.host, self.port, ssl_context=self._ssl)
                loop.run_until_complete(site.start())
                self.port = self._runner.addresses[0][1]  # the port chosen for port 0
            except BaseException as error:  # reported to start()'s caller
                failure.append(error)
                started.set()
                return
            started.set()
            loop.run_forever()
            loop.run_until_complete(self._runner.cleanup())
            loop.close()

        self._thread = threading.Thread(target=serve, name="live-view", daemon=True)
        self._thread.start()
        started.wait()
        if failure:
            raise failure[0]
        log.info("live view on %s://%s:%d/", "https" if self._ssl else "http", self.host, self.port)

    def close(self) -> None:
        """Stop the server, after `FINAL_STATE_S` of serving a final state."""
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            if self.state()["state"] in FINAL_STATES:
                time.sleep(FINAL_STATE_S)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)
