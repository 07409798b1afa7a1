#!/usr/bin/env python3
"""Real-browser test of the `nsdp serve` page (SPEC 10) in headless Chromium, driven over the DevTools
protocol with the standard library only: start the server on a free port with the example fox, load the page,
pin three feet with the region presets, click the front-left foot (a moving handle), drag it up with mouse
input events (the page sees real pointer events), check that the handle and the mesh moved, that the drag
showed previews and the page settled on a full update, save a screenshot, replay the page's handle file with `nsdp deform` (the page's OBJ and native-format exports must be
the same bytes), switch the method, undo, pin the head by a click and remove it by Alt-click, open the mesh again with Open mesh…, orbit, pan and zoom,
then, with the feet pinned, turn the head 60° about the up axis in rotate mode (a drag around the pivot
marker), move the pivot, replay the exported handle file (with its `rotate`) byte for byte and undo both.

    python3 tools/web_smoke.py [--nsdp target/release/nsdp] [--mesh examples/fox_pose.obj] [--out F.png]
                               [--rotate-out G.png]

Exit 0 on success, 1 on a failed check, 77 when no Chromium is installed (CI prints that it skipped).
"""

import argparse
import base64
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--nsdp", default=str(ROOT / "target/release/nsdp"), help="the nsdp binary")
    p.add_argument("--mesh", default=str(ROOT / "examples/fox_pose.obj"), help="mesh the page opens (one that parses by itself: a .gltf with external buffers cannot be uploaded)")
    p.add_argument("--out", default=str(ROOT / "target/web_smoke.png"), help="screenshot (PNG)")
    p.add_argument("--rotate-out", default=str(ROOT / "target/web_smoke_rotate.png"), help="screenshot of the turned head (PNG)")
    p.add_argument("--size", default="1200,760", help="window size W,H")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds for the whole test")
    return p.parse_args()


class WebSocket:
    """The client side of RFC 6455, enough for the DevTools protocol: text frames, masked, one at a time."""

    def __init__(self, url):
        assert url.startswith("ws://")
        hostport, path = url[5:].split("/", 1)
        host, port = hostport.rsplit(":", 1)
        self.sock = socket.create_connection((host, int(port)), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise RuntimeError("DevTools closed the WebSocket handshake")
            head += chunk
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise RuntimeError(f"DevTools refused the WebSocket: {head[:200]!r}")

    def send(self, text):
        data = text.encode()
        n = len(data)
        header = bytes([0x81])
        if n < 126:
            header += bytes([0x80 | n])
        elif n < 1 << 16:
            header += bytes([0x80 | 126]) + n.to_bytes(2, "big")
        else:
            header += bytes([0x80 | 127]) + n.to_bytes(8, "big")
        mask = os.urandom(4)
        self.sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def _exact(self, n):
        out = b""
        while len(out) < n:
            chunk = self.sock.recv(n - len(out))
            if not chunk:
                raise RuntimeError("DevTools closed the WebSocket")
            out += chunk
        return out

    def recv(self):
        message = b""
        while True:
            b0, b1 = self._exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = int.from_bytes(self._exact(2), "big")
            elif n == 127:
                n = int.from_bytes(self._exact(8), "big")
            payload = self._exact(n)
            opcode = b0 & 0x0F
            if opcode == 8:
                raise RuntimeError("DevTools closed the WebSocket")
            if opcode in (0, 1, 2):
                message += payload
                if b0 & 0x80:
                    return message.decode()


class Page:
    """One page target: `call` sends a command and waits for its answer (events are dropped)."""

    def __init__(self, ws_url):
        self.ws = WebSocket(ws_url)
        self.next_id = 0

    def call(self, method, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.ws.recv())
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def js(self, expression):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"page error in `{expression[:80]}`: {result['exceptionDetails']}")
        return result["result"].get("value")

    def mouse(self, kind, x, y, buttons=0):
        self.call(
            "Input.dispatchMouseEvent",
            type=kind,
            x=x,
            y=y,
            button="left" if kind != "mouseMoved" or buttons else "none",
            buttons=buttons,
            clickCount=1 if kind != "mouseMoved" else 0,
        )


def wait_for(page, expression, what, deadline):
    while time.time() < deadline:
        if page.js(expression):
            return
        time.sleep(0.1)
    raise RuntimeError(f"timed out waiting for {what}")


def settled(page, deadline):
    expr = "(() => { const s = nsdpEditor.state; return !s.inflight && !s.pending && s.shownSeq === s.seq; })()"
    wait_for(page, expr, "the page to settle", deadline)


