"""The paper's five claims judged from the comparison's sweep directories and the Figure 17
protocol record, by the criteria of docs/paper_comparison.md (`door_rl.training.paper_claims`).

    python experiments/paper_claims.py --out docs/data/paper_comparison \
        [--regime1 SWEEP_DIR] [--trpo-long SWEEP_DIR] [--regime2 SWEEP_DIR] [--corrections SWEEP_DIR] \
        [--figure17 PROTOCOL_JSON]

Writes OUT/claims.json (every number) and OUT/claims.md (one line per claim and case with its
verdict). A sweep directory not given, or a point not yet finished, is reported as "not run".
A sweep directory whose points are packed in its `raw.tar.xz` (as docs/data/paper_comparison's
are) is read from an unpacked copy in a temporary folder.
"""

from __future__ import annotations

import argparse
import atexit
import json
import math
import shutil
import tarfile
import tempfile
from pathlib import Path

from door_rl.io import records
from door_rl.training import paper_claims as pc
from door_rl.validation import read_json

EVAL_KEYS = ("eval/action_change_sq_mean", "eval/joint_accel_sq_mean", "eval/final_distance_mean_m")
REGIME2_FRACTION = 0.4  # regime 2 reads claim 1 at 40 % of the run (800 of the paper's 2000 episodes)


def unpacked(sweep_dir: Path) -> Path:
    """`sweep_dir` itself, or where its points are packed in `raw.tar.xz` (docs/data/README.md),
    a copy of it with the archive unpacked, in a temporary folder."""
    archive = sweep_dir / "raw.tar.xz"
    if (sweep_dir / "points").is_dir() or not archive.is_file():
        return sweep_dir
    tmp = tempfile.mkdtemp(prefix="paper_claims_")
    atexit.register(shutil.rmtree, tmp, True)
    copy = Path(tmp) / sweep_dir.name
    shutil.copytree(sweep_dir, copy)
    with tarfile.open(archive, "r:xz") as t:
        t.extractall(copy, filter="data")
    return copy


def find_point(sweep_dir: Path, algo: str, **values) -> Path | None:
    """The run directory of the finished point of `algo` whose grid values include `values`."""
    record = read_json(sweep_dir / "points.json", "sweep points")
    for p in record["points"]:
        v = p["values"]
        flat = {**v, **(v.get("env_overrides") or {})}
        if p["algo"] == algo and all(flat.get(k) == want for k, want in values.items()):
            d = sweep_dir / p["dir"]
            return d if (d / "summary.json").is_file() else None
    return None


def fmt_ci(r: dict, scale: float = 1.0, digits: int = 3) -> str:
    lo, hi = r["ci"]
    f = (lambda x: "never" if math.isinf(x) else f"{x * scale:,.{digits}g}")
    return f"[{f(lo)}, {f(hi)}]"


def claim1(ref: Path, cand: Path, label: str, at=None, at_fraction=None, axes=("episodes",)) -> list[dict]:
    out = []
    rc, cc = pc.learning_curves(ref), pc.learning_curves(cand)
    for axis in axes:
        r = pc.episodes_to_match(rc, cc, at=at, at_fraction=at_fraction, x_axis=axis)
        lo, hi = r["ci"]
        if at is not None:
            verdict = "holds" if hi < at else "does not hold"
            if verdict == "holds":
                verdict += " (about 400)" if lo <= 400 <= hi else " (but not about 400)"
        else:
            verdict = "holds" if hi < r["at"] else "does not hold"
        reached = "never" if math.isinf(r["reached_at"]) else f"{r['reached_at']:,.0f}"
        out.append({"claim": 1, "case": f"{label}, {axis}", "result": r, "verdict": verdict,
                    "line": f"PPO's return at {axis} {r['at']:,.0f} = {r['reference_return']:.2f}; improved PPO reaches "
                            f"it at {reached} {fmt_ci(r, digits=4)}"})
    return out


def claim2(ref: Path, cand: Path, label: str) -> dict:
    r = pc.stable_band(pc.learning_curves(ref), pc.learning_curves(cand))
    return {"claim": 2, "case": label, "result": r, "verdict": pc.verdict_lower(r),
            "line": f"band (IQR over seeds of the last quarter's mean return): PPO {r['reference_band']:.3g}, "
                    f"improved {r['candidate_band']:.3g}; difference {r['difference']:.3g} {fmt_ci(r)}"}


def claim3(long_run: Path, label: str) -> dict:
    r = pc.trpo_converged(pc.learning_curves(long_run))
    lo, hi = r["ci"]
    verdict = "holds (not converged)" if hi < r["threshold"] else (
        "does not hold (converged)" if lo >= r["threshold"] else "not resolved (the interval spans 0.95)")
    return {"claim": 3, "case": label, "result": r, "verdict": verdict,
            "line": f"fraction of the way to the final return covered by episodes 1800–2000: {r['fraction']:.3f} "
                    f"{fmt_ci(r)} (start {r['start_return']:.2f}, window {r['window_return']:.2f}, "
                    f"final {r['final_return']:.2f})"}


def claim4(ref: Path, cand: Path, label: str) -> list[dict]:
    out = []
    for key in EVAL_KEYS:
        r = pc.eval_difference(ref, cand, key)
        out.append({"claim": 4, "case": f"{label}, {key}", "result": r, "verdict": pc.verdict_lower(r),
                    "line": f"IQM PPO {r['reference_iqm']:.4g}, improved {r['candidate_iqm']:.4g}; difference "
                            f"{r['difference']:.3g} {fmt_ci(r)}"})
    return out


