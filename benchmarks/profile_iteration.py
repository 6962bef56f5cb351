"""One training iteration profiled: where the GPU's time goes, and how much of the wall it is busy.

Builds the learner a config describes (any registered algorithm; seeds vmapped as `door-rl train`
runs them), compiles `--iterations` iterations as one call, runs it once to warm up, then traces
one more call with the JAX profiler and reads the trace back (`jax.profiler.ProfileData`):

- wall time per iteration and per env step (of every world together);
- the device's busy time: the union of its kernel and copy intervals, as a share of the wall. A
  share far below 1 means the GPU waits on launches (latency-bound), near 1 that arithmetic or
  memory bound it;
- kernels per env step, and the kernels by share of busy time, grouped: MuJoCo Warp's physics
  kernels, XLA's fusions (policy, observation, reward, learner), matrix multiplies, copies.

    python benchmarks/profile_iteration.py --algo ppo --num-envs 4096 --out profile_ppo_4096.json
    python benchmarks/profile_iteration.py --algo trpo --num-envs 16 --seeds 8 --out profile_trpo_16x8.json

On a CPU the trace has no device plane; the script still reports the wall time (small mode for a
test: --num-envs 4 --unroll-length 4 --iterations 1).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import platform
import re
import sys
import tempfile
import time
from pathlib import Path

import jax

from door_rl.algos import registry
from door_rl.envs.config import WARP_GRAPH_MODES
from door_rl.io import records
from door_rl.training import env_spec

FUSED = {"on": True, "off": False, "auto": "auto"}  # --fused-substeps to EnvConfig.warp_fused_substeps

# Derived lines of a device plane that repeat the kernels' time under other names.
_DERIVED_LINES = ("XLA Modules", "XLA Ops", "Steps", "Source code", "XLA TraceMe", "Framework")


def kernel_group(name: str) -> str:
    """A kernel's family by its name (MuJoCo Warp's kernels are Python functions made by factories)."""
    low = name.lower()
    if "memcpy" in low or "memset" in low:
        return "copy"
    if re.search(r"gemm|cutlass|cublas|sm\d\d_xmma|wgmma|dot", low):
        return "matmul"
    if "__locals__" in name or "_kernel_" in low or low.startswith("wp_") or "warp" in low:
        return "warp_physics"
    if re.search(r"fusion|loop_|input_|reduce|transpose|convert|copy|broadcast|select|slice|concatenate|scatter|gather",
                 low):
        return "xla"
    return "other"


def _union_ns(intervals) -> int:
    total, end = 0, None
    for s, e in sorted(intervals):
        if end is None or s > end:
            total += e - s
            end = e
        elif e > end:
            total += e - end
            end = e
    return total


def read_trace(trace_dir: str) -> dict:
    """`summarize_profile` of the trace the profiler wrote into `trace_dir`."""
    files = glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True)
    if not files:
        return {"device_planes": 0}
    return summarize_profile(jax.profiler.ProfileData.from_file(files[0]))


def summarize_profile(data) -> dict:
    """A `jax.profiler.ProfileData`'s GPU planes: launches, busy time (the union of the kernels'
    and copies' intervals over every stream), and the kernels by total time and by family."""
    kernels = collections.defaultdict(lambda: [0, 0])  # name -> [count, total ns]
    copies = collections.defaultdict(lambda: [0, 0, 0])  # (copy, the op that issued it) -> [count, ns, bytes]
    # Per copy: its trace stats the first time it is seen (memcpy_details names the memory kinds), and
    # what ran just before it on the same stream, with the gap: a copy far slower than its bytes
    # could be waiting, and on what shows here.
    details, before = {}, collections.defaultdict(collections.Counter)
    intervals, lines_seen = [], []
    planes = [p for p in data.planes if p.name.startswith("/device:GPU")]
    for plane in planes:
        for line in plane.lines:
            lines_seen.append(f"{plane.name}: {line.name}")
            if any(line.name.startswith(d) for d in _DERIVED_LINES):
                continue
            prev = None
            for ev in sorted(line.events, key=lambda e: int(e.start_ns)):
                k = kernels[ev.name]
                k[0] += 1
                k[1] += int(ev.duration_ns)
                intervals.append((int(ev.start_ns), int(ev.end_ns)))
                if kernel_group(ev.name) == "copy":
                    st = _stats(ev)
                    key = (ev.name, _copy_op(st))
                    c = copies[key]
                    c[0] += 1
                    c[1] += int(ev.duration_ns)
                    c[2] += _copy_bytes(st)
                    details.setdefault(key, {stat: str(value)[:200] for stat, value in st.items()})
                    if prev is not None:
                        before[key][prev.name[:80]] += 1
                        before[key]["_gap_ns"] += max(int(ev.start_ns) - int(prev.end_ns), 0)
                prev = ev
    # The host's side: where its threads spend the call (launching thunks, MuJoCo Warp's FFI
    # handlers, Python). A GPU whose kernels leave gaps waits on this. On the GPU machines these
    # events were not on a "/host:CPU" plane (the table came back empty there), so every plane
    # that is not a device's counts, totalled per trace line too (the launching thread apart from
    # the rest), and every plane's line names are kept with their event counts.
    host = collections.defaultdict(lambda: [0, 0])
    by_line = collections.defaultdict(lambda: [0, 0])
    all_planes = []
    for plane in data.planes:
        lines = list(plane.lines)
        all_planes.append({"plane": plane.name, "lines": [(ln.name, sum(1 for _ in ln.events)) for ln in lines][:40]})
        if plane.name.startswith("/device:"):
            continue
        for line in lines:
            for ev in line.events:
                h = host[ev.name[:100]]
                h[0] += 1
                h[1] += int(ev.duration_ns)
                b = by_line[f"{plane.name} / {line.name}"]
                b[0] += 1
                b[1] += int(ev.duration_ns)
    host_top = [{"name": n, "count": c, "ns": ns} for n, (c, ns) in sorted(host.items(), key=lambda kv: -kv[1][1])[:25]]
    host_lines = [{"line": n, "count": c, "ns": ns}
                  for n, (c, ns) in sorted(by_line.items(), key=lambda kv: -kv[1][1])[:15]]
    if not planes:
        return {"device_planes": 0, "host_top": host_top, "host_lines": host_lines, "planes": all_planes}
    span = (max(e for _, e in intervals) - min(s for s, _ in intervals)) if intervals else 0
    groups = collections.defaultdict(lambda: [0, 0])
    for name, (count, ns) in kernels.items():
        g = groups[kernel_group(name)]
        g[0] += count
        g[1] += ns
    top = sorted(kernels.items(), key=lambda kv: -kv[1][1])[:40]
    return {"device_planes": len(planes), "lines": lines_seen, "kernel_launches": sum(c for c, _ in kernels.values()),
            "distinct_kernels": len(kernels), "kernel_ns_sum": sum(ns for _, ns in kernels.values()),
            "busy_ns": _union_ns(intervals), "first_to_last_ns": span, "host_top": host_top,
            "host_lines": host_lines, "planes": all_planes,
            "groups": {g: {"launches": c, "ns": ns} for g, (c, ns) in sorted(groups.items(), key=lambda kv: -kv[1][1])},
            "top_kernels": [{"name": n[:160], "group": kernel_group(n), "launches": c, "ns": ns} for n, (c, ns) in top],
            "copies": [{"copy": n, "op": op, "count": c, "ns": ns, "bytes": b, "stats": details.get((n, op), {}),
                        "gap_before_ns": before[(n, op)].pop("_gap_ns", 0),
                        "after": before[(n, op)].most_common(3)}
                       for (n, op), (c, ns, b) in sorted(copies.items(), key=lambda kv: -kv[1][1])[:30]]}


