"""The exported-policy format: `policy.npz` (weights, observation normaliser) and `policy.json`
(what the numbers mean), read and checked before any motion, and the policy evaluated in numpy.

policy.npz holds float32 arrays:
  obs_mean [obs], obs_std [obs]   the normaliser (obs_std already the square root with its floor)
  layer_{i}_kernel [in, out], layer_{i}_bias [out]   the mean network's dense layers, in order;
                                  every layer but the last is followed by the activation
  log_std [act]                   the Gaussian's state-independent log standard deviation (kept
                                  for completeness; the runner acts deterministically)

policy.json (FORMAT_VERSION) holds: "format" ("door_rl.policy"), "format_version",
"architecture" (activation, hidden widths, output: clip(mean, -1, 1)), "observation" (size,
layout: name / start / size / unit / description per entry, normalisation on/off and its clip),
"action" (size, one entry per component with its meaning, unit and scale), "robot" (the D-H
table, joint names and limits, finger travel, base speed, whether the base moves), "control"
(period_s, rate_hz), "env" (name, the EnvConfig fields the policy ran with, the mirror frame
flag and what it means), "training" (algo, the learner's config, config hash, seed index,
iteration, the run it came from) and "exported" (when, by which door_rl version).
`docs/deploy.md` documents each key.

Layer: deploy (numpy only; may import door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

FORMAT = "door_rl.policy"
FORMAT_VERSION = 1
NPZ_NAME, JSON_NAME, ONNX_NAME = "policy.npz", "policy.json", "policy.onnx"
ACTIVATIONS = ("tanh", "relu", "silu", "elu")
REQUIRED_KEYS = ("format", "format_version", "architecture", "observation", "action", "robot", "control", "env",
                 "training")


class PolicyFileError(ValueError):
    """An exported policy that cannot be run: a missing file or key, a wrong version or shape, a non-finite number."""


def _activation(name: str):
    if name == "tanh":
        return np.tanh
    if name == "relu":
        return lambda x: np.maximum(x, 0.0)
    if name == "silu":
        return lambda x: x / (1.0 + np.exp(-x))
    if name == "elu":
        return lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))
    raise PolicyFileError(f"policy.json architecture.activation must be one of {list(ACTIVATIONS)}, got {name!r}")


@dataclasses.dataclass(frozen=True)
class ExportedPolicy:
    """A loaded, checked policy: `act(obs)` is the deterministic action clip(mean(normalise(obs)), -1, 1)."""

    spec: dict
    kernels: tuple
    biases: tuple
    obs_mean: np.ndarray
    obs_std: np.ndarray
    log_std: np.ndarray
    directory: Path | None = None

    @property
    def observation_size(self) -> int:
        return int(self.spec["observation"]["size"])

    @property
    def action_size(self) -> int:
        return int(self.spec["action"]["size"])

    @property
    def layout(self) -> list[dict]:
        return self.spec["observation"]["layout"]

    @property
    def control_period_s(self) -> float:
        return float(self.spec["control"]["period_s"])

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        norm = self.spec["observation"]["normalization"]
        if not norm["enabled"]:
            return obs
        clip = float(norm["clip"])
        return np.clip((obs - self.obs_mean) / self.obs_std, -clip, clip)

    def act(self, obs) -> np.ndarray:
        """Deterministic action(s) [..., act] in [-1, 1] for observation(s) [..., obs] (float32)."""
        x = np.asarray(obs, np.float32)
        if x.shape[-1] != self.observation_size:
            raise ValueError(f"observation must have {self.observation_size} entries, got shape {x.shape}")
        x = self.normalize(x)
        f = _activation(self.spec["architecture"]["activation"])
        last = len(self.kernels) - 1
        for i, (w, b) in enumerate(zip(self.kernels, self.biases)):
            x = x @ w + b
            if i < last:
                x = f(x)
        return np.clip(x, -1.0, 1.0).astype(np.float32)

    def onnx_session(self, threads: int = 1):
        """An onnxruntime session of policy.onnx (imported only here; `pip install onnxruntime`)."""
        if self.directory is None or not (self.directory / ONNX_NAME).is_file():
            raise PolicyFileError(f"{self.directory}: no {ONNX_NAME} (export with door-rl export ... --onnx)")
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise PolicyFileError("the ONNX path needs onnxruntime: pip install onnxruntime") from err
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        return ort.InferenceSession(str(self.directory / ONNX_NAME), options, providers=["CPUExecutionProvider"])


def save_policy(directory, spec: dict, kernels, biases, obs_mean, obs_std, log_std) -> Path:
    """Writes policy.npz and policy.json (each through a temporary file renamed into place)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    arrays = {"obs_mean": obs_mean, "obs_std": obs_std, "log_std": log_std}
    for i, (w, b) in enumerate(zip(kernels, biases)):
        arrays[f"layer_{i}_kernel"], arrays[f"layer_{i}_bias"] = w, b
    arrays = {k: np.asarray(v, np.float32) for k, v in arrays.items()}
    tmp = d / (NPZ_NAME + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    tmp.replace(d / NPZ_NAME)
    tmp = d / (JSON_NAME + ".tmp")
    tmp.write_text(json.dumps(spec, indent=2, sort_keys=False) + "\n")
    tmp.replace(d / JSON_NAME)
    check_policy(load_policy(d))
    return d


def _require(spec: dict, path: str):
    node = spec
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            raise PolicyFileError(f"policy.json: missing key {path!r}")
        node = node[part]
    return node


def load_policy(directory) -> ExportedPolicy:
    """Reads and checks an exported policy directory; any defect is a PolicyFileError naming it."""
    d = Path(directory)
    for name in (NPZ_NAME, JSON_NAME):
        if not (d / name).is_file():
            raise PolicyFileError(f"{d}: no {name} (an exported policy directory holds {NPZ_NAME} and {JSON_NAME})")
    try:
        spec = json.loads((d / JSON_NAME).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise PolicyFileError(f"{d / JSON_NAME}: not valid JSON ({err})") from None
    if not isinstance(spec, dict):
        raise PolicyFileError(f"{d / JSON_NAME}: must hold a JSON object")
    for key in REQUIRED_KEYS:
        if key not in spec:
            raise PolicyFileError(f"policy.json: missing key {key!r} (required: {list(REQUIRED_KEYS)})")
    if spec["format"] != FORMAT:
        raise PolicyFileError(f"policy.json format must be {FORMAT!r}, got {spec['format']!r}")
    if spec["format_version"] != FORMAT_VERSION:
        raise PolicyFileError(f"policy.json format_version {spec['format_version']!r} is not the one this runner "
                              f"reads ({FORMAT_VERSION}); export the policy again with this door_rl")
    try:
        with np.load(d / NPZ_NAME, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k], np.float32) for k in z.files}
    except (OSError, ValueError) as err:
        raise PolicyFileError(f"{d / NPZ_NAME}: cannot be read ({err})") from None
    n_layers = len(_require(spec, "architecture.hidden")) + 1
    needed = ["obs_mean", "obs_std", "log_std"] + [f"layer_{i}_{p}" for i in range(n_layers) for p in ("kernel", "bias")]
    missing = [k for k in needed if k not in arrays]
    if missing:
        raise PolicyFileError(f"policy.npz: missing arrays {missing}")
    policy = ExportedPolicy(spec=spec, kernels=tuple(arrays[f"layer_{i}_kernel"] for i in range(n_layers)),
                            biases=tuple(arrays[f"layer_{i}_bias"] for i in range(n_layers)),
                            obs_mean=arrays["obs_mean"], obs_std=arrays["obs_std"], log_std=arrays["log_std"],
                            directory=d)
    check_policy(policy)
    return policy


