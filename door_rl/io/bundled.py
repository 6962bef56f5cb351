"""The kept models that commands default to, found wherever the user stands.

`door-rl demo`, `door-rl eval trained/door_open_ppo` and the batched mission name kept models
by their repository path (`trained/door_open_ppo`, `trained/handle_detector`), which only
exists relative to the repository's root. `resolve` finds such a path elsewhere too: in the
installed package (the wheel ships the models the commands default to, `BUNDLED`, as
`door_rl/trained/NAME`, see pyproject.toml) or in the source tree door_rl runs from (an editable
install, a checkout on sys.path). A path that exists where it was given always wins, so a user's
own `trained/` folder is never shadowed.

Layer: io (imports nothing of door_rl).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["BUNDLED", "resolve", "search_roots"]

# The kept models a command or function defaults to; pyproject.toml ships exactly these.
BUNDLED = ("door_open_ppo", "door_reach_ppo", "handle_detector")

_PACKAGE = Path(__file__).resolve().parent.parent


def search_roots() -> list[Path]:
    """Where a relative `trained/...` path is looked for after the current directory: the
    installed package's copy, then the source tree's `trained/` (where they exist)."""
    roots = [_PACKAGE / "trained", _PACKAGE.parent / "trained"]
    return [r for r in roots if r.is_dir()]


def resolve(path) -> Path:
    """`path` itself where it exists (or is not a relative `trained/...` path); else the first
    `search_roots()` copy of it; else `path` unchanged, for the caller to report as missing."""
    p = Path(path)
    if p.exists() or p.is_absolute() or len(p.parts) < 2 or p.parts[0] != "trained":
        return p
    rest = Path(*p.parts[1:])
    for root in search_roots():
        if (root / rest).exists():
            return root / rest
    return p
