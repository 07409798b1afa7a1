#!/usr/bin/env python3
"""Latency of one drag update of the `nsdp serve` editor (issue 20): start `nsdp serve` on a free port,
open a mesh (the backward network runs once), then send the requests a drag sends — the same handle vertices,
the moving handle a little further each frame — one after another, as the page does, and report the median
and 95th percentile of the server's time and of the round trip.

    python3 tools/bench_serve.py [--nsdp target/release/nsdp] [--mesh examples/fox_pose.obj] [--threads 2]
        [--frames 60] [--method nsdp] [--preview] [--against NSDP2] [--json OUT]

The handles are those of examples/lift_front_left_foot.json as the page sends them (vertex lists in mesh
units): the front-left foot moves, the other feet, the head and the tail are pinned.
"""

import argparse
import http.client
import json
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PINNED = ["front-right-foot", "back-left-foot", "back-right-foot", "head", "tail"]
LIFT = [0.0, -0.0816, 0.1259]


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--nsdp", default=str(ROOT / "target/release/nsdp"), help="the nsdp binary")
    p.add_argument("--mesh", default=str(ROOT / "examples/fox_pose.obj"), help="mesh to drag")
    p.add_argument("--model", help="model file (default: the embedded model)")
    p.add_argument("--threads", type=int, default=2, help="worker threads of the networks")
    p.add_argument("--frames", type=int, default=60, help="timed drag updates")
    p.add_argument("--warmup", type=int, default=3, help="untimed updates first")
    p.add_argument("--method", default="nsdp", help="nsdp | raw | arap | harmonic")
    p.add_argument(
        "--preview",
        action="store_true",
        help="time the page's drag updates (`preview`: the last prediction refined, no network); the warm-up "
        "updates are full ones",
    )
    p.add_argument(
        "--against",
        metavar="NSDP",
        help="a second binary, served beside the first on the same mesh and handles; the two take turns, one "
        "request at a time, and the median of the per-frame ratios of their server times (against / first) is "
        "printed: a comparison that the machine's drift between runs does not decide",
    )
    p.add_argument("--json", help="write the numbers here too")
    return p.parse_args()


def start_server(nsdp, threads, model=None):
    """Starts `nsdp serve` on a free port: the process and its "host:port"."""
    cmd = [nsdp, "serve", "--port", "0", "--threads", str(threads)]
    if model:
        cmd += ["--model", model]
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    line = server.stdout.readline()
    if "http://" not in line:
        server.kill()
        sys.exit(f"nsdp serve did not start: {line!r}")
    return server, line[line.index("http://") + 7 :].split("/")[0]


def drag_handles(regions, s, lift=LIFT):
    """The handle file the page sends at fraction `s` of the drag: the front-left foot moved by s·lift (mesh
    units), the other feet, the head and the tail pinned."""
    handles = [{"vertices": regions["front-left-foot"], "offset": [c * s for c in lift]}]
    handles += [{"vertices": regions[r]} for r in PINNED]
    return {"handles": handles}


def decode_deform(data):
    """A `POST /api/deform` reply (SPEC 10, serve::DeformReply): its JSON part and its f32 positions' bytes."""
    n = struct.unpack_from("<I", data)[0]
    return json.loads(data[4 : 4 + n]), data[4 + (n + 3) // 4 * 4 :]


def percentile(values, q):
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


class Drag:
    """One `nsdp serve` with the mesh opened: the drag's requests to it, timed."""

    def __init__(self, nsdp, args):
        self.server, hostport = start_server(nsdp, args.threads, args.model)
        self.conn = http.client.HTTPConnection(hostport, timeout=600)
        self.args = args
        t = time.perf_counter()
        try:
            self.opened = json.loads(self.post("/api/mesh", Path(args.mesh).read_bytes(), "text/plain"))
        except BaseException:  # not yet in main's list of servers to stop
            self.close()
            raise
        self.open_ms = (time.perf_counter() - t) * 1e3
        self.server_ms, self.round_ms, self.info = [], [], None

    def post(self, path, body, content_type):
        self.conn.request("POST", path, body=body, headers={"Content-Type": content_type})
        reply = self.conn.getresponse()
        data = reply.read()
        if reply.status != 200:
            sys.exit(f"{path}: {reply.status} {data[:300]!r}")
        return data

    def frame(self, k):
        """Update k of the drag (the first `--warmup` untimed)."""
        a = self.args
        handles = drag_handles(self.opened["regions"], (k + 1) / (a.frames + a.warmup))
        body = {"session": self.opened["session"], "method": a.method, "handles": handles}
        body["preview"] = a.preview and k >= a.warmup
        t = time.perf_counter()
        data = self.post("/api/deform", json.dumps(body), "application/json")
        elapsed = (time.perf_counter() - t) * 1e3
        self.info, _ = decode_deform(data)
        if k >= a.warmup:
            self.server_ms.append(self.info["ms"])
            self.round_ms.append(elapsed)

    def summary(self):
        return {
            "server_ms": {"median": round(statistics.median(self.server_ms), 1),
                          "p95": round(percentile(self.server_ms, 0.95), 1)},
            "round_trip_ms": {"median": round(statistics.median(self.round_ms), 1),
                              "p95": round(percentile(self.round_ms, 0.95), 1)},
        }

    def close(self):
        self.server.kill()
        self.server.wait()


def main():
    args = parse_args()
    drags = []
    try:
        drags.append(Drag(args.nsdp, args))
        if args.against:
            drags.append(Drag(args.against, args))
        for k in range(args.warmup + args.frames):
            # With --against, the two servers take turns going first, one request at a time.
            for d in drags if k % 2 == 0 else drags[::-1]:
                d.frame(k)
        first = drags[0]
        result = {
            "mesh": args.mesh,
            "vertices": len(first.opened["vertices"]) // 3,
            "handle_vertices": first.info["after"]["count"],
            "method": args.method,
            "preview": first.info.get("preview", False),
            "threads": args.threads,
            "frames": args.frames,
            "open_ms": round(first.open_ms, 1),
            **first.summary(),
        }
        if args.against:
            other = drags[1]
            ratios = [b / a for a, b in zip(first.server_ms, other.server_ms)]
            result["against"] = {"nsdp": args.against, **other.summary()}
            result["server_ms_ratio_median"] = round(statistics.median(ratios), 3)
        print(json.dumps(result, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    finally:
        for d in drags:
            d.close()


if __name__ == "__main__":
    main()
