"""The package's layers, read from the code with `ast`: every import of a door_rl module (at the
top of a file or inside a function) must run down the layers, never up or sideways; the config
modules the command line reads import no jax; every module says its layer in its docstring."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "door_rl"

# layer -> the door_rl modules (prefixes) it may import. A layer may always import itself.
ALLOWED = {
    "door_rl.validation": set(),
    "door_rl.compat": set(),
    "door_rl.versions": set(),
    "door_rl.robot": {"door_rl.validation"},
    "door_rl.expert": {"door_rl.robot", "door_rl.validation"},
    # The stand-in robot (sim.standin) speaks the runner's driver protocol (door_rl.deploy.robot).
    "door_rl.sim": {"door_rl.deploy", "door_rl.expert", "door_rl.robot", "door_rl.validation"},
    "door_rl.envs": {"door_rl.expert", "door_rl.robot", "door_rl.validation"},
    "door_rl.algos": {"door_rl.validation"},
    # training.video_eval renders MJX rollouts with the CPU scene's renderer (door_rl.sim.video).
    "door_rl.training": {"door_rl.algos", "door_rl.deploy", "door_rl.envs", "door_rl.expert", "door_rl.robot",
                         "door_rl.sim", "door_rl.validation"},
    # The detector's training keeps its checkpoints with the training layer's atomic writer.
    "door_rl.perception": {"door_rl.robot", "door_rl.training.checkpoint", "door_rl.validation"},
    # The robot runner: the exported files and numpy, never the training stack.
    "door_rl.deploy": {"door_rl.validation"},
    # The whole door opening: perception, the runner and the kept policies together, and its
    # trials on the stand-in robot (door_rl.sim).
    "door_rl.mission": {"door_rl.deploy", "door_rl.expert", "door_rl.perception", "door_rl.robot", "door_rl.sim",
                        "door_rl.validation"},
    # The same sequence batched in MJX: the kept policy's env and its policy functions (training.kept).
    "door_rl.mission_batched": {"door_rl.deploy", "door_rl.envs", "door_rl.mission", "door_rl.perception",
                                "door_rl.sim", "door_rl.training", "door_rl.validation"},
    "door_rl.cli": {"door_rl"},  # the command line wires every layer together, importing lazily
    "door_rl": {"door_rl"},  # the package's __init__ (the moved-module aliases)
}
# Modules that must import no jax (nor flax, optax, mujoco.mjx, brax), directly or through door_rl.
JAX_FREE = ("door_rl.validation", "door_rl.versions", "door_rl.algos.config", "door_rl.training.config", "door_rl.perception.config",
            "door_rl.deploy")
JAX_LIKE = ("jax", "jaxlib", "flax", "optax", "brax", "mujoco.mjx", "orbax")


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path, top_level_only: bool = False) -> set[str]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else ast.walk(tree)
    found = set()
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in nodes:
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            # `from door_rl.training import checkpoint` imports the module door_rl.training.checkpoint
            submodules = {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES}
            found |= submodules or {base}
        elif isinstance(node, ast.If) and top_level_only:
            continue
    return found


def _layer(name: str) -> str:
    best = max((layer for layer in ALLOWED if name == layer or name.startswith(layer + ".")), key=len, default=None)
    assert best is not None, f"{name} belongs to no layer: add it to ALLOWED in tests/test_architecture.py"
    return best


def _within(target: str, prefixes) -> bool:
    return any(target == p or target.startswith(p + ".") for p in prefixes)


def test_every_module_belongs_to_a_layer():
    for name in MODULES:
        _layer(name)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_run_down_the_layers(name):
    layer = _layer(name)
    allowed = ALLOWED[layer] | {layer}
    wrong = sorted(t for t in _imports(name, MODULES[name]) if t.split(".")[0] == "door_rl"
                   and t != "door_rl" and not _within(t, allowed))
    assert not wrong, f"{name} (layer {layer}) imports {wrong}; it may import {sorted(allowed)}"


def _transitive_top_level(name: str, seen=None) -> set[str]:
    """Every module `name` imports when it is imported (top-level imports, through door_rl modules)."""
    seen = set() if seen is None else seen
    if name in seen or name not in MODULES:
        return set()
    seen.add(name)
    found = _imports(name, MODULES[name], top_level_only=True)
    parts = name.split(".")
    parents = {".".join(parts[:i]) for i in range(1, len(parts))}  # importing a.b.c runs a and a.b first
    out = set(found)
    for target in found | parents:
        if target.split(".")[0] == "door_rl":
            out |= _transitive_top_level(target, seen)
    return out


@pytest.mark.parametrize("name", JAX_FREE)
def test_config_modules_import_no_jax(name):
    if name not in MODULES:
        pytest.skip(f"{name} does not exist yet")
    heavy = sorted(t for t in _transitive_top_level(name) if _within(t, JAX_LIKE))
    assert not heavy, f"{name} imports {heavy} when imported"


def test_every_module_docstring_names_its_layer():
    missing = [name for name, path in MODULES.items()
               if "Layer:" not in (ast.get_docstring(ast.parse(path.read_text())) or "")
               and not (path.name == "__init__.py" and path.parent == PACKAGE)]
    assert not missing, f"modules whose docstring does not say 'Layer: ...' (what they may import): {missing}"


def test_the_rules_catch_a_wrong_way_import(tmp_path):
    # The checker itself: an envs module importing a learner is refused.
    fake = tmp_path / "bad.py"
    fake.write_text("from door_rl.algos import ppo\nimport jax\n")
    found = _imports("door_rl.envs.bad", fake)
    layer = _layer("door_rl.envs.bad")
    assert "door_rl.algos.ppo" in found and not _within("door_rl.algos.ppo", ALLOWED[layer] | {layer})
