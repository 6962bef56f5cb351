"""The speed benchmarks in their small CPU mode (docs/benchmarks.md holds the GPU runs): the
profile's reading of a device trace, one profiled training iteration, one env throughput row."""

import argparse
import importlib.util
import json
import os
from pathlib import Path

import jax
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# A device plane as a GPU trace has it: kernels on a stream, and a derived line that repeats them.
GPU_TRACE = """
planes {
  id: 1
  name: "/device:GPU:0"
  lines { id: 1 name: "Stream #13(compute)" timestamp_ns: 1000
    events { metadata_id: 1 offset_ps: 0 duration_ps: 2000000 }
    events { metadata_id: 2 offset_ps: 1000000 duration_ps: 2000000 }
    events { metadata_id: 3 offset_ps: 10000000 duration_ps: 1000000
      stats { metadata_id: 10 str_value: "kind_src:device kind_dst:device size:4096 dest:0 async:1" }
      stats { metadata_id: 11 str_value: "copy.12" } }
  }
  lines { id: 2 name: "XLA Ops" timestamp_ns: 1000
    events { metadata_id: 1 offset_ps: 0 duration_ps: 5000000 }
  }
  event_metadata { key: 1 value { id: 1 name: "loop_add_fusion" } }
  event_metadata { key: 2 value { id: 2 name: "_smooth__locals__kernel_ab12" } }
  event_metadata { key: 3 value { id: 3 name: "Memcpy DtoD" } }
  stat_metadata { key: 10 value { id: 10 name: "memcpy_details" } }
  stat_metadata { key: 11 value { id: 11 name: "hlo_op" } }
}
"""


def test_the_profile_counts_stream_kernels_once_and_busy_time_as_their_union():
    prof = _load("profile_iteration")
    t = prof.summarize_profile(jax.profiler.ProfileData.from_text_proto(GPU_TRACE))
    assert t["device_planes"] == 1 and t["kernel_launches"] == 3  # the "XLA Ops" line is not counted again
    assert t["kernel_ns_sum"] == 5000 and t["busy_ns"] == 4000  # two overlapping kernels, then a copy
    assert t["first_to_last_ns"] == 11000
    assert {g: v["ns"] for g, v in t["groups"].items()} == {"xla": 2000, "warp_physics": 2000, "copy": 1000}
    assert prof.kernel_group("sm90_xmma_gemm_f32f32") == "matmul"
    # Each copy with the op that issued it and the bytes it moved: what the copies are is readable.
    (c,) = t["copies"]
    assert {k: c[k] for k in ("copy", "op", "count", "ns", "bytes")} == {
        "copy": "Memcpy DtoD", "op": "copy.12", "count": 1, "ns": 1000, "bytes": 4096}
    # ...with the memory kinds from its stats, and what it waited behind on its stream (7 us idle).
    assert "kind_src:device" in c["stats"]["memcpy_details"]
    assert c["after"] == [("_smooth__locals__kernel_ab12", 1)] and c["gap_before_ns"] == 7000


def test_the_profile_finds_a_copys_hlo_instruction_and_what_its_fusion_writes():
    prof = _load("profile_iteration")
    hlo = """HloModule m
%fused_dus.3 (p0: f32[32,128], p1: f32[128]) -> f32[32,128] {
  %p0 = f32[32,128]{1,0} parameter(0)
  ROOT %dynamic-update-slice.9 = f32[32,128]{1,0} dynamic-update-slice(%p0, %b, %i, %z)
}
ENTRY %main {
  %loop_dynamic_update_slice_fusion.47 = f32[32,128]{1,0} fusion(%a, %b), kind=kLoop, calls=%fused_dus.3
  ROOT %t = (f32[32,128]{1,0}) tuple(%loop_dynamic_update_slice_fusion.47)
}
"""
    line = prof.hlo_instruction(hlo, "loop_dynamic_update_slice_fusion.47")
    assert line.startswith("f32[32,128]{1,0} fusion(") and "root: %dynamic-update-slice.9" in line
    assert prof.hlo_instruction(hlo, "t").startswith("(f32[32,128]{1,0}) tuple(")
    assert prof.hlo_instruction(hlo, "command_buffer_7") is None