def claim5(record: dict, names: dict) -> list[dict]:
    out = []
    imp = names["improved_ppo"]
    diffs = [pc.protocol_difference(record, imp, names[o]) for o in ("ppo", "trpo") if o in names]
    bands = {n: v for d in diffs for n, v in d["band_10_90_m"].items()}
    lowest = all(d["difference"] < 0 and d["ci"][1] < 0 for d in diffs)
    narrowest = bool(bands) and min(bands, key=bands.get) == imp
    verdict = "holds" if lowest and narrowest else "does not hold" + (
        "" if not lowest else " (closest, but not the narrowest band)")
    line = "; ".join(f"{d['reference']} {d['reference_mean_m'] * 100:.2f} cm vs improved {d['candidate_mean_m'] * 100:.2f} cm, "
                     f"difference {d['difference'] * 100:.2f} cm {fmt_ci(d, 100)}" for d in diffs)
    line += "; 10–90 % bands " + ", ".join(f"{n} {b * 100:.2f} cm" for n, b in bands.items())
    out.append({"claim": 5, "case": "stand-in robot, 18 targets x 50 trials", "result": diffs, "verdict": verdict,
                "line": line})
    return out


def guarded(fn, claim: int, case: str, *args, **kwargs) -> list[dict]:
    """The claim's rows, or one row saying why it could not be measured (say, curves too short)."""
    try:
        r = fn(*args, **kwargs)
    except ValueError as e:
        return [{"claim": claim, "case": case, "result": None, "verdict": "not measurable", "line": str(e)}]
    return r if isinstance(r, list) else [r]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--regime1"), p.add_argument("--trpo-long"), p.add_argument("--regime2")
    p.add_argument("--corrections"), p.add_argument("--figure17")
    a = p.parse_args(argv)
    rows, missing = [], []
    read = {}  # a sweep directory as given -> the directory its points are read from

    def need(d, algo, what, **values):
        if d and d not in read:
            read[d] = unpacked(Path(d))
        path = find_point(read[d], algo, **values) if d else None
        if path is None:
            missing.append(what)
        return path

    for sparse in (False, True):
        label = f"regime 1, {'sparse' if sparse else 'dense'} reward"
        ppo, imp = need(a.regime1, "ppo", f"{label}: PPO", sparse_reward=sparse), need(
            a.regime1, "improved_ppo", f"{label}: improved PPO", sparse_reward=sparse)
        if ppo and imp:
            rows += guarded(claim1, 1, label, ppo, imp, label, at=800.0)
            rows += guarded(claim2, 2, label, ppo, imp, label)
            rows += guarded(claim4, 4, label, ppo, imp, label)
        long_trpo = need(a.trpo_long, "trpo", f"{label}: TRPO, 4x long", sparse_reward=sparse)
        if long_trpo:
            rows += guarded(claim3, 3, label, long_trpo, label)
        else:
            # Not the criterion as written (its reference is the 4x longer run's last 10 %): the
            # same reading against the last 10 % of the 600 k-step run itself, marked provisional.
            trpo = find_point(read[a.regime1], "trpo", sparse_reward=sparse) if a.regime1 else None
            if trpo:
                for r in guarded(claim3, 3, label, trpo, f"{label}, provisional: reference the same run's last 10 %"):
                    r["verdict"] = f"provisional: {r['verdict']}"
                    rows.append(r)
    ppo2 = need(a.regime2, "ppo", "regime 2: PPO")
    imp2 = need(a.regime2, "improved_ppo", "regime 2: improved PPO")
    if ppo2 and imp2:
        rows += guarded(claim1, 1, "regime 2", ppo2, imp2, "regime 2", at_fraction=REGIME2_FRACTION,
                        axes=("env_steps", "wall_s"))
        rows += guarded(claim2, 2, "regime 2", ppo2, imp2, "regime 2")
        rows += guarded(claim4, 4, "regime 2", ppo2, imp2, "regime 2")
    if ppo2:
        for corr in ("none", "per_decision", "weighted"):
            c = need(a.corrections, "improved_ppo", f"corrections: {corr}", correction=corr)
            if c:
                label = f"regime 2, correction {corr} (30 M steps)"
                rows += guarded(claim1, 1, label, ppo2, c, label, at_fraction=REGIME2_FRACTION, axes=("env_steps",))
                rows += guarded(claim2, 2, label, ppo2, c, label)
                rows += guarded(claim4, 4, label, ppo2, c, label)
    if a.figure17:
        record = json.loads(Path(a.figure17).read_text())
        names = {v["algo"]: n for n, v in record["policies"].items()}
        if "improved_ppo" in names:
            rows += guarded(claim5, 5, "Figure 17", record, names)
        else:
            missing.append("Figure 17: improved PPO")
    else:
        missing.append("Figure 17")

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    sources = {k: v for k, v in vars(a).items() if k != "out" and v}
    date = records.today()
    records.write_json(out / "claims.json", {"date": date, "sources": sources, "claims": rows, "not_run": missing},
                       default=float)
    lines = [f"Claims judged on {date} from {', '.join(f'{k} = `{v}`' for k, v in sources.items())}", "",
             records.markdown_table(["claim", "case", "verdict", "numbers (95 % bootstrap intervals over seeds)"],
                                    [[r["claim"], r["case"], r["verdict"], r["line"]] for r in rows])]
    if missing:
        lines += ["", "Not run yet: " + "; ".join(missing) + "."]
    (out / "claims.md").write_text("\n".join(lines) + "\n")
    print((out / "claims.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
