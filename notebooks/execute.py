"""Executes notebooks and saves them with their outputs, a first cell saying where they ran.

    python notebooks/execute.py [NOTEBOOK ...] [--small] [--machine "this workplace's 2-core CPU"]

Each notebook runs in its own kernel from the notebooks/ folder; with --small under
DOOR_RL_SMALL=1 (its small mode). The first cell (markdown, tagged "run-record") is written or
replaced with the machine, the date and the mode. Images stay PNGs; one larger than
`LARGE_PNG_BYTES` (a grid of rendered photos) is stored with a 256-colour palette, which keeps the
notebook small enough for git at no visible cost. A notebook whose cell fails is not saved (the
error is printed). tests/test_notebooks.py checks
that every committed notebook carries outputs and none from a failing cell.
"""

from __future__ import annotations

import argparse
import base64
import io
import os
import sys
import time
import traceback
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

HERE = Path(__file__).resolve().parent
TAG = "run-record"
LARGE_PNG_BYTES = 150_000


def compress_images(nb) -> int:
    """Re-encodes each PNG output above LARGE_PNG_BYTES with a 256-colour palette where that is
    smaller; returns the bytes saved."""
    from PIL import Image

    saved = 0
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if "image/png" not in data:
                continue
            raw = base64.b64decode(data["image/png"])
            if len(raw) <= LARGE_PNG_BYTES:
                continue
            img = Image.open(io.BytesIO(raw)).convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT)
            buf = io.BytesIO()
            img.save(buf, format="PNG", optimize=True)
            if buf.tell() < len(raw):
                saved += len(raw) - buf.tell()
                data["image/png"] = base64.b64encode(buf.getvalue()).decode("ascii")
    return saved


def execute(path: Path, small: bool, machine: str) -> bool:
    nb = nbformat.read(path, as_version=4)
    nb.cells = [c for c in nb.cells if TAG not in c.get("metadata", {}).get("tags", [])]
    mode = "its small mode (DOOR_RL_SMALL=1)" if small else "full mode"
    record = nbformat.v4.new_markdown_cell(
        f"*Outputs below are from a run on {machine}, {time.strftime('%Y-%m-%d')}, in {mode} "
        f"(`python notebooks/execute.py {path.name}{' --small' if small else ''}`).*")
    record.metadata["tags"] = [TAG]
    nb.cells.insert(0, record)
    env_small = os.environ.pop("DOOR_RL_SMALL", None)
    if small:
        os.environ["DOOR_RL_SMALL"] = "1"
    t0 = time.perf_counter()
    try:
        NotebookClient(nb, timeout=3600, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}).execute()
    except Exception as err:  # noqa: BLE001 (any failing cell: report it, keep the committed file)
        print(f"{path.name}: FAILED ({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})")
        if not isinstance(err, CellExecutionError):  # not the notebook's own error: where it came from
            traceback.print_exc()
        return False
    finally:
        os.environ.pop("DOOR_RL_SMALL", None)
        if env_small is not None:
            os.environ["DOOR_RL_SMALL"] = env_small
    compress_images(nb)
    nbformat.write(nb, path)
    images = sum(1 for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {}))
    print(f"{path.name}: {time.perf_counter() - t0:.0f} s, {images} figure(s), {path.stat().st_size / 1e3:.0f} kB")
    return True


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("notebooks", nargs="*", help="default: every notebook here")
    p.add_argument("--small", action="store_true", help="run in small mode (DOOR_RL_SMALL=1)")
    p.add_argument("--machine", default="this workplace's 2-core CPU machine")
    a = p.parse_args(argv)
    paths = [Path(n) for n in a.notebooks] or sorted(HERE.glob("*.ipynb"))
    ok = [execute(p if p.is_absolute() else Path.cwd() / p, a.small, a.machine) for p in paths]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
