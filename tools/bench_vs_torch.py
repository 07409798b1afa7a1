#!/usr/bin/env python3
"""nsdp against the PyTorch reference on the fixed workload of issue 5 (benches/README.md).

  bench_vs_torch.py [--workload target/bench-workload] [--nsdp target/release/nsdp] [--threads 1,2]
                    [--repeats 5] [--modes vertices,samples] [--pause-training] [--json OUT.json]

For each thread count T, the PyTorch reference (eager, torch.inference_mode, torch.set_num_threads(T)) and
`nsdp deform --threads T` run alternately, --repeats times each; medians are reported.

Modes (the encoder cloud):
  vertices  `nsdp deform --points vertices --normalize none`: both sides see exactly the same cloud (the 5,000
            mesh vertices, already in model space) and the same handles, so the outputs must agree (checked:
            max abs error and the fraction of vertices within 1e-4).
  samples   nsdp's default surface-sample mode, `--points 5000 --normalize none`. The PyTorch side runs the same
            amount of work on its own 5,000 area-weighted samples (plus the handle vertices, SPEC 5); nsdp's
            samples come from its own RNG, so the outputs are not compared.

What each time covers:
  torch     backward encoding, canonicalisation of cloud and vertices (one decode when the cloud is the
            vertices), forward encoding, decoding of all vertices; not Python start-up, model load or file I/O.
  nsdp      "engine": the sum of nsdp's own stderr timings, canonicalise + deform (the same work, plus the
            handle resolution and model-space mapping); "wall": the whole process
            (start-up, 36 MB model parse, OBJ read and write).

The FLOP count of one deformation is computed from the model's configuration by `deformation_flops` (every
Linear is 2·in·out per row it is applied to; per-point projections counted once per point; BatchNorm, ReLU,
softmax, FPS and kNN not counted). GFLOP/s are given as a fraction of the float32 matrix-product peak at T
threads, measured in the same run with torch.matmul (2048³, best of 5).

--pause-training sends SIGSTOP to the `tools/train.py` processes for the duration of the measurement and
SIGCONT when it ends (also on an error or Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

TOOLS = Path(__file__).resolve().parent
ROOT = TOOLS.parent

from nsdp_mesh import on_triangles, read_obj, sample_surface  # noqa: E402
from nsdp_ref.config import Config  # noqa: E402
from nsdp_ref.modelfile import load_model  # noqa: E402

MATMUL_SIZE = 2048
TRAINING = r"^[^ ]*python[0-9.]* tools/train\.py"  # pgrep -f pattern of the background training job
AGREEMENT = 1e-4


# ---------------------------------------------------------------- FLOP count


def linear(d_in: int, d_out: int, rows: int) -> int:
    """Multiply-adds of a Linear on `rows` rows, counted as 2 FLOPs each (bias adds not counted)."""
    return 2 * d_in * d_out * rows


def mlp2(d_in: int, d: int, rows: int) -> int:
    """`Sequential(Linear(d_in, d), ReLU, Linear(d, d))` on `rows` rows."""
    return linear(d_in, d, rows) + linear(d, d, rows)


def encoder_flops(cfg: Config, n: int, deform: bool, as_reference: bool = False) -> dict[str, int]:
    """FLOPs of one `PointTransformerEncoder` on a cloud of n points, by module (SPEC 2).

    `as_reference`: count what nsdp_ref executes instead (its PAB projects the gathered m × k neighbour
    features rather than each input point once), to check the count against torch's FLOP counter."""
    e = cfg.encoder
    dr, dt = e.d_reduced, e.d_transformer
    out: dict[str, int] = {}
    # First block: attention rows n × nneighbor_reduced (fc_delta, fc_gamma); q, k, v per point.
    k = e.nneighbor_reduced
    begin = mlp2(3, dr, n * k) + mlp2(dr, dr, n * k)
    if deform:
        out["enc_sdf"] = linear(4, dr, n)
        begin += 3 * linear(dr, dr, n)
    out["transformer_begin"] = begin
    points = n
    for t in range(len(e.npoints_per_layer) - 1):
        m = e.npoints_per_layer[t + 1]
        d = dr if t == 0 else dt
        k = min(e.nneighbor, points)
        # PAB: fc_delta1, fc_gamma1, fc_gamma2 on m × k rows; w_ks, w_vs, w_ks2, w_vs2 once per input point;
        # w_qs, w_qs2, conv1, conv2 per centre.
        projected = m * k if as_reference else points
        out[f"transition_downs.{t}"] = (mlp2(3, d, m * k) + 2 * mlp2(d, d, m * k)
                                        + 4 * linear(d, d, projected) + 4 * linear(d, d, m))
        out[f"elementwise_extras.{t}"] = 2 * linear(d, d, m)
        k = min(e.nneighbor, m)
        out[f"transformer_downs.{t}"] = mlp2(3, d, m * k) + mlp2(d, d, m * k) + 3 * linear(d, d, m)
        d_after = d
        if t == 0 and dr != dt:
            out["fc1"] = linear(dr, dt, m)
            d_after = dt
        out[f"elementwise.{t}"] = 2 * linear(d_after, d_after, m)
        points = m
    k = points if e.full_SA else min(2 * e.nneighbor, points)
    for i in range(e.nfinal_transformers):
        out[f"final_transformers.{i}"] = mlp2(3, dt, points * k) + mlp2(dt, dt, points * k) + 3 * linear(dt, dt, points)
        out[f"final_elementwise.{i}"] = 2 * linear(dt, dt, points)
    out["fc_middle"] = mlp2(dt, dt, 1)
    return out