def hlo_instruction(hlo: str, op: str) -> str | None:
    """The HLO line that defines `op` (a fusion's line followed by its fused computation's root), or
    the first line that mentions it, or None. Names in a trace can differ from the text's by a `%`
    or sit inside a called computation, so the exact definition is tried first, then any mention."""
    name = re.escape(op)
    m = re.search(rf"^\s*(?:ROOT )?%?{name} = (.*)$", hlo, flags=re.M)
    if m:
        line = m.group(1)
        called = re.search(r"calls=%?([\w.\-]+)", line)
        if called:  # the fused computation's root says what the fusion writes
            body = re.search(rf"^%?{re.escape(called.group(1))} .*?^\s*ROOT (.*?)$", hlo, flags=re.M | re.S)
            if body:
                line += "  /* root: " + body.group(1)[:200] + " */"
        return line[:500]
    m = re.search(rf"^.*%?\b{name}\b.*$", hlo, flags=re.M)
    return ("(mentioned) " + m.group(0).strip())[:500] if m else None


def _stats(ev) -> dict:
    try:
        return dict(ev.stats)
    except Exception:  # an event without readable stats
        return {}


def _copy_op(st: dict) -> str:
    """The op that issued a copy, as its trace stats name it (XLA's HLO op, or the framework op),
    so that the copies can be told apart: which buffer, copied by whom."""
    return str(st.get("hlo_op") or st.get("tf_op") or st.get("long_name") or "(not named)")[:120]