def check_policy(p: ExportedPolicy) -> None:
    """Shapes agree with the spec, every number is finite, the layout tiles the observation."""
    spec = p.spec
    _activation(_require(spec, "architecture.activation"))
    obs_size, act_size = int(_require(spec, "observation.size")), int(_require(spec, "action.size"))
    layout = _require(spec, "observation.layout")
    start = 0
    for entry in layout:
        for key in ("name", "start", "size", "unit"):
            if key not in entry:
                raise PolicyFileError(f"policy.json observation.layout: an entry lacks {key!r}: {entry}")
        if entry["start"] != start:
            raise PolicyFileError(f"policy.json observation.layout: {entry['name']!r} starts at {entry['start']}, "
                                  f"expected {start}")
        start += int(entry["size"])
    if start != obs_size:
        raise PolicyFileError(f"policy.json observation.layout covers {start} entries, observation.size is {obs_size}")
    if len(_require(spec, "action.entries")) != act_size:
        raise PolicyFileError(f"policy.json action.entries has {len(spec['action']['entries'])} items, "
                              f"action.size is {act_size}")
    period = float(_require(spec, "control.period_s"))
    if not (np.isfinite(period) and 1e-4 <= period <= 1.0):
        raise PolicyFileError(f"policy.json control.period_s must be in [0.0001, 1] s, got {period}")
    hidden = [int(h) for h in _require(spec, "architecture.hidden")]
    sizes = [obs_size] + hidden + [act_size]
    for i, (w, b) in enumerate(zip(p.kernels, p.biases)):
        if w.shape != (sizes[i], sizes[i + 1]) or b.shape != (sizes[i + 1],):
            raise PolicyFileError(f"policy.npz layer_{i}: kernel {w.shape} / bias {b.shape}, expected "
                                  f"({sizes[i]}, {sizes[i + 1]}) / ({sizes[i + 1]},)")
    for name, a, shape in (("obs_mean", p.obs_mean, (obs_size,)), ("obs_std", p.obs_std, (obs_size,)),
                           ("log_std", p.log_std, (act_size,))):
        if a.shape != shape:
            raise PolicyFileError(f"policy.npz {name}: shape {a.shape}, expected {shape}")
    named = [("obs_mean", p.obs_mean), ("obs_std", p.obs_std), ("log_std", p.log_std)]
    named += [(f"layer_{i}_kernel", w) for i, w in enumerate(p.kernels)]
    named += [(f"layer_{i}_bias", b) for i, b in enumerate(p.biases)]
    for name, a in named:
        if not np.all(np.isfinite(a)):
            raise PolicyFileError(f"policy.npz {name}: holds {int(np.sum(~np.isfinite(a)))} non-finite value(s)")
    if np.any(p.obs_std <= 0):
        raise PolicyFileError("policy.npz obs_std: every entry must be positive")
