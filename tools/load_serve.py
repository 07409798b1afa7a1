#!/usr/bin/env python3
"""Load test of the `nsdp serve` editor server (issue 28): concurrent editors and a hostile client on loopback.

    python3 tools/load_serve.py [--nsdp target/release/nsdp] [--mesh examples/fox_pose.obj] [--threads 2]
        [--editors 6] [--frames 20] [--stagger 0.1] [--no-hostile] [--timeout 300] [--json OUT]

One server (`nsdp serve --port 0 --threads T`). One editor alone, then N editors at once (editor i starts
`--stagger`·i seconds after the first, as pages opened by people do), then one editor alone again. An editor
uploads the mesh, then drags for `--frames` frames as the page does: one request in flight, three previews
(`"preview": true`) to one full update (frames 0, 4, 8, ... and the last, the release, are full), the
front-left foot lifted a little further each frame (editor i lifts it by 1 − 0.08·i of tools/bench_serve.py's
lift, so that no two sessions ask the same). While the N editors drag, one more client sends bad JSON,
deformations of unknown sessions, a request with a foreign Host header, and 70 MB bodies (one declaring its
length, one chunked), and expects 400, 404, 403 and 413. Last, untimed, an API client that does not wait for
answers sends 8 full updates of one session at once: each must be answered 200, those that waited while a
newer one arrived with the newer one's deformation (`"superseded": true`).

It prints: the wall time of a lone editor (the mean of the run before the others and the one after) and of
the N editors (from the first upload's request to the last answer: every editor's upload and drags), the
efficiency N × lone / together (1: overlapping requests cost what they cost alone), the round-trip median and
p95 of the drags, the server's own time per answer (median, previews and full updates) and its CPU seconds,
alone and together, every status seen, whether every editor's final frame is the `nsdp deform` output of its
handles (f32 positions compared exactly), and the server's peak RSS (VmHWM). Exit 0 when all checks hold
(--min-efficiency, --max-p95-ratio, --max-rss-mb, no error status on the editors' requests and none
superseded, the hostile client's statuses as expected, the impatient client's all 200, final frames correct),
1 otherwise. Bounded: (N + 2) × frames drags, a few dozen hostile requests, `--timeout` seconds in all (the
server is killed then).
"""

import argparse
import http.client
import json
import os
import select
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from bench_serve import ROOT, decode_deform, drag_handles, percentile, start_server, LIFT

# Hostile requests between two checks of whether the editors are done, and the pause after each.
HOSTILE_PAUSE_S = 0.05
# Requests the impatient client sends at once.
IMPATIENT_REQUESTS = 8
# The size of the oversized bodies (the server's limit is 64 MiB).
BIG_BODY = 70 * 1000 * 1000


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--nsdp", default=str(ROOT / "target/release/nsdp"), help="the nsdp binary")
    p.add_argument("--mesh", default=str(ROOT / "examples/fox_pose.obj"), help="mesh every editor uploads (OBJ)")
    p.add_argument("--threads", type=int, default=2, help="worker threads of the networks (nsdp serve --threads)")
    p.add_argument("--editors", type=int, default=6, help="editors at once")
    p.add_argument("--frames", type=int, default=20, help="drag frames per editor")
    p.add_argument("--stagger", type=float, default=0.1, help="seconds between two editors' starts")
    p.add_argument("--no-hostile", action="store_true", help="no hostile client")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds for the whole test")
    p.add_argument("--min-efficiency", type=float, default=0.9, help="check: N × lone / together at least this")
    p.add_argument("--max-p95-ratio", type=float, default=2.0, help="check: round-trip p95 / median at most this")
    p.add_argument("--max-rss-mb", type=float, default=400.0, help="check: the server's peak RSS at most this")
    p.add_argument("--json", help="write the numbers here too")
    return p.parse_args()