def decoder_flops(cfg: Config, queries: int, as_reference: bool = False) -> dict[str, int]:
    """FLOPs of one `CrossTransformerDecoder` decoding `queries` points against one encoding.

    `as_reference`: nsdp_ref runs fc_gamma on the global token once per query instead of once."""
    e, c = cfg.encoder, cfg.decoder
    anchors = e.npoints_per_layer[-1]
    rows = queries * c.nneigh
    global_gamma_rows = queries if as_reference else 1
    return {
        # Per encoding: w_qs, w_k_global, w_v_global of the global code, w_ks and w_vs of every anchor, and
        # fc_gamma of the global token (query − k_g, δ = 0), which is the same for every query.
        "per_encoding": 3 * linear(c.dim_inp, c.dim, 1) + 2 * linear(c.dim_inp, c.dim, anchors)
        + mlp2(c.dim, c.dim, global_gamma_rows),
        "ct1": mlp2(3, c.dim, rows) + mlp2(c.dim, c.dim, rows),
        "init_enc+fc_c": (1 + c.n_blocks) * linear(c.dim, c.hidden_dim, queries),
        "blocks": c.n_blocks * 2 * linear(c.hidden_dim, c.hidden_dim, queries),
        "fc_out": linear(c.hidden_dim, c.out_dim, queries),
    }


def deformation_flops(cfg: Config, backward_cloud: int, backward_queries: list[int], forward_cloud: int,
                      queries: int, as_reference: bool = False) -> dict[str, int]:
    """FLOPs of one deformation (SPEC 2 pipeline) by part, and their "total". `backward_queries`: the query
    count of each backward decode (samples, then vertices; one entry when the cloud is the vertices). Per-
    encoding decoder work is counted once per encoding (nsdp caches it), once per decode call `as_reference`."""
    per_encoding = decoder_flops(cfg, 0)["per_encoding"]
    calls = len(backward_queries) if as_reference else 1
    backward_decoder = (sum(decoder_flops(cfg, q, as_reference).values()) for q in backward_queries)
    parts = {
        "backward.encoder": sum(encoder_flops(cfg, backward_cloud, False, as_reference).values()),
        "backward.decoder": sum(backward_decoder) - (len(backward_queries) - calls) * per_encoding,
        "forward.encoder": sum(encoder_flops(cfg, forward_cloud, True, as_reference).values()),
        "forward.decoder": sum(decoder_flops(cfg, queries, as_reference).values()),
    }
    parts["total"] = sum(parts.values())
    return parts


def counted_by_torch(fn) -> int:
    """Matrix-product FLOPs torch's own counter sees while `fn` runs (torch.utils.flop_counter)."""
    from torch.utils.flop_counter import FlopCounterMode
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        fn()
    return counter.get_total_flops()


# ---------------------------------------------------------------- inputs


