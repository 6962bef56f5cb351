"""Sweeps: a grid of learner configurations, each grid point one run of several vmapped seeds,
run one after another into one sweep directory, skipped when finished and resumed when not.

    from door_rl.training import sweep
    s = sweep.load_sweep("experiments/sweeps/pointreach_demo.toml")   # validates every point
    rows = sweep.run_sweep(s, "runs/pointreach_demo")                   # summary rows, one a point

A sweep file (TOML, read with the standard library's tomllib, or JSON with the same keys):

    name = "pointreach_demo"        # optional (default: the file's stem)
    description = "..."             # optional, free text
    seeds = 2                       # seeds per grid point (RunConfig.seeds, vmapped in one run)
    algo = "ppo"                    # only when the grid has no `algo`
    [base]                          # learner config fields every point shares
    env_name = "PointReach"
    [base.env_overrides]            # EnvConfig fields, as in a run's config
    episode_length = 8
    [run]                           # RunConfig fields (all but seeds)
    eval_episodes = 16
    [grid]                          # the cartesian product of these lists are the points
    algo = ["ppo", "improved_ppo"]
    learning_rate = [3e-4, 1e-3]
    [algo_fields.improved_ppo]      # optional: fields for the points of one algorithm only
    relabel_share = 0.5
    [algo_grid.improved_ppo]        # optional: lists for one algorithm's points only, their
    correction = ["none", "weighted"]  # product taken after [grid]'s (a control run once)

A point's learner config is `base`, then `algo_fields.<its algo>`, then its grid values (a later
one wins). `algo_grid.<algo>` multiplies only that algorithm's points (an improved-PPO variant
grid beside one PPO control, say); its keys follow [grid]'s in the points' names. `load_sweep` builds every point's config before anything runs, so a wrong key, an
unknown algorithm or field, an empty grid or a value a config refuses is one ValueError naming
it (a config's own message, prefixed with the grid point it came from).

A sweep directory holds a copy of the sweep file (`sweep.toml` or `sweep.json`), `points.json`
(every point's name, algorithm, grid values and run directory), `points/<name>/` (each a run
directory of `door_rl.training.loop`: config.json, metrics.csv, checkpoints, eval.json,
summary.json), and `summary.csv` / `summary.md` (a row per point: its grid values, seeds, eval
success mean, IQM with a 95 % bootstrap interval and per seed, final distance, env steps, wall
time). A point's name lists its grid values (`algo=ppo,learning_rate=0.001`), so the same
value always maps to the same directory and a grown grid reuses the points it already ran.

Points run one after another in this process (each on every device `devices` names: a point's
worlds are split over them, `door_rl.training.parallel`). Running different points on
different devices at once is done with the Ray backend (`backend="ray"`: one Ray task per point,
each asking for one GPU where the cluster has GPUs, else one CPU), not by a scheduler here. The
driver never initialises a jax backend (it reads and writes files only), so it holds no GPU.

Layer: training. Imports only the jax-free config modules at the top (a sweep file is checked
without loading jax, except for the env fields); `door_rl.training.loop` loads on first run.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import re
import time
import tomllib
from pathlib import Path
from typing import Callable, Iterable

from door_rl.algos import registry
from door_rl.algos.config import OnPolicyConfig
from door_rl.training.config import RunConfig
from door_rl.validation import check_int, read_json

TOP_LEVEL_KEYS = ("name", "description", "seeds", "algo", "base", "run", "grid", "algo_fields", "algo_grid")
POINTS_DIR = "points"
POINTS_FILE = "points.json"
SUMMARY_CSV = "summary.csv"
SUMMARY_MD = "summary.md"
_NAME_MAX = 180  # a point's directory name; longer ones end in a hash of the full name


# ----------------------------------------------------------------------------- the sweep file
@dataclasses.dataclass(frozen=True)
class Point:
    """One grid point: its name, algorithm, grid values and the configs of its run."""

    name: str
    algo: str
    values: dict  # this point's grid values (the `algo` among them when the grid has it)
    config: OnPolicyConfig
    run_config: RunConfig

    def run_dir(self, sweep_dir) -> Path:
        return Path(sweep_dir) / POINTS_DIR / self.name


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A validated sweep file: its points in grid order (the last grid key varies fastest)."""

    name: str
    path: Path
    text: str  # the file as read (copied into the sweep directory)
    seeds: int
    grid: dict  # key -> list of values, in the file's order
    points: tuple

    @property
    def algos(self) -> list[str]:
        return list(dict.fromkeys(p.algo for p in self.points))