def _copy_bytes(st: dict) -> int:
    """Bytes a copy moved, from its trace stats: `memcpy_details` ("... size:N ...") or a bytes stat."""
    for key in ("bytes_transferred", "bytes", "size"):
        if isinstance(st.get(key), (int, float)):
            return int(st[key])
    m = re.search(r"size:(\d+)", str(st.get("memcpy_details", "")))
    return int(m.group(1)) if m else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--algo", default="ppo", choices=registry.names())
    p.add_argument("--env", default="DoorReach")
    p.add_argument("--num-envs", type=int, default=4096, help="worlds per seed")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--unroll-length", type=int, default=32)
    p.add_argument("--iterations", type=int, default=2, help="iterations per traced call")
    p.add_argument("--graph-mode", default="auto", choices=WARP_GRAPH_MODES)
    p.add_argument("--fused-substeps", default="auto", choices=("on", "off", "auto"),
                   help="EnvConfig.warp_fused_substeps: the substeps in one MuJoCo Warp call (on), one each (off) "
                        "or the faster for the backend (auto: on for a CPU, off for a GPU)")
    p.add_argument("--hlo-out", help="write the compiled program's optimised HLO here (gzip text)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="learner config fields (JSON values), e.g. --set num_minibatches=4")
    a = p.parse_args(argv)
    fields = {"env_name": a.env, "num_envs": a.num_envs, "unroll_length": a.unroll_length,
              "env_overrides": (("warp_graph_mode", a.graph_mode), ("warp_fused_substeps", FUSED[a.fused_substeps]))}
    for item in a.set:
        name, _, value = item.partition("=")
        fields[name] = json.loads(value)
    config = registry.config_class(a.algo)(**fields)
    env = env_spec.make_env(config, num_seeds=a.seeds)
    learner = env_spec.make_learner(config, env)
    keys = jax.random.split(jax.random.PRNGKey(0), a.seeds)
    ts = jax.jit(jax.vmap(learner.init))(keys)
    t0 = time.perf_counter()
    run = jax.jit(jax.vmap(lambda s: learner.iterate(s, a.iterations))).lower(ts).compile()
    compile_s = time.perf_counter() - t0
    ts, _ = run(ts)
    jax.block_until_ready(ts)
    t0 = time.perf_counter()
    ts, _ = run(ts)
    jax.block_until_ready(ts)
    untraced_s = time.perf_counter() - t0
    trace_dir = tempfile.mkdtemp(prefix="door_rl_trace_")
    jax.profiler.start_trace(trace_dir)
    t0 = time.perf_counter()
    ts, _ = run(ts)
    jax.block_until_ready(ts)
    traced_s = time.perf_counter() - t0
    jax.profiler.stop_trace()
    trace = read_trace(trace_dir)
    hlo = run.as_text() or ""
    if a.hlo_out:  # the whole optimised program, to read a copy's neighbours by hand
        with gzip.open(a.hlo_out, "wt") as f:
            f.write(hlo)
    for c in trace.get("copies", []):  # each copy's HLO instruction: its shape says which buffer it is
        c["hlo"] = hlo_instruction(hlo, c["op"])
    env_steps = a.iterations * a.unroll_length  # sequential steps of every world
    record = {"command": "python benchmarks/profile_iteration.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "date": records.today(), "host": platform.node(), "device": jax.devices()[0].device_kind,
              "algo": a.algo, "env": a.env, "num_envs": a.num_envs, "seeds": a.seeds, "unroll_length": a.unroll_length,
              "iterations": a.iterations, "graph_mode": a.graph_mode, "fused_substeps": FUSED[a.fused_substeps],
              "compile_s": compile_s,
              "wall_s": untraced_s, "traced_wall_s": traced_s,
              "ms_per_iteration": 1e3 * untraced_s / a.iterations, "ms_per_env_step": 1e3 * untraced_s / env_steps,
              "env_steps_per_s": a.num_envs * a.seeds * env_steps / untraced_s, "trace": trace}
    records.write_json(a.out, record)
    lines = [f"{record['device']}, {record['date']}: `{record['command']}`", "",
             f"{a.algo}, {a.env}, {a.seeds} seed(s) x {a.num_envs} worlds, {a.unroll_length}-step unroll, "
             f"graph mode {a.graph_mode}, substeps fused {a.fused_substeps}: "
             f"{record['ms_per_iteration']:.1f} ms per iteration, "
             f"{record['ms_per_env_step']:.2f} ms per env step, {record['env_steps_per_s']:,.0f} env steps/s "
             f"(compile {compile_s:.1f} s; traced call {traced_s:.3f} s against {untraced_s:.3f} s untraced)"]
    if trace.get("device_planes"):
        busy = trace["busy_ns"] / 1e9
        lines += ["", f"device busy {busy:.3f} s of the traced call's {traced_s:.3f} s ({busy / traced_s:.0%}); "
                      f"{trace['kernel_launches'] / env_steps:.0f} kernel launches per env step "
                      f"({trace['distinct_kernels']} distinct)", ""]
        total = max(trace["kernel_ns_sum"], 1)
        lines.append(records.markdown_table(
            ["group", "launches per env step", "share of kernel time"],
            [[g, f"{v['launches'] / env_steps:.1f}", f"{v['ns'] / total:.1%}"] for g, v in trace["groups"].items()]))
        lines += ["", records.markdown_table(
            ["kernel", "group", "launches", "ms", "share"],
            [[f"`{k['name'][:70]}`", k["group"], k["launches"], f"{k['ns'] / 1e6:.2f}", f"{k['ns'] / total:.1%}"]
             for k in trace["top_kernels"][:20]])]
        if trace["copies"]:
            lines += ["", "Copies by the op that issued them (bytes as the trace records them; 0 where it does not):",
                      "", records.markdown_table(
                          ["copy", "op", "per env step", "µs each", "bytes each"],
                          [[f"`{c['copy']}`", f"`{c['op']}`", f"{c['count'] / env_steps:.1f}",
                            f"{c['ns'] / max(c['count'], 1) / 1e3:.1f}", f"{c['bytes'] / max(c['count'], 1):,.0f}"]
                           for c in trace["copies"][:20]])]
            lines += ["", "Their HLO instructions:", ""]
            lines += [f"- `{c['op']}`: `{(c.get('hlo') or '(not found)')[:300]}`" for c in trace["copies"][:20]]
            lines += ["", "The slowest copies' stats, and what ran before them on their stream (gap in µs per copy):",
                      ""]
            for c in trace["copies"][:3]:
                gap = c["gap_before_ns"] / max(c["count"], 1) / 1e3
                lines.append(f"- `{c['op']}`: after {c['after']}, gap {gap:.1f} µs; stats {c['stats']}")
    else:
        lines += ["", "(no device plane in the trace: a CPU run)"]
    if trace.get("host_top"):
        lines += ["", "Host events by total time (nested events each count; ms per env step):", "",
                  records.markdown_table(["event", "per env step", "ms per env step"],
                                         [[f"`{h['name'][:80]}`", f"{h['count'] / env_steps:.1f}",
                                           f"{h['ns'] / env_steps / 1e6:.3f}"] for h in trace["host_top"][:15]])]
    if trace.get("host_lines"):
        lines += ["", "Host threads (trace lines) by their events' total time:", "",
                  records.markdown_table(["plane / line", "events per env step", "ms per env step"],
                                         [[f"`{h['line'][:80]}`", f"{h['count'] / env_steps:.1f}",
                                           f"{h['ns'] / env_steps / 1e6:.3f}"] for h in trace["host_lines"][:10]])]
    Path(a.out).with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