def surface_cloud(vertices, faces, mask, target, n: int, seed: int):
    """SPEC 5 transfer to n area-weighted samples (float64 sampling, float32 result): a sample is a handle iff
    its face's three vertices are, target their barycentric combination; then the handle vertices appended.
    Returns (points [n+H,3], mask [n+H], target·mask [n+H,3], handle vertex indices [H])."""
    v = vertices.astype(np.float64)
    face, w = sample_surface(v, faces, n, np.random.default_rng(seed))
    fv = faces[face]
    points = on_triangles(v, faces, face, w)
    is_handle = mask[fv].min(axis=1) > 0
    sample_target = np.einsum("nk,nkc->nc", w, target.astype(np.float64)[fv]) * is_handle[:, None]
    handles = np.flatnonzero(mask > 0)
    return (np.concatenate([points, v[handles]]).astype(np.float32),
            np.concatenate([is_handle.astype(np.float32), np.ones(len(handles), np.float32)]),
            np.concatenate([sample_target, target[handles]]).astype(np.float32),
            handles)


# ---------------------------------------------------------------- the two programs


def torch_vertices_mode(model, vertices: torch.Tensor, mask: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The deformation with the vertices as encoder cloud: one backward decode canonicalises cloud and vertices."""
    backward, forward = model.model_canonicalize, model.model_deform
    canonical = backward.decode(backward.encode(vertices), vertices)
    m = mask[..., None]
    conditioned = forward.encode(torch.cat([canonical, target * m, m], dim=-1))
    return forward.decode(conditioned, canonical)


def torch_samples_mode(model, cloud, vertices, mask, target, handles) -> torch.Tensor:
    """The deformation with a surface-sampled cloud; cloud = samples then the handle vertices (SPEC 5)."""
    backward, forward = model.model_canonicalize, model.model_deform
    samples = cloud[:, : cloud.shape[1] - len(handles)]
    source = backward.encode(samples)
    canonical_samples = backward.decode(source, samples)
    canonical_vertices = backward.decode(source, vertices)
    canonical_cloud = torch.cat([canonical_samples, canonical_vertices[:, handles]], dim=1)
    m = mask[..., None]
    conditioned = forward.encode(torch.cat([canonical_cloud, target * m, m], dim=-1))
    return forward.decode(conditioned, canonical_vertices)


def forward_anchor_gaps(model, vertices, mask, target) -> np.ndarray:
    """Per vertex, the squared-distance gap between its nneigh-th and next-nearest forward anchor (reference):
    near zero, rounding can swap the anchor set the decoder attends to."""
    backward, forward = model.model_canonicalize, model.model_deform
    with torch.inference_mode():
        canonical = backward.decode(backward.encode(vertices), vertices)
        m = mask[..., None]
        anchors = forward.encode(torch.cat([canonical, target * m, m], dim=-1)).anchors
        d = torch.sort(((canonical[0, :, None, :] - anchors[0, None]) ** 2).sum(-1), dim=1).values
    k = model.config.decoder.nneigh
    return (d[:, k] - d[:, k - 1]).numpy()


def machine_busy_s() -> float:
    """CPU seconds all processes of the machine have used so far (/proc/stat: user, nice, system, irq, softirq)."""
    with open("/proc/stat") as f:
        fields = f.readline().split()[1:]
    return sum(int(fields[i]) for i in (0, 1, 2, 5, 6)) / os.sysconf("SC_CLK_TCK")


def time_torch(fn) -> tuple[float, float, float, torch.Tensor]:
    """(wall s, CPU s of this process, CPU s of the whole machine, output)."""
    with torch.inference_mode():
        busy, cpu, start = machine_busy_s(), time.process_time(), time.perf_counter()
        out = fn()
        return time.perf_counter() - start, time.process_time() - cpu, machine_busy_s() - busy, out


STDERR_TIMES = {
    "canonicalise": re.compile(r"canonicalised with a (\d+)-point cloud in ([0-9.]+) s"),
    "deform": re.compile(r"deformed in ([0-9.]+) s"),
}


def run_nsdp(binary: Path, workload: Path, out: Path, threads: int, points: str) -> dict:
    cmd = [str(binary), "deform", "--mesh", str(workload / "source.obj"), "--handles", str(workload / "handles.json"),
           "-o", str(out), "--model", str(workload / "model.safetensors"), "--points", points,
           "--normalize", "none", "--threads", str(threads)]
    before, busy = os.times(), machine_busy_s()
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after, busy = os.times(), machine_busy_s() - busy
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()}")
    canon = STDERR_TIMES["canonicalise"].search(proc.stderr)
    deform = STDERR_TIMES["deform"].search(proc.stderr)
    if not canon or not deform:
        raise RuntimeError(f"nsdp printed no timings:\n{proc.stderr}")
    return {"wall": wall, "cpu": cpu, "others": max(busy - cpu, 0.0) / wall, "canonicalise": float(canon.group(2)), "deform": float(deform.group(1)),
            "engine": float(canon.group(2)) + float(deform.group(1)), "cloud": int(canon.group(1)),
            "command": " ".join(cmd)}


def matmul_peak(threads: int, repeats: int = 5) -> dict:
    """Best and median GFLOP/s of a float32 torch.matmul of MATMUL_SIZE³ at `threads` threads."""
    torch.set_num_threads(threads)
    g = torch.Generator().manual_seed(0)
    a = torch.rand(MATMUL_SIZE, MATMUL_SIZE, generator=g)
    b = torch.rand(MATMUL_SIZE, MATMUL_SIZE, generator=g)
    flops = 2 * MATMUL_SIZE**3
    torch.matmul(a, b)  # warm-up
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        torch.matmul(a, b)
        rates.append(flops / (time.perf_counter() - start) / 1e9)
    return {"best": max(rates), "median": statistics.median(rates)}


# ---------------------------------------------------------------- pausing the training job


class PausedTraining:
    """SIGSTOP the `tools/train.py` processes while measuring, SIGCONT them on exit, error or signal.
    `ensure()` before each timed run stops them again if something else resumed them (and counts that)."""

    def __init__(self, enabled: bool):
        self.pids: set[int] = set()
        self.enabled = enabled
        self.found_running = 0

    def __enter__(self):
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                signal.signal(sig, self._on_signal)
            self.ensure()
            self.found_running = 0
            print(f"paused training processes {sorted(self.pids)}", file=sys.stderr)
        return self

    def __exit__(self, *exc):
        self.resume()
        return False

    def ensure(self):
        if not self.enabled:
            return
        found = subprocess.run(["pgrep", "-f", TRAINING], capture_output=True, text=True).stdout.split()
        for pid in (int(p) for p in found):
            if pid != os.getpid() and self._state(pid) not in ("T", None):
                self.found_running += 1
                self.pids.add(pid)
                self._send(pid, signal.SIGSTOP)

    def resume(self):
        for p in self.pids:
            self._send(p, signal.SIGCONT)
        if self.pids:
            print(f"resumed training processes {sorted(self.pids)}", file=sys.stderr)
        self.pids = set()

    def _on_signal(self, signum, frame):
        self.resume()
        sys.exit(128 + signum)

    @staticmethod
    def _state(pid: int) -> str | None:
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            return None

    @staticmethod
    def _send(pid: int, sig: int):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


# ---------------------------------------------------------------- main


def median(xs):
    return statistics.median(xs)


def measure(args, workload: Path, paused: PausedTraining) -> dict:
    model, _ = load_model(workload / "model.safetensors")
    model.eval()
    cfg = model.config
    vertices_np, faces = read_obj(workload / "source.obj", np.float32)
    handles = np.load(workload / "handles.npz")
    mask_np, target_np = handles["handles.mask"], handles["handles.target"]
    vertices = torch.from_numpy(vertices_np)[None]
    mask, target = torch.from_numpy(mask_np)[None], torch.from_numpy(target_np)[None]
    n_vertices = len(vertices_np)
    n_samples = cfg.encoder.npoints_per_layer[0]
    cloud_np, cloud_mask, cloud_target, handle_idx = surface_cloud(vertices_np, faces, mask_np, target_np,
                                                                   n_samples, args.seed)
    cloud = torch.from_numpy(cloud_np)[None]
    cloud_mask_t, cloud_target_t = torch.from_numpy(cloud_mask)[None], torch.from_numpy(cloud_target)[None]
    handle_t = torch.from_numpy(handle_idx)

    flops = {
        "vertices": deformation_flops(cfg, n_vertices, [n_vertices], n_vertices, n_vertices),
        "samples": deformation_flops(cfg, n_samples, [n_samples, n_vertices], n_samples + len(handle_idx),
                                     n_vertices),
    }
    torch_fn = {
        "vertices": lambda: torch_vertices_mode(model, vertices, mask, target),
        "samples": lambda: torch_samples_mode(model, cloud, vertices, cloud_mask_t, cloud_target_t, handle_t),
    }
    points_arg = {"vertices": "vertices", "samples": str(n_samples)}

    reference_form = {
        "vertices": deformation_flops(cfg, n_vertices, [n_vertices], n_vertices, n_vertices, as_reference=True),
        "samples": deformation_flops(cfg, n_samples, [n_samples, n_vertices], n_samples + len(handle_idx),
                                     n_vertices, as_reference=True),
    }
    # The count's structure (stages, rows, widths) checked against torch's own FLOP counter on the reference.
    counted = {}
    for mode in args.modes:
        counted[mode] = counted_by_torch(torch_fn[mode])
        if counted[mode] != reference_form[mode]["total"]:
            raise RuntimeError(f"{mode}: torch counts {counted[mode]} FLOPs in the reference, "
                               f"deformation_flops(as_reference=True) {reference_form[mode]['total']}")
    results = {"flops": flops, "flops_as_reference": reference_form, "torch_flop_counter": counted,
               "vertices": n_vertices, "handle_vertices": int(mask_np.sum()), "runs": {}}
    outputs = {}  # program -> every vertices-mode output, to compare runs and thread counts
    with tempfile.TemporaryDirectory(prefix="nsdp-bench-") as tmp:
        out_obj = Path(tmp) / "out.obj"
        for threads in args.threads:
            paused.ensure()
            peak = matmul_peak(threads)
            results["runs"][threads] = {"matmul_gflops": peak}
            print(f"T={threads}: torch.matmul {MATMUL_SIZE}^3 peak {peak['best']:.1f} GFLOP/s "
                  f"(median {peak['median']:.1f})", file=sys.stderr)
            for mode in args.modes:
                torch.set_num_threads(threads)
                time_torch(torch_fn[mode])  # warm-up (allocator, thread pool)
                torch_times, torch_cpu, torch_others, nsdp_runs, errors = [], [], [], [], []
                for r in range(args.repeats):
                    torch.set_num_threads(threads)
                    paused.ensure()
                    t, cpu, busy, out = time_torch(torch_fn[mode])
                    torch_times.append(t)
                    torch_cpu.append(cpu)
                    torch_others.append(max(busy - cpu, 0.0) / t)
                    paused.ensure()
                    run = run_nsdp(args.nsdp, workload, out_obj, threads, points_arg[mode])
                    nsdp_runs.append(run)
                    if mode == "vertices":
                        got, _ = read_obj(out_obj, np.float32)
                        errors.append(np.abs(got - out[0].numpy()).max(axis=1))
                        outputs.setdefault("torch", []).append(out[0].numpy())
                        outputs.setdefault("nsdp", []).append(got)
                    print(f"T={threads} {mode} #{r}: torch {t:.3f} s, nsdp engine {run['engine']:.3f} s, "
                          f"wall {run['wall']:.3f} s", file=sys.stderr)
                entry = {
                    "torch_s": torch_times,
                    "torch_cpu_s": torch_cpu,
                    "nsdp_cpu_s": [r["cpu"] for r in nsdp_runs],
                    "torch_other_cores": torch_others,
                    "nsdp_other_cores": [r["others"] for r in nsdp_runs],
                    "nsdp_engine_s": [r["engine"] for r in nsdp_runs],
                    "nsdp_canonicalise_s": [r["canonicalise"] for r in nsdp_runs],
                    "nsdp_deform_s": [r["deform"] for r in nsdp_runs],
                    "nsdp_wall_s": [r["wall"] for r in nsdp_runs],
                    "nsdp_cloud": nsdp_runs[0]["cloud"],
                    "nsdp_command": nsdp_runs[0]["command"],
                }
                if errors:
                    worst = np.max(errors, axis=0)
                    gaps = forward_anchor_gaps(model, vertices, mask, target)
                    entry["over_1e-4"] = int((worst > AGREEMENT).sum())
                    entry["over_1e-3"] = [{"vertex": int(i), "error": float(worst[i]), "anchor_gap": float(gaps[i])}
                                          for i in np.flatnonzero(worst > 1e-3)]
                    entry["error_quantiles_50_99_99.9"] = [float(q) for q in np.quantile(worst, [0.5, 0.99, 0.999])]
                    entry["max_abs_error_per_run"] = [float(e.max()) for e in errors]
                    entry["fraction_within_1e-4_per_run"] = [float((e <= AGREEMENT).mean()) for e in errors]
                    worst = np.max(errors, axis=0)
                    entry["max_abs_error"] = float(worst.max())
                    entry["fraction_within_1e-4"] = float((worst <= AGREEMENT).mean())
                results["runs"][threads][mode] = entry
    # Each program against its own first vertices-mode run (every run, every T): its run-to-run spread.
    results["self_spread"] = {
        who: float(max(np.abs(o - outs[0]).max() for o in outs)) for who, outs in outputs.items()
    }
    return results


def report(results: dict, args) -> str:
    lines = []
    for threads in args.threads:
        peak = results["runs"][threads]["matmul_gflops"]
        lines.append(f"T={threads}: torch.matmul {MATMUL_SIZE}³ float32 peak {peak['best']:.1f} GFLOP/s "
                     f"(median {peak['median']:.1f})")
    for mode in args.modes:
        f = results["flops"][mode]
        parts = ", ".join(f"{k} {v / 1e9:.3f}" for k, v in f.items() if k != "total")
        lines.append(f"{mode}: one deformation = {f['total'] / 1e9:.3f} GFLOP ({parts}); as nsdp_ref executes it "
                     f"{results['flops_as_reference'][mode]['total'] / 1e9:.3f} GFLOP = torch.utils.flop_counter "
                     f"{results['torch_flop_counter'][mode] / 1e9:.3f}")
    lines.append("")
    header = (f"{'mode':<9} {'T':>2} {'torch s':>8} {'nsdp s':>7} {'wall s':>7} {'speedup':>8} {'wall×':>6} "
              f"{'torch GF/s':>10} {'nsdp GF/s':>9} {'peak GF/s':>9} {'torch %pk':>9} {'nsdp %pk':>8}")
    lines += [header, "-" * len(header)]
    for threads in args.threads:
        run = results["runs"][threads]
        peak = run["matmul_gflops"]["best"]
        for mode in args.modes:
            e = run[mode]
            flops = results["flops"][mode]["total"]
            t, n, w = median(e["torch_s"]), median(e["nsdp_engine_s"]), median(e["nsdp_wall_s"])
            tg, ng = flops / t / 1e9, flops / n / 1e9
            lines.append(f"{mode:<9} {threads:>2} {t:>8.3f} {n:>7.3f} {w:>7.3f} {t / n:>7.1f}× {t / w:>5.1f}× "
                         f"{tg:>10.2f} {ng:>9.2f} {peak:>9.1f} {100 * tg / peak:>8.1f}% {100 * ng / peak:>7.1f}%")
    lines.append("")
    for threads in args.threads:
        run = results["runs"][threads]
        for mode in args.modes:
            e = run[mode]
            lines.append(f"T={threads} {mode}: nsdp canonicalise {median(e['nsdp_canonicalise_s']):.3f} s + deform "
                         f"{median(e['nsdp_deform_s']):.3f} s (cloud {e['nsdp_cloud']} points); torch min "
                         f"{min(e['torch_s']):.3f} s, nsdp engine min {min(e['nsdp_engine_s']):.3f} s")
            lines.append(f"T={threads} {mode}: CPU s / wall s: torch {median(e['torch_cpu_s']) / median(e['torch_s']):.2f}, "
                         f"nsdp {median(e['nsdp_cpu_s']) / median(e['nsdp_wall_s']):.2f} (whole process); other "
                         f"processes used {median(e['torch_other_cores']):.2f} / {median(e['nsdp_other_cores']):.2f} "
                         f"cores meanwhile (of {os.cpu_count()})")
            if "max_abs_error" in e:
                per_run = ", ".join(f"{m:.2g}/{100 * f:.2f}%" for m, f in
                                    zip(e["max_abs_error_per_run"], e["fraction_within_1e-4_per_run"]))
                lines.append(f"T={threads} {mode}: nsdp vs torch max abs error {e['max_abs_error']:.3g}, "
                             f"{100 * e['fraction_within_1e-4']:.2f}% of {results['vertices']} vertices within 1e-4 "
                             f"in every run (per run max/within: {per_run})")
                q = e["error_quantiles_50_99_99.9"]
                lines.append(f"T={threads} {mode}: error median {q[0]:.2g}, 99% {q[1]:.2g}, 99.9% {q[2]:.2g}; "
                             f"{e['over_1e-4']} vertices over 1e-4; over 1e-3: "
                             + (", ".join(f"vertex {o['vertex']} ({o['error']:.3g}; its 7th/8th forward anchors "
                                          f"differ by {o['anchor_gap']:.2g} in squared distance)"
                                          for o in e["over_1e-3"]) or "none"))
    for who, err in results.get("self_spread", {}).items():
        lines.append(f"vertices: {who} against its own first run (all runs, all T): max abs difference {err:.3g}")
    if len(args.threads) > 1:
        a, b = args.threads[0], args.threads[-1]
        for mode in args.modes:
            for who, key in (("torch", "torch_s"), ("nsdp", "nsdp_engine_s")):
                s = median(results["runs"][a][mode][key]) / median(results["runs"][b][mode][key])
                lines.append(f"{mode}: {who} T={b} is {s:.2f}× faster than T={a}")
    if results.get("training_found_running") is not None:
        lines.append(f"tools/train.py was paused; found resumed by something else and stopped again "
                     f"{results['training_found_running']} times")
    lines.append(f"(medians of {args.repeats} alternating runs; speedup = torch / nsdp engine time, "
                 f"wall× = torch / nsdp process wall time; %pk = achieved GFLOP/s / best torch.matmul "
                 f"{MATMUL_SIZE}³ GFLOP/s at T threads)")
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workload", default=str(ROOT / "target" / "bench-workload"),
                   help="folder written by tools/make_bench_workload.py (made if missing)")
    p.add_argument("--nsdp", default=str(ROOT / "target" / "release" / "nsdp"), help="nsdp binary")
    p.add_argument("--threads", default="1,2", help="comma list of thread counts (default 1,2)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per program, mode and T (default 5)")
    p.add_argument("--modes", default="vertices,samples", help="comma list of: vertices, samples")
    p.add_argument("--seed", type=int, default=0, help="seed of the PyTorch side's surface samples (default 0)")
    p.add_argument("--pause-training", action="store_true",
                   help="SIGSTOP tools/train.py processes while measuring (SIGCONT after, always)")
    p.add_argument("--json", help="also write the raw results here")
    p.add_argument("--report", metavar="JSON", help="only print the report of an earlier --json file")
    args = p.parse_args(argv)
    args.threads = [int(t) for t in args.threads.split(",")]
    args.modes = args.modes.split(",")
    if any(m not in ("vertices", "samples") for m in args.modes):
        p.error("--modes: vertices and/or samples")
    if args.repeats < 1:
        p.error("--repeats must be at least 1")
    args.nsdp = Path(args.nsdp)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.report:
        results = json.loads(Path(args.report).read_text())
        results["runs"] = {int(t): run for t, run in results["runs"].items()}
        args.threads = sorted(results["runs"])
        args.modes = [m for m in ("vertices", "samples") if m in results["runs"][args.threads[0]]]
        args.repeats = len(results["runs"][args.threads[0]][args.modes[0]]["torch_s"])
        print(report(results, args))
        return 0
    workload = Path(args.workload)
    if not (workload / "workload.json").exists():
        subprocess.run([sys.executable, str(TOOLS / "make_bench_workload.py"), "--out", str(workload)], check=True)
    if not args.nsdp.exists():
        print(f"bench_vs_torch: {args.nsdp} not found (cargo build --release)", file=sys.stderr)
        return 2
    torch.manual_seed(0)
    with PausedTraining(args.pause_training) as paused:
        results = measure(args, workload, paused)
        results["training_found_running"] = paused.found_running if args.pause_training else None
    text = report(results, args)
    print(text)
    if args.json:
        results["report"] = text
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