def _read_file(path: Path) -> tuple[dict, str]:
    if not path.is_file():
        raise ValueError(f"sweep file {path}: no such file")
    text = path.read_text()
    if path.suffix == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"sweep file {path}: invalid TOML ({err})") from None
    elif path.suffix == ".json":
        data = read_json(path, "sweep file")
    else:
        raise ValueError(f"sweep file {path}: must end in .toml or .json")
    if not isinstance(data, dict):
        raise ValueError(f"sweep file {path}: must hold a table of keys, got {type(data).__name__}")
    return data, text


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ValueError(f"{where}: `{key}` must be a table of field = value, got {value!r}")
    return value


def _format_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "-".join(_format_value(x) for x in v)
    if isinstance(v, dict):
        return "+".join(f"{k}:{_format_value(x)}" for k, x in sorted(v.items()))
    return str(v)


def point_name(values: dict) -> str:
    """A grid point's directory name: `key=value,...` in the grid's order, filesystem-safe."""
    name = ",".join(f"{k}={_format_value(v)}" for k, v in values.items())
    name = re.sub(r"[^A-Za-z0-9._=,+-]", "_", name).lstrip(".") or "point"
    if len(name) > _NAME_MAX:
        import hashlib

        name = name[:_NAME_MAX - 17] + "~" + hashlib.sha256(name.encode()).hexdigest()[:16]
    return name