class Editor(threading.Thread):
    """One page: waits until `start_at` (perf_counter), uploads the mesh, drags `frames` frames, one request
    in flight."""

    def __init__(self, index, hostport, mesh, frames, start_at, timeout):
        super().__init__(daemon=True)
        self.index, self.hostport, self.mesh, self.frames = index, hostport, mesh, frames
        self.start_at, self.timeout = start_at, timeout
        self.lift = [c * (1 - 0.08 * index) for c in LIFT]
        self.round_ms, self.statuses, self.previews, self.superseded = [], Counter(), 0, 0
        # The server's own time of each answer ("ms"), by kind: "preview" or "full".
        self.server_ms = {"preview": [], "full": []}
        self.final, self.handles, self.error, self.began, self.end = None, None, None, None, None

    def run(self):
        try:
            time.sleep(max(0.0, self.start_at - time.perf_counter()))
            self.began = time.perf_counter()
            conn = http.client.HTTPConnection(self.hostport, timeout=self.timeout)
            status, data = send(conn, "/api/mesh", self.mesh, "text/plain")
            if status != 200:
                raise RuntimeError(f"upload: {status} {data[:200]!r}")
            opened = json.loads(data)
            for k in range(self.frames):
                release = k == self.frames - 1
                handles = drag_handles(opened["regions"], (k + 1) / self.frames, self.lift)
                preview = not (k % 4 == 0 or release)
                body = json.dumps({"session": opened["session"], "method": "nsdp", "handles": handles, "preview": preview})
                t = time.perf_counter()
                status, data = send(conn, "/api/deform", body.encode(), "application/json")
                self.round_ms.append((time.perf_counter() - t) * 1e3)
                self.statuses[status] += 1
                if status == 200:
                    info, positions = decode_deform(data)
                    self.previews += bool(info["preview"])
                    self.superseded += bool(info.get("superseded"))
                    self.server_ms["preview" if info["preview"] else "full"].append(info["ms"])
                    if release:
                        self.final, self.handles = positions, handles
            self.end = time.perf_counter()
        except Exception as e:  # noqa: BLE001 (reported as the editor's failure)
            self.error = f"editor {self.index}: {e!r}"


def send(conn, path, body, content_type):
    conn.request("POST", path, body=body, headers={"Content-Type": content_type})
    reply = conn.getresponse()
    return reply.status, reply.read()


def raw_request(hostport, head, body=b"", chunked=False, timeout=60):
    """Sends `head` (request line and headers, no blank line) and `body` on a fresh connection, stopping the
    upload as soon as the server answers; the status, or "reset" when the connection closed without one."""
    host, port = hostport.rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=timeout) as s:
        s.sendall(head.encode() + b"\r\n")
        view = memoryview(body)
        try:
            for at in range(0, len(body), 1 << 20):
                if select.select([s], [], [], 0)[0]:
                    break
                piece = view[at : at + (1 << 20)]
                s.sendall(b"%x\r\n%s\r\n" % (len(piece), piece) if chunked else piece)
            else:
                if chunked:
                    s.sendall(b"0\r\n\r\n")
        except (BrokenPipeError, ConnectionResetError):
            pass
        reply = b""
        try:
            while b"\r\n" not in reply:
                more = s.recv(4096)
                if not more:
                    break
                reply += more
        except (ConnectionResetError, socket.timeout):
            pass
    line = reply.split(b"\r\n", 1)[0].split()
    return int(line[1]) if len(line) >= 2 and line[1].isdigit() else "reset"


def hostile(hostport, done, statuses, unexpected):
    """Bad requests until `done` is set (at most 12 rounds): each kind's statuses counted; a status other than
    the expected one, or "reset" for a request the server could answer, goes to `unexpected`."""
    big = bytes(BIG_BODY)
    deform = "POST /api/deform HTTP/1.1\r\nHost: {h}\r\nContent-Type: application/json\r\nConnection: close\r\n"
    unknown = json.dumps({"session": "0123456789abcdef", "handles": {"handles": [{"vertices": [0]}]}})
    kinds = [
        ("bad JSON", 400, lambda: raw_request(hostport, deform.format(h=hostport) + "Content-Length: 13\r\n", b'{"session": 1')),
        (
            "unknown session",
            404,
            lambda: raw_request(hostport, deform.format(h=hostport) + f"Content-Length: {len(unknown)}\r\n", unknown.encode()),
        ),
        ("foreign Host", 403, lambda: raw_request(hostport, "GET /api/info HTTP/1.1\r\nHost: rebind.example:80\r\nConnection: close\r\n")),
    ]
    big_kinds = [
        (
            "70 MB body (Content-Length)",
            413,
            lambda: raw_request(hostport, f"POST /api/mesh HTTP/1.1\r\nHost: {hostport}\r\nContent-Length: {BIG_BODY}\r\n", big),
        ),
        (
            "70 MB body (chunked)",
            413,
            lambda: raw_request(hostport, f"POST /api/mesh HTTP/1.1\r\nHost: {hostport}\r\nTransfer-Encoding: chunked\r\n", big, chunked=True),
        ),
    ]
    for round_ in range(12):
        if done.is_set():
            break
        # The big bodies in the first two rounds only: each is 70 MB through loopback for the client too.
        for name, expected, run in kinds + (big_kinds if round_ < 2 else []):
            status = run()
            statuses[name][status] += 1
            if status != expected:
                unexpected.append(f"{name}: {status} (expected {expected})")
            time.sleep(HOSTILE_PAUSE_S)