def test_profile_and_env_throughput_run_in_their_small_mode(tmp_path):
    prof = _load("profile_iteration")
    out = tmp_path / "profile.json"
    assert prof.main(["--out", str(out), "--env", "PointReach", "--num-envs", "4", "--unroll-length", "4",
                      "--iterations", "1", "--set", "num_minibatches=2", "--set", "update_epochs=1",
                      "--hlo-out", str(tmp_path / "hlo.txt.gz")]) == 0
    import gzip
    assert "ENTRY" in gzip.open(tmp_path / "hlo.txt.gz", "rt").read()
    record = json.loads(out.read_text())
    assert record["ms_per_env_step"] > 0 and record["env_steps_per_s"] > 0 and record["compile_s"] > 0
    assert "ms per env step" in out.with_suffix(".md").read_text()
    assert record["trace"]["host_top"] and record["trace"]["host_top"][0]["ns"] > 0  # the host's side, on a CPU too
    row = _load("env_throughput").measure("PointReach", "warp", 4, 2, 1, graph_mode="jax", profile=True)
    assert row["graph_mode"] == "jax" and row["env_steps_per_s"] > 0
    assert row["profile"]["traced_s"] > 0 and row["profile"]["device_planes"] == 0  # a CPU trace has no device plane
    with pytest.raises(ValueError, match="EnvConfig.warp_graph_mode"):
        _load("env_throughput").measure("PointReach", "warp", 4, 2, 1, graph_mode="fast")