def _learner_fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def load_sweep(path) -> Sweep:
    """The sweep file at `path`, every grid point's configs built and checked (see the module
    docstring for the keys); a ValueError names the first wrong key or value."""
    path = Path(path)
    data, text = _read_file(path)
    where = f"sweep file {path}"
    unknown = sorted(set(data) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown top-level key(s) {unknown}; known: {list(TOP_LEVEL_KEYS)}")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: `name` must be a non-empty string, got {name!r}")
    if not isinstance(data.get("description", ""), str):
        raise ValueError(f"{where}: `description` must be a string")
    seeds = data.get("seeds", 1)
    try:
        check_int("seeds", seeds, 1, 4096)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    base, run, algo_fields, algo_grid = (_table(data, k, where) for k in ("base", "run", "algo_fields", "algo_grid"))

    # [run]: RunConfig's fields, the seeds taken from the top level
    if "seeds" in run:
        raise ValueError(f"{where}: `run.seeds`: set the seeds with the top-level `seeds` key")
    try:
        run_config = RunConfig.from_dict({**run, "seeds": seeds})
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: [run]: {err}") from None

    # [grid]
    if "grid" not in data:
        raise ValueError(f"{where}: no `grid` table (the lists of values whose product are the points)")
    grid = _table(data, "grid", where)
    if not grid:
        raise ValueError(f"{where}: `grid` is empty: give at least one key with a list of values")
    for key, values in grid.items():
        if not isinstance(values, list):
            raise ValueError(f"{where}: `grid.{key}` must be a list of values, got {values!r}")
        if not values:
            raise ValueError(f"{where}: `grid.{key}` is an empty list")

    # the algorithm(s)
    known_algos = registry.names()
    if "algo" in grid:
        if "algo" in data:
            raise ValueError(f"{where}: `algo` is given both at the top level and in the grid; keep one")
        algos, algo_key = grid["algo"], "grid.algo"
    elif "algo" in data:
        algos, algo_key = [data["algo"]], "algo"
    else:
        raise ValueError(f"{where}: no algorithm: set `algo = \"ppo\"` (one of {known_algos}) or `grid.algo`")
    for a in algos:
        if a not in known_algos:
            raise ValueError(f"{where}: `{algo_key}`: unknown algorithm {a!r}; known: {known_algos}")
    for a, fields in algo_fields.items():
        if a not in known_algos:
            raise ValueError(f"{where}: `algo_fields.{a}`: unknown algorithm {a!r}; known: {known_algos}")
        if not isinstance(fields, dict):
            raise ValueError(f"{where}: `algo_fields.{a}` must be a table of field = value, got {fields!r}")
    for a, lists in algo_grid.items():
        if a not in algos:
            raise ValueError(f"{where}: `algo_grid.{a}`: {a!r} is not one of this sweep's algorithms {algos}")
        if not isinstance(lists, dict) or not lists:
            raise ValueError(f"{where}: `algo_grid.{a}` must be a table of field = [values, ...]")
        for key, values in lists.items():
            if not isinstance(values, list) or not values:
                raise ValueError(f"{where}: `algo_grid.{a}.{key}` must be a non-empty list of values, got {values!r}")
            if key in grid or key == "algo":
                raise ValueError(f"{where}: `algo_grid.{a}.{key}` is also a [grid] key; keep one")
    for key in ("seeds", "seed"):
        if key in grid or any(key in lists for lists in algo_grid.values()):
            raise ValueError(f"{where}: `grid.{key}`: seeds are not a grid key (the top-level `seeds` are vmapped "
                             f"in every point; set `run.seed` for another base seed)")

    # every point, built
    from door_rl.training import env_spec  # the env fields' check (loads the environments)

    run_fields = {f.name for f in dataclasses.fields(RunConfig)}
    points, names = [], {}
    keys = list(grid)

    def combos():
        for combo in itertools.product(*(grid[k] for k in keys)):
            shared = dict(zip(keys, combo))
            own = algo_grid.get(shared.get("algo", algos[0]), {})
            for extra in itertools.product(*own.values()):
                yield shared | dict(zip(own, extra))

    for values in combos():
        algo = values.get("algo", algos[0])
        cls = registry.config_class(algo)
        known = _learner_fields(cls)
        sources = (("base", base), (f"algo_fields.{algo}", algo_fields.get(algo, {})),
                   ("grid", {k: v for k, v in values.items() if k != "algo"}))
        fields = {}
        for source, table in sources:
            for field, value in table.items():
                if field not in known:
                    hint = " (a RunConfig field: put it under [run])" if field in run_fields else ""
                    raise ValueError(f"{where}: `{source}.{field}`: {field!r} is not a field of {cls.__name__} "
                                     f"(algo {algo!r}){hint}; its fields: {sorted(known)}")
                fields[field] = value
        pname = point_name(values)
        try:
            config = cls.from_dict(fields)
            env_spec.check_config(config)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: grid point {pname}: {err}") from None
        if pname in names:
            raise ValueError(f"{where}: grid points {names[pname]} and {values} have the same name {pname!r} "
                             "(a repeated grid value?)")
        names[pname] = values
        points.append(Point(pname, algo, values, config, run_config))
    grid_all = dict(grid)  # every key a point may have, each with the values any algorithm gives it
    for lists in algo_grid.values():
        for k, v in lists.items():
            grid_all[k] = list(dict.fromkeys([*grid_all.get(k, []), *v]))
    return Sweep(name=name, path=path, text=text, seeds=seeds, grid=grid_all, points=tuple(points))


# ----------------------------------------------------------------------------- running
def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _point_state(point: Point, sweep_dir) -> str:
    """"done" (summary.json of a finished run of this config), "partial" (a run of this config
    begun: resume it) or "new"; a run of another config there is a ValueError."""
    from door_rl.io.checkpoint import CONFIG_FILE, SUMMARY_FILE
    from door_rl.training.run_dir import load_configs

    run_dir = point.run_dir(sweep_dir)
    if not (run_dir / CONFIG_FILE).is_file():
        return "new"
    if load_configs(run_dir) != (point.config, point.run_config):
        raise ValueError(f"{run_dir} holds a run of another configuration than grid point {point.name} (the sweep "
                         "file changed since?): remove that directory or run the sweep into another directory")
    summary = run_dir / SUMMARY_FILE
    if summary.is_file() and read_json(summary, "run summary").get("finished"):
        return "done"
    return "partial"


