#!/usr/bin/env python3
"""Latency of one drag update of the `nsdp serve` editor (issue 20): start `nsdp serve` on a free port,
open a mesh (the backward network runs once), then send the requests a drag sends — the same handle vertices,
the moving handle a little further each frame — one after another, as the page does, and report the median
and 95th percentile of the server's time and of the round trip.

    python3 tools/bench_serve.py [--nsdp target/release/nsdp] [--mesh examples/fox_pose.obj] [--threads 2]
        [--frames 60] [--method nsdp] [--preview] [--json OUT]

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


def main():
    args = parse_args()
    server, hostport = start_server(args.nsdp, args.threads, args.model)
    try:
        conn = http.client.HTTPConnection(hostport, timeout=600)

        def post(path, body, content_type):
            conn.request("POST", path, body=body, headers={"Content-Type": content_type})
            reply = conn.getresponse()
            data = reply.read()
            if reply.status != 200:
                sys.exit(f"{path}: {reply.status} {data[:300]!r}")
            return data

        t = time.perf_counter()
        opened = json.loads(post("/api/mesh", Path(args.mesh).read_bytes(), "text/plain"))
        open_ms = (time.perf_counter() - t) * 1e3

        def request(k):
            handles = drag_handles(opened["regions"], (k + 1) / (args.frames + args.warmup))
            body = {"session": opened["session"], "method": args.method, "handles": handles}
            body["preview"] = args.preview and k >= args.warmup
            return json.dumps(body)

        server_ms, round_ms = [], []
        for k in range(args.warmup + args.frames):
            body = request(k)
            t = time.perf_counter()
            data = post("/api/deform", body, "application/json")
            elapsed = (time.perf_counter() - t) * 1e3
            info, _ = decode_deform(data)
            if k >= args.warmup:
                server_ms.append(info["ms"])
                round_ms.append(elapsed)
        result = {
            "mesh": args.mesh,
            "vertices": len(opened["vertices"]) // 3,
            "handle_vertices": info["after"]["count"],
            "method": args.method,
            "preview": info.get("preview", False),
            "threads": args.threads,
            "frames": args.frames,
            "open_ms": round(open_ms, 1),
            "server_ms": {"median": round(statistics.median(server_ms), 1), "p95": round(percentile(server_ms, 0.95), 1)},
            "round_trip_ms": {"median": round(statistics.median(round_ms), 1), "p95": round(percentile(round_ms, 0.95), 1)},
        }
        print(json.dumps(result, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    finally:
        server.kill()
        server.wait()


if __name__ == "__main__":
    main()
