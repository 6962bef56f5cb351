"""The package's layers, read from the code with `ast`: every import of a door_rl module (at the
top of a file or inside a function) must run down the layers, never up or sideways; no module
takes another's private names; no two modules import each other, however indirectly; the config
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
    "door_rl.io": set(),
    "door_rl.robot": {"door_rl.validation"},
    "door_rl.expert": {"door_rl.robot", "door_rl.validation"},
    # The stand-in robot (sim.standin) speaks the runner's driver protocol (door_rl.deploy.robot).
    "door_rl.sim": {"door_rl.deploy", "door_rl.expert", "door_rl.robot", "door_rl.validation"},
    "door_rl.envs": {"door_rl.expert", "door_rl.robot", "door_rl.validation"},
    "door_rl.algos": {"door_rl.validation"},
    # training.video_eval renders MJX rollouts with the CPU scene's renderer (door_rl.sim.video).
    "door_rl.training": {"door_rl.algos", "door_rl.deploy", "door_rl.io", "door_rl.envs", "door_rl.expert", "door_rl.robot",
                         "door_rl.sim", "door_rl.validation"},
    # The detector's training keeps its checkpoints with the atomic writer below every layer (door_rl.io).
    "door_rl.perception": {"door_rl.io", "door_rl.robot", "door_rl.validation"},
    # The robot runner: the exported files and numpy, never the training stack.
    "door_rl.deploy": {"door_rl.validation"},
    # The whole door opening: perception, the runner and the kept policies together, and its
    # trials on the stand-in robot (door_rl.sim).
    "door_rl.mission": {"door_rl.deploy", "door_rl.expert", "door_rl.io", "door_rl.perception", "door_rl.robot", "door_rl.sim",
                        "door_rl.validation"},
    # The same sequence batched in MJX: the kept policy's env and its policy functions (training.kept).
    "door_rl.mission.batched": {"door_rl.deploy", "door_rl.envs", "door_rl.io", "door_rl.mission", "door_rl.perception",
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
            # `from door_rl.io import checkpoint` imports the module door_rl.io.checkpoint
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


def _private_uses(name: str, path: Path) -> list[str]:
    """Another door_rl module's private names that `name` uses: imported from it (`from m import
    _f`) or read off it (`m._f` with m an imported door_rl module)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    bound, found = {}, []  # local name -> the door_rl module it is
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            if base.split(".")[0] != "door_rl":
                continue
            for a in node.names:
                if f"{base}.{a.name}" in MODULES:
                    bound[a.asname or a.name] = f"{base}.{a.name}"
                elif a.name.startswith("_") and not a.name.startswith("__") and base != name:
                    found.append(f"line {node.lineno}: from {base} import {a.name}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "door_rl" and a.asname:
                    bound[a.asname] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                and isinstance(node.value, ast.Name) and bound.get(node.value.id, name) != name):
            found.append(f"line {node.lineno}: {node.value.id}.{node.attr} ({bound[node.value.id]})")
    return found


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_takes_another_modules_private_names(name):
    found = _private_uses(name, MODULES[name])
    assert not found, f"{name} uses private names of other modules (make them public or move them): {found}"


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles_between_modules():
    # Imports inside functions count too: a lazy import back is still a circle a reader has to
    # follow (training.kept and training.loop were one until the run folder got its own module).
    graph = {n: {t for t in _imports(n, p) if t in MODULES and t != n} for n, p in MODULES.items()}
    assert not _cycles(graph), f"modules that import each other: {_cycles(graph)}"


def test_the_rules_catch_a_private_import_and_a_cycle(tmp_path):
    fake = tmp_path / "bad.py"
    fake.write_text("from door_rl.training.run_dir import _jsonable\nfrom door_rl.sim import video\nvideo._x\n")
    assert len(_private_uses("door_rl.training.bad", fake)) == 2
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


TRACKED_TREE_LIMIT_BYTES = 15_000_000  # every GPU call carries the whole tree within 64 MiB


def test_the_tracked_tree_stays_small():
    """Kept models, records and figures are sized so that a clone is quick and the tree travels
    to a GPU machine in one call: the tracked files add up to at most 15 MB (trained/README.md and
    docs/data/README.md say what was archived or packed to keep it so)."""
    import shutil
    import subprocess

    root = Path(__file__).resolve().parent.parent
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
    paths = [root / p for p in listed.decode().split("\0") if p]
    sizes = {p: p.stat().st_size for p in paths if p.is_file()}
    total = sum(sizes.values())
    largest = sorted(sizes.items(), key=lambda kv: -kv[1])[:5]
    assert total <= TRACKED_TREE_LIMIT_BYTES, (
        f"the tracked tree is {total / 1e6:.2f} MB, over {TRACKED_TREE_LIMIT_BYTES / 1e6:.0f} MB; largest: "
        + ", ".join(f"{p.relative_to(root)} ({s / 1e6:.2f} MB)" for p, s in largest))
