"""The parallel MuJoCo Warp kernel build (door_rl/envs/warp_kernels.py): launches recorded, not
run, while it defines the kernels; everything restored after; the door model's step kernels found."""

import threading

import jax

import numpy as np
import pytest
import warp as wp

from door_rl.envs import warp_kernels
from door_rl.robot.assets import build_model


@wp.kernel
def _write_one(out: wp.array(dtype=wp.int32)):
    out[wp.tid()] = 1


def test_recorded_launches_do_not_run_and_warp_is_restored_after():
    out = wp.zeros(4, dtype=wp.int32, device="cpu")
    launch = wp.launch
    with warp_kernels._recorded_launches() as launches:
        wp.launch(_write_one, dim=4, inputs=[out], device="cpu")
        wp.capture_while(out, while_body=lambda: wp.launch(_write_one, dim=4, inputs=[out], device="cpu"))
    assert np.all(out.numpy() == 0), "a recorded launch ran"
    assert [name for name, _ in launches] == [_write_one.module.name]
    assert wp.launch is launch
    wp.launch(_write_one, dim=4, inputs=[out], device="cpu")
    assert np.all(out.numpy() == 1)


def test_another_thread_launches_as_usual_while_one_records():
    out = wp.zeros(4, dtype=wp.int32, device="cpu")
    wp.launch(_write_one, dim=1, inputs=[wp.zeros(1, dtype=wp.int32, device="cpu")], device="cpu")  # compiled here
    with warp_kernels._recorded_launches():
        worker = threading.Thread(target=lambda: wp.launch(_write_one, dim=4, inputs=[out], device="cpu"))
        worker.start()
        worker.join()
    assert np.all(out.numpy() == 1)


def test_prebuild_finds_the_door_step_kernels_and_can_be_switched_off(monkeypatch):
    report = warp_kernels.prebuild(build_model(False), workers=1)
    # The step launches dozens of modules (smooth, collision, constraint, solver, derivative, ...).
    assert report is not None and report.modules >= 30 and report.workers == 1
    monkeypatch.setenv("DOOR_RL_WARP_PREBUILD", "0")
    assert warp_kernels.prebuild(build_model(False)) is None


@pytest.mark.parametrize("value", ["0", "many"])
def test_a_bad_worker_count_names_the_variable(monkeypatch, value):
    monkeypatch.setenv("DOOR_RL_WARP_PREBUILD_WORKERS", value)
    with pytest.raises(ValueError, match="DOOR_RL_WARP_PREBUILD_WORKERS"):
        warp_kernels.default_workers()


def test_a_failed_prebuild_warns_and_leaves_the_kernels_to_first_launch(monkeypatch):
    def broken(*args):
        raise RuntimeError("no compiler")

    monkeypatch.setattr(warp_kernels, "_prebuild", broken)
    with pytest.warns(RuntimeWarning, match="first launch"):
        assert warp_kernels.prebuild(build_model(False), workers=1) is None


def test_graph_mode_names_map_to_mjx_values_and_the_cpu_keeps_mjx_default(monkeypatch):
    from mujoco.mjx.warp import types as mjxw_types
    assert warp_kernels.graph_mode("auto") is None
    assert warp_kernels.graph_mode("jax") is None  # on this CPU: MJX's own choice, no CUDA graphs
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert warp_kernels.graph_mode("auto") is None
    assert warp_kernels.graph_mode("warp_staged") == mjxw_types.GraphMode.WARP_STAGED
    assert warp_kernels.graph_mode("none") == mjxw_types.GraphMode.NONE
    with pytest.raises(ValueError, match="warp_graph_mode='jax' does not run the door tasks on a GPU"):
        warp_kernels.graph_mode("jax")