_PROGRESS = re.compile(r"([\d,]+) steps/seed.*?return\s+(\S+)\s+success\s+(\S+)")


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "--"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class _Progress:
    """The sweep's live line: points done / total, the current point's share and latest return,
    and an ETA from the mean time of the points run so far in this call."""

    def __init__(self, total: int, done: int, log: Callable[[str], None]):
        self.total, self.done, self.log = total, done, log
        self.point_times: list[float] = []
        self.t_point = time.perf_counter()

    def start(self, point: Point) -> None:
        self.point, self.t_point = point, time.perf_counter()
        self.total_steps = point.config.num_iterations * point.config.batch_size

    def finish(self, seconds: float | None = None) -> None:
        self.point_times.append(time.perf_counter() - self.t_point if seconds is None else seconds)
        self.done += 1

    def eta(self, frac: float, running: int = 1) -> float:
        left = self.total - self.done - running  # points after the running one(s)
        if self.point_times:
            mean = sum(self.point_times) / len(self.point_times)
            return max(mean - (time.perf_counter() - self.t_point), 0.0) * running + mean * left
        if frac > 0:
            per_point = (time.perf_counter() - self.t_point) / frac
            return per_point * (1 - frac) + per_point * left
        return math.nan

    def point_log(self, msg: str) -> None:
        """What a point's `training.train` logs: its progress lines become the sweep's line."""
        m = _PROGRESS.search(msg)
        if not m:
            self.log(f"  [{self.point.name}] {msg}")
            return
        steps = int(m.group(1).replace(",", ""))
        frac = min(steps / max(self.total_steps, 1), 1.0)
        self.log(f"sweep {self.done}/{self.total} points done | {self.point.name} {frac:4.0%} | "
                 f"return {m.group(2)} success {m.group(3)} | ETA {_duration(self.eta(frac))}")