def test_the_ffi_callback_overhead_is_timed_and_bad_counts_are_refused(tmp_path, capsys):
    ffi = _load("ffi_callback_overhead")
    out = tmp_path / "ffi.json"
    assert ffi.main(["--inputs", "20", "--outputs", "4", "--calls", "5", "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["us_per_call"] > 0 and record["ms_per_env_step"] == pytest.approx(record["us_per_call"] * 6e-3)
    with pytest.raises(SystemExit):
        ffi.main(["--calls-per-step", "0"])
    assert "--calls-per-step must be at least 1" in capsys.readouterr().err


def test_warp_kernels_compile_for_a_gpu_architecture_without_a_gpu(tmp_path, capsys):
    """The ahead-of-time cache builder compiles a module for sm_90 with NVRTC on this CPU machine
    (the latch kernel of the one-call substeps: small, so quick), into Warp's cache layout."""
    import warp as wp
    from warp._src import build as warp_build  # where warp-lang 1.20 keeps its kernel-cache switch

    from door_rl.envs import warp_substeps

    aot = _load("warp_cache_aot")
    if not warp_substeps.available():
        pytest.skip("this mujoco-mjx's Warp step cannot be rebuilt")
    warp_substeps.make_step(5, 0, 0, 1)
    module = wp.get_module("door_rl.envs.warp_substeps")
    wp.init()
    saved = wp.config.kernel_cache_dir  # the cache this process uses, put back afterwards
    try:
        warp_build.init_kernel_cache(str(tmp_path))
        aot.compile_module(module, None, 90)
    finally:
        warp_build.init_kernel_cache(os.path.dirname(saved))  # it appends the version itself
    assert wp.config.kernel_cache_dir == saved
    assert list(tmp_path.rglob("wp_door_rl.envs.warp_substeps_*/*.sm90.cubin"))
    with pytest.raises(SystemExit):
        aot.main(["--cache-dir", str(tmp_path), "--arch", "7"])
    assert "--arch must be a compute capability x10 between 50 and 200, got 7" in capsys.readouterr().err


def test_time_to_success_refuses_chunks_shorter_than_an_episode(tmp_path):
    # Each world starts at step 0 and a success ends an episode early, so a chunk shorter than an
    # episode reads only successes among the episodes it sees finish: refused before any run.
    t95 = _load("time_to_success")
    with pytest.raises(SystemExit, match="episode length \\(200 steps\\)"):
        t95.main(["--out", str(tmp_path / "t.json"), "--env", "DoorReach", "--chunk-iterations", "4"])
    with pytest.raises(SystemExit, match="--threshold must be in"):
        t95.main(["--out", str(tmp_path / "t.json"), "--threshold", "1.5"])
    assert not (tmp_path / "t.json").exists()
    cmd = t95.train_command(argparse.Namespace(
        algo="improved_ppo", env="PointReach", num_envs=8, unroll_length=8, num_minibatches=2, update_epochs=1,
        total_steps=64, seeds=1, chunk_iterations=7, eval_episodes=4, set=["learning_rate=1e-3"]), tmp_path / "run")
    assert cmd[cmd.index("--algo") + 1] == "improved_ppo" and cmd[cmd.index("--chunk-iterations") + 1] == "7"
    assert cmd[cmd.index("--learning-rate") + 1] == "1e-3"  # --set NAME=VALUE becomes the CLI's own option


def test_time_to_success_curves_are_plotted_from_its_json_and_a_curveless_file_is_refused(tmp_path):
    plot = _load("plot_time_to_success")
    row = {"run": "JAX cache empty", "wall_s_to_threshold": 12.5,
           "curve": [{"env_steps": 512, "wall_s": 10.0, "train_success": 0.1},
                     {"env_steps": 1024, "wall_s": 12.5, "train_success": 0.97}]}
    (tmp_path / "a.json").write_text(json.dumps({"rows": [row]}))
    (tmp_path / "two.json").write_text(json.dumps({"rows": [row, dict(row, run="JAX cache warm")]}))
    labels = [label for label, _ in plot.load([f"on={tmp_path / 'a.json'}", f"gpu={tmp_path / 'two.json'}"])]
    assert labels == ["on", "gpu, JAX cache empty", "gpu, JAX cache warm"]  # a file's rows keep their run's name
    assert plot.main(["--out", str(tmp_path / "c.png"), f"on={tmp_path / 'a.json'}"]) == 0
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "old.json").write_text(json.dumps({"rows": [{"run": "JAX cache empty"}]}))
    with pytest.raises(SystemExit, match="no learning curve"):
        plot.load([f"old={tmp_path / 'old.json'}"])
    with pytest.raises(SystemExit, match="LABEL=PATH"):
        plot.load([str(tmp_path / "a.json")])


def test_xla_flags_keeps_a_faster_compile_only_when_every_algorithm_runs_as_fast(tmp_path, capsys):
    xf = _load("xla_flags")

    def row(algo, variant, compile_s, ms):
        return {"algo": algo, "variant": variant, "compile_s": compile_s, "ms_per_env_step": ms}

    rows = [row("ppo", "default", 20.0, 5.0), row("trpo", "default", 10.0, 4.0),
            row("ppo", "autotune0", 9.0, 5.8), row("trpo", "autotune0", 5.0, 4.0),  # ppo 16 % slower: out
            row("ppo", "cublas", 12.0, 5.1), row("trpo", "cublas", 7.0, 4.1),  # within 3 %: in
            row("ppo", "autotune1", 8.0, 5.0), {"algo": "trpo", "variant": "autotune1", "error": "killed"}]
    chosen = xf.choose(rows, 0.03)
    assert chosen["variant"] == "cublas" and chosen["flags"] == xf.VARIANTS["cublas"]
    assert chosen["compile_s_sum"] == 19.0 and chosen["default_compile_s_sum"] == 30.0
    assert xf.choose(rows[:2] + rows[2:4], 0.03)["variant"] == "default"  # nothing else runs as fast
    with pytest.raises(ValueError, match="no default row"):
        xf.choose(rows[2:], 0.03)
    # Over several runs' outputs together: PPO's run alone would keep "cublas"; TRPO's run, where it
    # failed, rules it out (as on the H100, 2026-12-24).
    (tmp_path / "ppo.json").write_text(json.dumps({"rows": [rows[0], rows[4]]}))
    (tmp_path / "trpo.json").write_text(json.dumps({"rows": [rows[1], {"algo": "trpo", "variant": "cublas",
                                                                      "error": "cublasLt: not supported"}]}))
    assert xf.main(["--out", str(tmp_path / "c.json"), "--choose-from", str(tmp_path / "ppo.json")]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "cublas"
    assert xf.main(["--out", str(tmp_path / "c.json"), "--choose-from", str(tmp_path / "ppo.json"),
                    str(tmp_path / "trpo.json")]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "default"


def test_every_benchmark_is_in_the_index():
    # benchmarks/README.md's table names every script in the folder, and no script that is gone.
    import re

    folder = Path(__file__).resolve().parent.parent / "benchmarks"
    scripts = {p.name for p in folder.iterdir() if p.suffix in (".py", ".sh")}
    listed = set(re.findall(r"^\| `([\w.]+\.(?:py|sh))` \|", (folder / "README.md").read_text(), re.M))
    assert listed == scripts, {"not in the index": sorted(scripts - listed), "gone": sorted(listed - scripts)}