def start_server(args):
    server = subprocess.Popen(
        [args.nsdp, "serve", "--mesh", args.mesh, "--port", "0"], stdout=subprocess.PIPE, text=True
    )
    line = server.stdout.readline()
    if "http://" not in line:
        server.kill()
        raise RuntimeError(f"nsdp serve printed `{line.strip()}`, not its URL")
    return server, line[line.index("http://") :].split()[0]


def start_browser(chromium, url, size, profile):
    browser = subprocess.Popen(
        [
            chromium,
            "--headless=new",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--remote-debugging-port=0",
            f"--user-data-dir={profile}",
            f"--window-size={size}",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            url,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    port_file = Path(profile) / "DevToolsActivePort"
    for _ in range(300):
        if port_file.exists() and port_file.read_text().strip():
            break
        time.sleep(0.1)
    port = port_file.read_text().split()[0]
    for _ in range(100):
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
        pages = [t for t in targets if t.get("type") == "page" and t.get("url", "").startswith(url)]
        if pages:
            return browser, pages[0]["webSocketDebuggerUrl"]
        time.sleep(0.1)
    raise RuntimeError("the browser did not open the page")


# In the page: the visible front-left-foot vertex nearest the middle of the foot on screen, and its pixel.
FIND_REGION = """(() => {
  const s = nsdpEditor.state, ids = s.mesh.regions['REGION'];
  const at = (i) => nsdpEditor.project([0, 1, 2].map((k) => s.current[3 * i + k]));
  const px = ids.map(at), mid = [0, 1].map((k) => px.reduce((a, p) => a + p[k], 0) / px.length);
  let best = null;
  ids.forEach((i, j) => {
    const [x, y] = px[j], hit = nsdpEditor.pick(x, y), d = Math.hypot(x - mid[0], y - mid[1]);
    if (hit && ids.includes(hit.vertex) && (!best || d < best.d)) best = { x, y, d, vertex: i };
  });
  return best;
})()"""
PIXEL_OF = "nsdpEditor.project(Array.from(nsdpEditor.state.current.slice({0}, {0} + 3)))"


# In the page: what Export OBJ downloads for the current handles and method.
EXPORT = """(async () => {
  const s = nsdpEditor.state;
  const body = JSON.stringify({ session: s.mesh.session, method: s.method, handles: nsdpEditor.handleFile() });
  return await (await fetch('/api/export.obj', { method: 'POST', body })).text();
})()"""


# In the page: what Export mesh downloads (the opened file's format), base64.
EXPORT_NATIVE = """(async () => {
  const s = nsdpEditor.state;
  const body = JSON.stringify({ session: s.mesh.session, method: s.method, handles: nsdpEditor.handleFile() });
  const bytes = new Uint8Array(await (await fetch('/api/export', { method: 'POST', body })).arrayBuffer());
  let text = '';
  for (let i = 0; i < bytes.length; i += 32768) text += String.fromCharCode(...bytes.subarray(i, i + 32768));
  return btoa(text);
})()"""


def check_replay(page, args, scratch):
    """The page's handle file (what Export handles saves) replayed by `nsdp deform` gives the page's OBJ, and
    the page's Export mesh is the file `nsdp deform` writes in the opened file's own format."""
    handles = Path(scratch) / "handles.json"
    handles.write_text(json.dumps(page.js("nsdpEditor.handleFile()")))
    out = Path(scratch) / "replayed.obj"
    run = subprocess.run(
        [args.nsdp, "deform", "--mesh", args.mesh, "--handles", str(handles), "-o", str(out), "-q"],
        capture_output=True,
        text=True,
    )
    if run.returncode != 0:
        raise RuntimeError(f"nsdp deform refused the exported handles: {run.stderr.strip()}")
    if out.read_text() != page.js(EXPORT):
        raise RuntimeError("nsdp deform with the exported handles differs from the page's Export OBJ")
    native = Path(scratch) / ("replayed" + Path(args.mesh).suffix.lower())
    run = subprocess.run(
        [args.nsdp, "deform", "--mesh", args.mesh, "--handles", str(handles), "-o", str(native), "-q"],
        capture_output=True,
        text=True,
    )
    if run.returncode != 0 or native.read_bytes() != base64.b64decode(page.js(EXPORT_NATIVE)):
        raise RuntimeError(f"the page's Export mesh differs from nsdp deform's {native.suffix} {run.stderr.strip()}")


def check_method_and_undo(page, deadline):
    """The method switch reaches the server; undo puts the dragged handle back."""
    page.js("{ const m = document.getElementById('method'); m.value = 'arap'; m.dispatchEvent(new Event('change')); }")
    settled(page, deadline)
    if page.js("nsdpEditor.state.lastReply.method") != "arap":
        raise RuntimeError("the method switch did not reach the server")
    page.js("{ const m = document.getElementById('method'); m.value = 'nsdp'; m.dispatchEvent(new Event('change')); }")
    settled(page, deadline)
    page.js("document.getElementById('undo').click()")
    settled(page, deadline)
    offset = page.js("nsdpEditor.state.groups[nsdpEditor.state.groups.length - 1].offset")
    if offset != [0, 0, 0]:
        raise RuntimeError(f"undo left the dragged handle at offset {offset}")
    page.js("document.getElementById('undo').click()")


def check_open(page, args, deadline):
    """Open mesh… with a file opens a new session (the backward network runs again)."""
    before = page.js("nsdpEditor.state.mesh.session")
    root = page.call("DOM.getDocument")["root"]["nodeId"]
    node = page.call("DOM.querySelector", nodeId=root, selector="#file")["nodeId"]
    page.call("DOM.setFileInputFiles", files=[str(Path(args.mesh).resolve())], nodeId=node)
    wait_for(page, f"nsdpEditor.state.mesh.session !== '{before}' && document.getElementById('busy').hidden", "the opened file", deadline)
    if page.js("nsdpEditor.state.groups.length") != 0:
        raise RuntimeError("a newly opened mesh kept the old handles")


def check_camera(page):
    """A drag on the background orbits, a right-drag pans, the wheel zooms (the page's camera changes)."""
    camera = "JSON.stringify(nsdpEditor.camera)"
    start = page.js(camera)
    page.mouse("mousePressed", 1100, 80, 1)
    for k in range(1, 6):
        page.mouse("mouseMoved", 1100 - 10 * k, 80 + 4 * k, 1)
    page.mouse("mouseReleased", 1050, 100)
    orbited = json.loads(page.js(camera))
    if orbited["yaw"] == json.loads(start)["yaw"]:
        raise RuntimeError("a drag on the background did not orbit")
    page.call("Input.dispatchMouseEvent", type="mousePressed", x=1100, y=80, button="right", buttons=2, clickCount=1)
    page.call("Input.dispatchMouseEvent", type="mouseMoved", x=1080, y=90, button="right", buttons=2)
    page.call("Input.dispatchMouseEvent", type="mouseReleased", x=1080, y=90, button="right", buttons=0, clickCount=1)
    panned = json.loads(page.js(camera))
    if panned["target"] == orbited["target"]:
        raise RuntimeError("a right-drag did not pan")
    page.call("Input.dispatchMouseEvent", type="mouseWheel", x=600, y=300, deltaX=0, deltaY=200)
    if json.loads(page.js(camera))["dist"] <= panned["dist"]:
        raise RuntimeError("the wheel did not zoom out")
    page.js("document.getElementById('reset').click()")


def check_pin_click(page, deadline):
    """With "a pin" chosen, a click on the head places a pin; Alt-click removes it."""
    count = "nsdpEditor.state.groups.length"
    before = page.js(count)
    page.js("document.querySelector('input[name=tool][value=pin]').click()")
    head = page.js(FIND_REGION.replace("REGION", "head"))
    if not head:
        raise RuntimeError("no visible vertex of the head")
    page.mouse("mousePressed", head["x"], head["y"], 1)
    page.mouse("mouseReleased", head["x"], head["y"])
    settled(page, deadline)
    if page.js(count) != before + 1 or page.js(f"nsdpEditor.state.groups[{before}].offset") is not None:
        raise RuntimeError("a click with the pin tool did not place a pin")
    x, y = page.js(PIXEL_OF.format(3 * head["vertex"]))
    for kind in ["mousePressed", "mouseReleased"]:
        page.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", modifiers=1, clickCount=1)
    settled(page, deadline)
    if page.js(count) != before:
        raise RuntimeError("Alt-click did not remove the pin")
    page.js("document.querySelector('input[name=tool][value=move]').click()")


# In the page: the visible vertex of REGION farthest on screen from the pivot marker, and its pixel.
FIND_FAR = """(() => {
  const s = nsdpEditor.state, ids = s.mesh.regions['REGION'], m = document.getElementById('pivot');
  const px = parseFloat(m.style.left), py = parseFloat(m.style.top);
  let best = null;
  for (const i of ids) {
    const [x, y] = nsdpEditor.project([0, 1, 2].map((k) => s.current[3 * i + k])), hit = nsdpEditor.pick(x, y);
    const d = Math.hypot(x - px, y - py);
    if (hit && ids.includes(hit.vertex) && (!best || d > best.d)) best = { x, y, d, vertex: i };
  }
  return best && { ...best, px, py };
})()"""

# In the page: the largest distance of the last group's vertices from where its motion puts them, over the
# mesh's diagonal (the server's answer holds handles exactly).
HANDLE_ERROR = """(() => {
  const s = nsdpEditor.state, g = s.groups[s.groups.length - 1], src = s.mesh.source;
  let worst = 0;
  for (const v of g.vertices) {
    const p = nsdpEditor.moved(g, [src[3 * v], src[3 * v + 1], src[3 * v + 2]]);
    worst = Math.max(worst, Math.hypot(...[0, 1, 2].map((k) => s.current[3 * v + k] - p[k])));
  }
  return worst / s.mesh.diag;
})()"""


def check_rotate(page, args, scratch, deadline):
    """Rotate mode on a fresh session: the head region a moving handle, the feet pinned; a 60° drag around the
    pivot marker turns the head about the up axis (the group gains `rotate`, the server puts the head where the turn says), dragging the
    marker moves the pivot and keeps the head in place, the exported handle file replays with `nsdp deform` byte
    for byte, and undo takes back the pivot move, then the turn."""
    for region, button in [("feet", "regionpin"), ("head", "regionmove")]:
        page.js(f"document.getElementById('region').value = '{region}'; document.getElementById('{button}').click()")
    settled(page, deadline)
    page.js("document.getElementById('rotatemode').click(); document.getElementById('turnaxis').value = 'up'")
    if page.js("document.getElementById('pivot').hidden"):
        raise RuntimeError("rotate mode shows no pivot for the selected handle")
    far = page.js(FIND_FAR.replace("REGION", "head"))
    if not far or far["d"] < 15:
        raise RuntimeError(f"no visible head vertex away from the pivot: {far}")
    radius, start = far["d"], math.atan2(far["y"] - far["py"], far["x"] - far["px"])
    page.mouse("mousePressed", far["x"], far["y"], 1)
    steps, sweep = 12, math.radians(60)
    for k in range(1, steps + 1):
        a = start - sweep * k / steps  # counter-clockwise on screen (y down)
        page.mouse("mouseMoved", far["px"] + radius * math.cos(a), far["py"] + radius * math.sin(a), 1)
        time.sleep(0.05)
    page.mouse("mouseReleased", far["px"] + radius * math.cos(start - sweep), far["py"] + radius * math.sin(start - sweep))
    settled(page, deadline)
    turn = page.js("nsdpEditor.state.groups[nsdpEditor.state.groups.length - 1].rotate")
    if not turn or abs(turn["degrees"] - 60) > 1 or turn["axis"][:2] != [0, 0] or abs(turn["axis"][2]) != 1:
        raise RuntimeError(f"a 60° drag around the pivot about the up axis gave the rotation {turn}")
    error = page.js(HANDLE_ERROR)
    if not error < 1e-5:
        raise RuntimeError(f"the turned head is {error:.2e} diagonals from where the turn puts it")
    shot = page.call("Page.captureScreenshot", format="png")
    Path(args.rotate_out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.rotate_out).write_bytes(base64.b64decode(shot["data"]))
    head = f"Array.from(nsdpEditor.state.current.slice({3 * far['vertex']}, {3 * far['vertex'] + 3}))"
    turned = page.js(head)
    x, y = far["px"], far["py"]
    page.mouse("mousePressed", x, y, 1)
    for k in range(1, 6):
        page.mouse("mouseMoved", x + 6 * k, y - 4 * k, 1)
    page.mouse("mouseReleased", x + 30, y - 20)
    settled(page, deadline)
    moved = page.js("nsdpEditor.state.groups[nsdpEditor.state.groups.length - 1].rotate")
    if moved["pivot"] == turn["pivot"]:
        raise RuntimeError("dragging the pivot marker did not move the pivot")
    diag = page.js("nsdpEditor.state.mesh.diag")
    shift = math.dist(page.js(head), turned) / diag
    if page.js(HANDLE_ERROR) > 1e-5 or shift > 1e-4:
        raise RuntimeError(f"moving the pivot moved the turned head by {shift:.2e} diagonals")
    exported = page.js("JSON.stringify(nsdpEditor.handleFile())")
    if '"rotate"' not in exported:
        raise RuntimeError("the exported handle file has no rotate")
    check_replay(page, args, scratch)
    page.js("document.getElementById('undo').click()")
    settled(page, deadline)
    if page.js("nsdpEditor.state.groups[nsdpEditor.state.groups.length - 1].rotate.pivot") != turn["pivot"]:
        raise RuntimeError("undo did not put the pivot back")
    page.js("document.getElementById('undo').click()")
    settled(page, deadline)
    if page.js("nsdpEditor.state.groups[nsdpEditor.state.groups.length - 1].rotate") is not None:
        raise RuntimeError("undo did not take the turn back")
    page.js("document.querySelector('input[name=dragmode][value=move]').click()")
    return turn["degrees"]


def run(args, chromium):
    deadline = time.time() + args.timeout
    profile = tempfile.mkdtemp(prefix="nsdp-web-smoke-")
    server, url = start_server(args)
    browser = None
    try:
        browser, ws_url = start_browser(chromium, url, args.size, profile)
        page = Page(ws_url)
        wait_for(page, "!!document.body && document.body.dataset.ready === 'true' && !!window.nsdpEditor && !!nsdpEditor.state.mesh", "the mesh", deadline)
        # Pin the three other feet with the region presets.
        for region in ["front-right-foot", "back-left-foot", "back-right-foot"]:
            page.js(f"document.getElementById('region').value = '{region}'; document.getElementById('regionpin').click()")
        settled(page, deadline)
        foot = page.js(FIND_REGION.replace("REGION", "front-left-foot"))
        if not foot:
            raise RuntimeError("no visible vertex of the front-left foot")
        x, y = foot["x"], foot["y"]
        page.mouse("mousePressed", x, y, 1)
        page.mouse("mouseReleased", x, y)
        settled(page, deadline)
        groups = page.js("nsdpEditor.state.groups.map((g) => [g.vertices.length, !!g.offset])")
        if len(groups) != 4 or groups[-1][1] is not True:
            raise RuntimeError(f"the click did not place a moving handle: groups {groups}")
        x, y = page.js(PIXEL_OF.format(3 * foot["vertex"]))
        before = page.js(f"Array.from(nsdpEditor.state.current.slice({3 * foot['vertex']}, {3 * foot['vertex'] + 3}))")
        source_sum = page.js("nsdpEditor.state.current.reduce((a, b) => a + Math.abs(b), 0)")
        page.mouse("mousePressed", x, y, 1)
        steps = 12
        for k in range(1, steps + 1):
            page.mouse("mouseMoved", x - 2 * k, y - 6 * k, 1)
            time.sleep(0.05)
        page.mouse("mouseReleased", x - 2 * steps, y - 6 * steps)
        settled(page, deadline)
        previews = page.js("nsdpEditor.state.previews")
        if not previews or page.js("nsdpEditor.state.lastReply.preview"):
            raise RuntimeError(f"the drag showed {previews} previews and did not settle on a full update")
        after = page.js(f"Array.from(nsdpEditor.state.current.slice({3 * foot['vertex']}, {3 * foot['vertex'] + 3}))")
        moved_sum = page.js("nsdpEditor.state.current.reduce((a, b) => a + Math.abs(b), 0)")
        diag = page.js("nsdpEditor.state.mesh.diag")
        lift = after[2] - before[2]
        status = page.js("document.getElementById('status').textContent")
        shot = page.call("Page.captureScreenshot", format="png")
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_bytes(base64.b64decode(shot["data"]))
        check_replay(page, args, profile)
        check_method_and_undo(page, deadline)
        check_pin_click(page, deadline)
        check_open(page, args, deadline)
        check_camera(page)
        degrees = check_rotate(page, args, profile, deadline)
        offsets = page.js("JSON.stringify(nsdpEditor.state.groups.map((g) => g.offset))")
        if not lift > 0.02 * diag:
            raise RuntimeError(f"the dragged foot vertex rose by {lift:.4f} (diagonal {diag:.3f}; offsets {offsets}): {status}")
        if moved_sum == source_sum:
            raise RuntimeError("the mesh did not change")
        print(f"web smoke: the foot rose by {lift:.4f} of a {diag:.3f} diagonal; status: {status!r}")
        print(f"web smoke: the head turned {degrees:.2f}° about the up axis in rotate mode; its handle file replayed byte for byte")
        print(f"web smoke: screenshot {args.out}")
        print("1 passed, 0 failed")
    finally:
        if browser:
            browser.kill()
            browser.wait()
        server.kill()
        server.wait()
        shutil.rmtree(profile, ignore_errors=True)


def main():
    args = parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if not chromium:
        print("web smoke: skipped (no chromium on PATH; `apt-get install chromium` to run it)")
        return 77
    try:
        run(args, chromium)
    except RuntimeError as e:
        print(f"web smoke: FAILED: {e}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