def run_sweep(sweep, sweep_dir, log: Callable[[str], None] = print, devices=None, backend: str = "local",
              stop_after_points: int | None = None) -> list[dict]:
    """Runs every unfinished point of `sweep` (a `Sweep` or a sweep file's path) into
    `sweep_dir` and returns the summary rows (also written to summary.csv and summary.md).

    Finished points (a summary.json of the same config) are skipped; begun ones are resumed
    from their newest checkpoint; a point directory holding another config is an error before
    anything runs. `devices`: what `training.train` spreads each point's worlds over ("all", the
    default, or a number of devices). `backend`: "local" (points one after another in this
    process) or "ray" (one Ray task per point; `pip install "door_rl[ray]"`). `stop_after_points`:
    return after training this many points in this call (the rest run on the next call).
    """
    sweep = sweep if isinstance(sweep, Sweep) else load_sweep(sweep)
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if stop_after_points is not None:
        check_int("stop_after_points", stop_after_points, 0, 10**9)
    devices = "all" if devices is None else devices
    ray = _import_ray() if backend == "ray" else None  # a missing ray is said before anything is written
    out = Path(sweep_dir)
    states = {p.name: _point_state(p, out) for p in sweep.points}  # every mismatch found before anything runs
    (out / POINTS_DIR).mkdir(parents=True, exist_ok=True)
    copy = out / f"sweep{sweep.path.suffix}"
    if copy.is_file() and copy.read_text() != sweep.text:
        log(f"{copy} differs from {sweep.path}: replaced (points already run with unchanged configs are kept)")
    _write_text(copy, sweep.text)
    _write_text(out / POINTS_FILE, json.dumps(
        {"name": sweep.name, "source": str(sweep.path), "seeds": sweep.seeds, "grid": sweep.grid,
         "points": [{"name": p.name, "algo": p.algo, "values": p.values, "dir": f"{POINTS_DIR}/{p.name}"}
                    for p in sweep.points]}, indent=2))

    todo = [p for p in sweep.points if states[p.name] != "done"]
    done = len(sweep.points) - len(todo)
    log(f"sweep {sweep.name}: {len(sweep.points)} points x {sweep.seeds} seed(s) into {out}; {done} finished already, "
        f"{sum(states[p.name] == 'partial' for p in todo)} to resume, {sum(states[p.name] == 'new' for p in todo)} new")
    if stop_after_points is not None:
        todo = todo[:stop_after_points]
    progress = _Progress(len(sweep.points), done, log)
    if backend == "ray":
        _run_ray(ray, todo, states, out, progress, devices)
    else:
        from door_rl.training import loop

        for point in todo:
            progress.start(point)
            log(f"sweep {progress.done}/{progress.total} points done | {'resuming' if states[point.name] == 'partial' else 'starting'} "
                f"{point.name}")
            loop.train(point.config, point.run_config, point.run_dir(out), resume=states[point.name] == "partial",
                     log=progress.point_log, devices=devices)
            progress.finish()
            log(f"sweep {progress.done}/{progress.total} points done | finished {point.name} in "
                f"{_duration(progress.point_times[-1])} | ETA {_duration(progress.eta(0.0, running=0))}")
    rows = write_summary(out, sweep.points)
    left = sum(r["status"] != "finished" for r in rows)
    log(f"sweep {sweep.name}: {len(rows) - left}/{len(rows)} points finished; summary in {out / SUMMARY_MD}"
        + (f" ({left} left: run the sweep again to continue)" if left else ""))
    return rows


def _ray_point(algo: str, learner: dict, run: dict, run_dir: str, resume: bool, name: str, devices) -> float:
    """One grid point in a Ray task (configs passed as dicts; the worker imports door_rl)."""
    from door_rl.training import loop

    t0 = time.perf_counter()
    config = registry.config_class(algo).from_dict(learner)
    loop.train(config, RunConfig.from_dict(run), run_dir, resume=resume, log=lambda m: print(f"[{name}] {m}", flush=True),
             devices=devices)
    return time.perf_counter() - t0


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ValueError('the Ray backend needs ray, which is not installed: pip install "door_rl[ray]"') from None
    return ray


def _run_ray(ray, todo: list, states: dict, out: Path, progress: _Progress, devices) -> None:
    if not ray.is_initialized():
        ray.init()  # a local cluster (or RAY_ADDRESS's); call ray.init yourself to choose
    gpus = ray.cluster_resources().get("GPU", 0)
    task = ray.remote(num_gpus=1)(_ray_point) if gpus else ray.remote(num_cpus=1)(_ray_point)
    # A task's process keeps the cwd its node's Ray was started in, not the driver's: a relative
    # folder would put the point's run somewhere the driver never reads (its summary "not started").
    out = out.absolute()
    refs = {}
    for p in todo:
        ref = task.remote(p.algo, p.config.to_dict(), dataclasses.asdict(p.run_config), str(p.run_dir(out)),
                          states[p.name] == "partial", p.name, devices)
        refs[ref] = p
    progress.log(f"ray: {len(refs)} task(s), each asking for {'1 GPU' if gpus else '1 CPU'}")
    progress.t_point = time.perf_counter()
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1)
        point = refs.pop(ready[0])
        try:
            seconds = ray.get(ready[0])
        except Exception as err:  # ray's task error, re-raised naming the point
            raise RuntimeError(f"grid point {point.name} failed in its Ray task: {err}") from err
        progress.finish(seconds)
        progress.log(f"sweep {progress.done}/{progress.total} points done | finished {point.name} in "
                     f"{_duration(seconds)}")