def drags(hostport, mesh, editors, frames, stagger, timeout, with_hostile):
    """Runs `editors` editors at once (and the hostile client): the editors, their wall time (first upload to
    last answer), the hostile client's statuses and its unexpected answers."""
    first = time.perf_counter() + 0.05
    group = [Editor(i, hostport, mesh, frames, first + stagger * i, timeout) for i in range(editors)]
    for e in group:
        e.start()
    done, statuses, unexpected = threading.Event(), {}, []
    if with_hostile:
        for name in ["bad JSON", "unknown session", "foreign Host", "70 MB body (Content-Length)", "70 MB body (chunked)"]:
            statuses[name] = Counter()
        bad = threading.Thread(target=hostile, args=(hostport, done, statuses, unexpected), daemon=True)
        bad.start()
    for e in group:
        e.join(timeout)
    done.set()
    if with_hostile:
        bad.join(timeout)
    ends = [e.end for e in group if e.end is not None]
    wall = (max(ends) - min(e.began for e in group if e.began)) if len(ends) == editors else float("nan")
    return group, wall, statuses, unexpected


def cpu_seconds(pid):
    """The user + system CPU time of process `pid` so far (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def impatient(hostport, mesh, requests, timeout):
    """An API client that does not wait for answers: one session, `requests` full updates sent at once on
    connections of their own (the drag's last frames, in order): the statuses, how many answers were
    superseded (answered with a newer request's deformation) and how many ran."""
    conn = http.client.HTTPConnection(hostport, timeout=timeout)
    status, data = send(conn, "/api/mesh", mesh, "text/plain")
    if status != 200:
        return {"upload": status}
    opened = json.loads(data)
    answers = [None] * requests

    def deform(k):
        handles = drag_handles(opened["regions"], 0.5 + 0.5 * (k + 1) / requests)
        body = json.dumps({"session": opened["session"], "method": "nsdp", "handles": handles})
        c = http.client.HTTPConnection(hostport, timeout=timeout)
        answers[k] = send(c, "/api/deform", body.encode(), "application/json")

    threads = []
    for k in range(requests):
        threads.append(threading.Thread(target=deform, args=(k,), daemon=True))
        threads[-1].start()
        time.sleep(0.002)  # sent in order, each before the previous is answered
    for t in threads:
        t.join(timeout)
    statuses = Counter(a[0] if a else "none" for a in answers)
    decoded = [decode_deform(a[1]) for a in answers if a and a[0] == 200]
    return {
        "statuses": {str(k): v for k, v in statuses.items()},
        "superseded": sum(bool(info.get("superseded")) for info, _ in decoded),
        "ran": sum(not info.get("superseded") for info, _ in decoded),
    }


def peak_rss_mb(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def deform_positions(nsdp, mesh, handles, threads, folder):
    """`nsdp deform` of `mesh` with `handles`: its output's vertices as little-endian f32 bytes."""
    folder = Path(folder)
    (folder / "h.json").write_text(json.dumps(handles))
    out = folder / "out.obj"
    subprocess.run(
        [nsdp, "deform", "--mesh", mesh, "--handles", folder / "h.json", "-o", out, "--threads", str(threads), "-q"],
        check=True,
    )
    values = [float(c) for line in out.read_text().splitlines() if line.startswith("v ") for c in line.split()[1:4]]
    return struct.pack(f"<{len(values)}f", *values)


def max_difference(a, b):
    if len(a) != len(b):
        return float("inf")
    x, y = struct.unpack(f"<{len(a) // 4}f", a), struct.unpack(f"<{len(b) // 4}f", b)
    return max(abs(p - q) for p, q in zip(x, y))


def summary(group, wall):
    rounds = [ms for e in group for ms in e.round_ms]
    statuses = Counter()
    for e in group:
        statuses.update(e.statuses)
    return {
        "editors": len(group),
        "drags": len(rounds),
        "previews": sum(e.previews for e in group),
        "superseded": sum(e.superseded for e in group),
        "wall_s": round(wall, 3),
        "round_trip_ms": {
            "median": round(statistics.median(rounds), 1) if rounds else None,
            "p95": round(percentile(rounds, 0.95), 1) if rounds else None,
            "max": round(max(rounds), 1) if rounds else None,
        },
        "statuses": {str(k): v for k, v in sorted(statuses.items())},
        # What an answer cost the server, median by kind: alone and together should be alike.
        "server_ms_median": {
            kind: round(statistics.median(ms), 1) if ms else None
            for kind in ["preview", "full"]
            for ms in [[m for e in group for m in e.server_ms[kind]]]
        },
    }


def main():
    args = parse_args()
    mesh = Path(args.mesh).read_bytes()
    server, hostport = start_server(args.nsdp, args.threads)
    watchdog = threading.Timer(args.timeout, server.kill)
    watchdog.daemon = True
    watchdog.start()
    try:
        # The lone editor before and after the others (their mean is the reference, so that a change of the
        # machine's load during the test biases the efficiency less).
        cpu, clock = [cpu_seconds(server.pid)], [time.monotonic()]
        lone, lone_wall, _, _ = drags(hostport, mesh, 1, args.frames, 0.0, args.timeout, False)
        cpu.append(cpu_seconds(server.pid))
        clock.append(time.monotonic())
        group, wall, hostile_statuses, unexpected = drags(
            hostport, mesh, args.editors, args.frames, args.stagger, args.timeout, not args.no_hostile
        )
        cpu.append(cpu_seconds(server.pid))
        clock.append(time.monotonic())
        again, again_wall, _, _ = drags(hostport, mesh, 1, args.frames, 0.0, args.timeout, False)
        cpu.append(cpu_seconds(server.pid))
        clock.append(time.monotonic())
        lone, lone_walls = lone + again, [lone_wall, again_wall]
        lone_wall = statistics.mean(lone_walls)
        coalesced = impatient(hostport, mesh, IMPATIENT_REQUESTS, args.timeout)
        rss = peak_rss_mb(server.pid)
    finally:
        watchdog.cancel()
        server.kill()
        server.wait()
    errors = [e.error for e in lone + group if e.error]
    with tempfile.TemporaryDirectory() as folder:
        finals = []
        for e in lone + group:
            if e.final is None:
                finals.append(None)
                continue
            finals.append(max_difference(e.final, deform_positions(args.nsdp, args.mesh, e.handles, args.threads, folder)))
    result = {
        "mesh": args.mesh,
        "threads": args.threads,
        "frames": args.frames,
        "load": os.getloadavg()[0],
        "lone": summary(lone, lone_wall),
        "lone_walls_s": [round(w, 3) for w in lone_walls],
        "together": summary(group, wall),
        "efficiency": round(args.editors * lone_wall / wall, 3),
        # The server's CPU seconds in each phase, and together / (N × lone): above 1, overlapping requests
        # cost more work than the same requests alone (the hostile client's share included).
        "server_cpu_s": {"lone": round((cpu[1] - cpu[0] + cpu[3] - cpu[2]) / 2, 2), "together": round(cpu[2] - cpu[1], 2)},
        "cpu_ratio": round(2 * (cpu[2] - cpu[1]) / (args.editors * (cpu[1] - cpu[0] + cpu[3] - cpu[2])), 3),
        "hostile": {name: {str(k): v for k, v in c.items()} for name, c in hostile_statuses.items()},
        "final_frames_max_difference": finals,
        "peak_rss_mb": round(rss, 1),
        "impatient_client": coalesced,
        # CLOCK_MONOTONIC seconds where the phases begin and end (lone, together, lone), for `perf report --time`
        # of a `perf record -k CLOCK_MONOTONIC -p SERVER`.
        "phase_clock_s": [round(c, 6) for c in clock],
    }
    together = result["together"]
    median, p95 = together["round_trip_ms"]["median"], together["round_trip_ms"]["p95"]
    checks = {
        "efficiency": result["efficiency"] >= args.min_efficiency,
        "p95 / median": median is not None and p95 <= args.max_p95_ratio * median,
        "statuses": not errors and set(together["statuses"]) == {"200"} and set(result["lone"]["statuses"]) == {"200"},
        "page clients never superseded": together["superseded"] == 0 and result["lone"]["superseded"] == 0,
        "impatient client answered": coalesced.get("statuses") == {"200": IMPATIENT_REQUESTS},
        "hostile": not unexpected,
        "final frames": all(d == 0.0 for d in finals),
        "peak RSS": rss <= args.max_rss_mb,
    }
    result["checks"] = checks
    result["problems"] = errors + unexpected
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    sys.exit(0 if all(checks.values()) else 1)


if __name__ == "__main__":
    main()
