"""The paper's five claims judged from the comparison's sweep directories and the Figure 17
protocol record, by the criteria of docs/paper_comparison.md (`door_rl.training.paper_claims`).

    python experiments/paper_claims.py --out docs/data/paper_comparison \
        [--regime1 SWEEP_DIR] [--trpo-long SWEEP_DIR] [--regime2 SWEEP_DIR] [--corrections SWEEP_DIR] \
        [--figure17 PROTOCOL_JSON]

Writes OUT/claims.json (every number) and OUT/claims.md (one line per claim and case with its
verdict). Every row names its reading (`reading`: the quantity measured and how it is aggregated)
and its `role`: "verdict", or "secondary" for claim 2's between-seed band, which is reported next
to the within-run range that decides claim 2. A sweep directory not given, or a point not yet
finished, is reported as "not run".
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

# What each claim's verdict reads: the quantity and its aggregate (claim 1's names its axis and mark).
READINGS = {
    1: "where improved PPO's IQM training return first reaches PPO's IQM return at the mark; "
       "bootstrap over seeds; three-way against the mark",
    2: "within-run range (max − min) of training return over the chunks in the last quarter of each seed's "
       "episodes, per seed; IQM over seeds, improved − PPO",
    3: "fraction of the way from the first 100 episodes' return to the last 10 %'s covered by episodes "
       "1800–2000 (IQM over seeds of per-seed means); three-way against 0.95",
    4: "evaluation metric per seed (eval.json); IQM over seeds, improved − PPO",
    5: "mean final distance over all trials, improved − each other learner (trials resampled within targets); "
       "10–90 % band of all trials",
}
BAND_READING = ("between-seed band: interquartile range over seeds of each seed's mean training return over the "
                "last quarter of its episodes, improved − PPO (secondary reading, not the verdict)")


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


def row(claim: int, case: str, result, verdict: str, line: str, reading: str | None = None,
        role: str = "verdict") -> dict:
    """One row of claims.json: `verdict_text` repeats the verdict with the claim's reading, so that
    a verdict quoted alone still says what was measured."""
    reading = reading or READINGS[claim]
    return {"claim": claim, "case": case, "role": role, "reading": reading, "result": result, "verdict": verdict,
            "verdict_text": f"claim {claim} ({reading}): {verdict}", "line": line}


def claim1(ref: Path, cand: Path, label: str, at=None, at_fraction=None, axes=("episodes",)) -> list[dict]:
    out = []
    rc, cc = pc.learning_curves(ref), pc.learning_curves(cand)
    for axis in axes:
        r = pc.episodes_to_match(rc, cc, at=at, at_fraction=at_fraction, x_axis=axis)
        # The paper's "about 400" is in episodes; regime 2's marks are a fraction of its run.
        verdict = pc.match_verdict(r, about=400 if at is not None else None)
        mark = f"{axis} = {r['at']:,.0f}"
        reading = (f"{axis} at which improved PPO's IQM training return first reaches PPO's IQM return at {mark}; "
                   f"bootstrap over seeds; three-way against {mark}")
        reached = "never" if math.isinf(r["reached_at"]) else f"{r['reached_at']:,.0f}"
        out.append(row(1, f"{label}, {axis}", r, verdict, reading=reading,
                       line=f"PPO's return at {axis} {r['at']:,.0f} = {r['reference_return']:.2f}; improved PPO reaches "
                            f"it at {reached} {fmt_ci(r, digits=4)}"))
    return out


def claim2_within(rc: list, cc: list, label: str) -> dict:
    r = pc.stable_fluctuation(rc, cc)

    # A range grows with the number of chunks it spans, so each learner's count is shown.
    def chunks(who):
        n = r["rows_per_seed"][who]
        return f"{min(n)}" if min(n) == max(n) else f"{min(n)}–{max(n)}"

    return row(2, label, r, pc.verdict_lower(r),
               line=f"within-run range (max − min over the last quarter's chunks), IQM over seeds: "
                    f"PPO {r['reference_iqm']:.3g} ({chunks('reference')} chunks per seed), improved "
                    f"{r['candidate_iqm']:.3g} ({chunks('candidate')}); difference {r['difference']:.3g} {fmt_ci(r)}")


def claim2_between(rc: list, cc: list, label: str) -> dict:
    r = pc.stable_band(rc, cc)
    return row(2, f"{label}, between-seed band", r, f"secondary reading: {pc.verdict_lower(r)}", reading=BAND_READING,
               role="secondary",
               line=f"band (IQR over seeds of the last quarter's mean return): PPO {r['reference_band']:.3g}, "
                    f"improved {r['candidate_band']:.3g}; difference {r['difference']:.3g} {fmt_ci(r)}")


def claim2(ref: Path, cand: Path, label: str) -> list[dict]:
    """Claim 2's verdict row (within-run range) and its secondary row (between-seed band), each
    guarded on its own so that one that cannot be measured does not hide the other."""
    rc, cc = pc.learning_curves(ref), pc.learning_curves(cand)
    return (guarded(claim2_within, 2, label, rc, cc, label)
            + guarded(claim2_between, 2, f"{label}, between-seed band", rc, cc, label,
                      reading=BAND_READING, role="secondary"))


def claim3(long_run: Path, label: str) -> dict:
    r = pc.trpo_converged(pc.learning_curves(long_run))
    # The claim is "not converged", i.e. the fraction lies below the threshold: the same rule as
    # the other claims, with the threshold as its mark.
    verdict = pc.verdict_lower(r, "fraction", mark=r["threshold"])
    verdict = {"holds": "holds (not converged)",
               "does not hold (the opposite holds)": "does not hold (converged)"}.get(verdict, verdict)
    return row(3, label, r, verdict,
               line=f"fraction of the way to the final return covered by episodes 1800–2000: {r['fraction']:.3f} "
                    f"{fmt_ci(r)} (start {r['start_return']:.2f}, window {r['window_return']:.2f}, "
                    f"final {r['final_return']:.2f})")


def claim4(ref: Path, cand: Path, label: str) -> list[dict]:
    out = []
    for key in EVAL_KEYS:
        r = pc.eval_difference(ref, cand, key)
        out.append(row(4, f"{label}, {key}", r, pc.verdict_lower(r),
                       reading=f"{key} per seed (eval.json); IQM over seeds, improved − PPO",
                       line=f"IQM PPO {r['reference_iqm']:.4g}, improved {r['candidate_iqm']:.4g}; difference "
                            f"{r['difference']:.3g} {fmt_ci(r)}"))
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
    out.append(row(5, "stand-in robot, 18 targets x 50 trials", diffs, verdict, line))
    return out


def guarded(fn, claim: int, case: str, *args, reading: str | None = None, role: str = "verdict", **kwargs) -> list[dict]:
    """The claim's rows, or one row saying why it could not be measured (say, curves too short)."""
    try:
        r = fn(*args, **kwargs)
    except ValueError as e:
        return [row(claim, case, None, "not measurable", str(e), reading=reading, role=role)]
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
             records.markdown_table(["claim", "case", "reading (quantity; aggregate)", "verdict",
                                     "numbers (95 % bootstrap intervals over seeds)"],
                                    [[r["claim"], r["case"], r["reading"], r["verdict"], r["line"]] for r in rows])]
    if missing:
        lines += ["", "Not run yet: " + "; ".join(missing) + "."]
    (out / "claims.md").write_text("\n".join(lines) + "\n")
    print((out / "claims.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