# ----------------------------------------------------------------------------- summary
def point_row(sweep_dir, name: str, algo: str, values: dict, seeds: int) -> dict:
    """The summary row of one point (from its run directory's files)."""
    from door_rl.io.checkpoint import EVAL_FILE, METRICS_FILE, SUMMARY_FILE
    from door_rl.training.run_log import carried_wall_s, read_csv
    from door_rl.training.stats import iqm_ci

    run_dir = Path(sweep_dir) / POINTS_DIR / name
    row = {"point": name, "algo": algo, **{k: _format_value(v) for k, v in values.items() if k != "algo"},
           "seeds": seeds, "status": "not started"}
    nan = math.nan
    row.update(eval_success_mean=nan, eval_success_iqm=nan, eval_success_ci_lo=nan, eval_success_ci_hi=nan,
               eval_success_per_seed="", final_distance_mean_m=nan, final_distance_per_seed_m="",
               env_steps_per_seed=0, wall_s=nan, compile_s=nan)
    if (run_dir / METRICS_FILE).is_file():
        rows = read_csv(run_dir / METRICS_FILE)
        row["status"] = "unfinished"
        row["wall_s"] = round(carried_wall_s(r.get("wall_s", math.nan) for r in rows if r.get("seed") == 0), 2)
        row["env_steps_per_seed"] = int(max((r["env_steps"] for r in rows), default=0))
    elif run_dir.is_dir():
        row["status"] = "unfinished"
    summary = run_dir / SUMMARY_FILE
    if summary.is_file() and (run_dir / EVAL_FILE).is_file():
        s = read_json(summary, "run summary")
        if s.get("finished"):
            per_seed = read_json(run_dir / EVAL_FILE, "evaluation")["seeds"]
            success = [e["eval/success_rate"] for e in per_seed]
            distance = [e["eval/final_distance_mean_m"] for e in per_seed]
            m, lo, hi = iqm_ci(success)
            row.update(status="finished", eval_success_mean=sum(success) / len(success), eval_success_iqm=m,
                       eval_success_ci_lo=lo, eval_success_ci_hi=hi,
                       eval_success_per_seed=";".join(f"{v:.4g}" for v in success),
                       final_distance_mean_m=sum(distance) / len(distance),
                       final_distance_per_seed_m=";".join(f"{v:.4g}" for v in distance),
                       env_steps_per_seed=int(s["env_steps_per_seed"]), compile_s=round(s.get("compile_s", nan), 2))
    return row


def write_summary(sweep_dir, points: Iterable[Point] | None = None) -> list[dict]:
    """summary.csv and summary.md of a sweep directory (its points.json's points by default)."""
    out = Path(sweep_dir)
    if points is None:
        record = read_json(out / POINTS_FILE, "sweep points")
        specs = [(p["name"], p["algo"], p["values"], record["seeds"]) for p in record["points"]]
    else:
        specs = [(p.name, p.algo, p.values, p.run_config.seeds) for p in points]
    rows = [point_row(out, *spec) for spec in specs]
    fields = list(dict.fromkeys(k for r in rows for k in r))
    tmp = out / f".{SUMMARY_CSV}.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(out / SUMMARY_CSV)

    def cell(v):
        if isinstance(v, float):
            return "" if math.isnan(v) else f"{v:.4g}"
        return str(v)

    lines = [f"# Sweep {out.name}", "", f"{len(rows)} points; eval success IQM with its 95 % stratified bootstrap "
             "interval over seeds (`door_rl.training.stats`).", "",
             "| " + " | ".join(fields) + " |", "|" + "---|" * len(fields)]
    lines += ["| " + " | ".join(cell(r.get(k, "")) for k in fields) + " |" for r in rows]
    _write_text(out / SUMMARY_MD, "\n".join(lines) + "\n")
    return rows


__all__ = ["Point", "Sweep", "load_sweep", "run_sweep", "write_summary", "point_name", "point_row",
           "TOP_LEVEL_KEYS", "POINTS_DIR", "POINTS_FILE", "SUMMARY_CSV", "SUMMARY_MD"]
