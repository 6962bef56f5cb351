"""The robot runner: an exported policy executed with numpy on a robot computer.

`policy_file` reads and checks the exported files (policy.npz, policy.json, optionally
policy.onnx) and evaluates the policy with numpy (or onnxruntime when asked); `robot` is the
driver protocol a user implements for their arm; `observation` builds the policy's observation
from a robot state with the layout the policy names; `safety` is the envelope every command
passes; `runner` is the control loop. Nothing here imports jax, flax, mujoco.mjx or brax
(tests/test_architecture.py and a subprocess test hold this), so the runner installs with numpy
alone. `door-rl export` (door_rl.training.export) writes the files.

Layer: deploy (numpy only; may import door_rl.validation).
"""

from door_rl.deploy.policy_file import FORMAT_VERSION, ExportedPolicy, PolicyFileError, load_policy

__all__ = ["FORMAT_VERSION", "ExportedPolicy", "PolicyFileError", "load_policy"]
