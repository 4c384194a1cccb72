"""Does the AP metric agree with physics? Evaluated grasps executed with a free-floating Panda hand.

    python benchmarks/physics_agreement.py [--scenes 20] [--per-bucket 80] [--seed 0] [--protocol panda]
        [--detectors oracle heuristic] [--single-object] [--approach 0.10] [--spawn-penetration 0.002]
        [--force-limit 20] [--out out.json] [--plot out.png]

1. *Pool*: on the first ``--scenes`` seen test scenes (:class:`envs.datasets.TestSet`, 4 views each),
   each detector (:func:`dyngrasp.detection.registry.make_detector`) predicts grasps per view and
   :func:`dyngrasp.evaluation.ap.eval_image` (``return_details=True``, ``--protocol``) scores the grasps
   it evaluates (after width clip, NMS and the top-50 cut): the smallest force-closure mu of
   {0.2, ..., 1.2}, or -1 for collision, empty or no force closure at 1.2. Grasps repeated across views
   (same world pose) are pooled once.
2. *Sample* (seeded, ``--seed``) ``--per-bucket`` grasps into each bucket mu in [0.2, 0.4], [0.6, 0.8],
   [1.0, 1.2] and -1, balanced over the detectors; the -1 bucket is split evenly into collision,
   empty (and not colliding) and force-closure failures (``no_fc``), reported separately (a kind with
   too few grasps is filled from the others).
3. *Execute* each with :mod:`envs.gripper_trial` (the open hand starts ``--approach`` 0.10 m back and
   moves in, or with ``--approach 0`` it appears at the grasp pose; close, lift 10 cm, shake +-45 degrees
   about the approach axis, hold 1 s) in the *whole scene* (every object of the test scene at its pose,
   the table; a colliding grasp meets its obstacle) or, with ``--single-object``, the target alone.
   An approach contact above ``--force-limit`` N (default 20, the Panda's collision reflex; ``0`` = off)
   fails the grasp as ``collision``, as does an overlap of the open hand with any body deeper than
   ``--spawn-penetration`` (2 mm) where it appears (see :mod:`envs.gripper_trial`).
4. Print per bucket: n, successes, physical success % and the Wilson 95 % interval, the trials held
   after the lift whatever the collision rule (``lifted``) and the failure reasons, also per -1 kind
   and detector, for every evaluator protocol (:data:`dyngrasp.evaluation.protocols.PROTOCOLS`) on the same
   trials. Write all trials to ``--out`` (JSON) and a bar plot to ``--plot`` (PNG). ``--rescore
   OLD.json`` re-tabulates earlier trials with the current evaluator instead of running new ones.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

BUCKETS = {"0.2-0.4": (0.2, 0.4), "0.6-0.8": (0.6, 0.8), "1.0-1.2": (1.0, 1.2), "-1": None}
FAIL_KINDS = ("collision", "empty", "no_fc")


def bucket_of(mu: float) -> str:
    for name, rng in BUCKETS.items():
        if rng is not None and rng[0] - 1e-6 <= mu <= rng[1] + 1e-6:
            return name
    return "-1"


def collect_pool(detectors: list[str], scenes: int, views: int, seed: int, progress: bool,
                 protocol: str = "panda") -> list[dict[str, Any]]:
    """Evaluated grasps (world frame) of the detectors on the seen test scenes, deduplicated per scene;
    scored with ``eval_image(..., protocol=protocol)``."""
    from tqdm import tqdm

    from dyngrasp.detection.registry import make_detector
    from dyngrasp.evaluation.ap import eval_image
    from dyngrasp.evaluation.runner import scene_frame
    from envs.datasets import TestSet

    ts = TestSet("seen", scenes=scenes, views=views)
    pool: list[dict[str, Any]] = []
    seen: set[tuple] = set()
    jobs = [(d, i) for i in range(scenes) for d in detectors]
    dets = {d: make_detector(d, seed=seed) for d in detectors}
    for d, i in tqdm(jobs, desc="score grasps", unit="scene", disable=not progress, file=sys.stderr,
                     dynamic_ncols=True):
        scene = ts[i]
        det = dets[d]
        for v in range(len(scene["T_world_cam"])):
            if hasattr(det, "set_scene"):
                det.set_scene({k: (str(n), np.asarray(T)) for k, (n, T) in
                               enumerate(zip(scene["object_catalogue"], scene["T_world_obj"]))})
            grasps = det.detect(scene_frame(scene, v))
            _, det_info = eval_image(grasps, scene, v, return_details=True, protocol=protocol)
            g = det_info["grasps"].transformed(scene["T_world_cam"][v], "world")
            for j in range(len(g)):
                key = (d, i, *np.round(g.translations[j], 3), *np.round(g.rotations[j].ravel(), 2),
                       round(float(g.widths[j]), 3), round(float(g.depths[j]), 3))
                if key in seen:
                    continue
                seen.add(key)
                mu = float(det_info["mu"][j])
                col, emp = bool(det_info["collision"][j]), bool(det_info["empty"][j])
                pool.append({"detector": d, "scene": i, "view": v, "rank": j, "confidence": float(g.scores[j]),
                             "object": int(det_info["object"][j]),
                             "object_name": str(scene["object_catalogue"][det_info["object"][j]]),
                             "t": g.translations[j].tolist(), "R": g.rotations[j].tolist(),
                             "width": float(g.widths[j]), "depth": float(g.depths[j]), "mu": mu,
                             "bucket": bucket_of(mu), "kind": _kind(mu, col, emp), "collision": col, "empty": emp})
    return pool


def _take(items: list[dict], n: int, rng: np.random.Generator, detectors: list[str]) -> list[dict]:
    """n items balanced over detectors (the shortfall of one filled from the others), seeded."""
    by = {d: [items[k] for k in rng.permutation(len(items)) if items[k]["detector"] == d] for d in detectors}
    out: list[dict] = []
    quota = {d: n // len(detectors) + (1 if k < n % len(detectors) else 0) for k, d in enumerate(detectors)}
    for d in detectors:
        out += by[d][:quota[d]]
    rest = [x for d in detectors for x in by[d][quota[d]:]]
    rest = [rest[k] for k in rng.permutation(len(rest))]
    out += rest[:max(0, n - len(out))]
    return out


def sample(pool: list[dict], per_bucket: int, seed: int, detectors: list[str]) -> list[dict]:
    rng = np.random.default_rng(seed)
    chosen: list[dict] = []
    for b in BUCKETS:
        items = [p for p in pool if p["bucket"] == b]
        if b != "-1":
            chosen += _take(items, per_bucket, rng, detectors)
            continue
        kinds = {k: [p for p in items if p["kind"] == k] for k in FAIL_KINDS}
        quota = {k: per_bucket // 3 + (1 if j < per_bucket % 3 else 0) for j, k in enumerate(FAIL_KINDS)}
        picked: list[dict] = []
        for k in FAIL_KINDS:
            picked += _take(kinds[k], quota[k], rng, detectors)
        ids = {id(p) for p in picked}
        left = [p for p in items if id(p) not in ids]
        picked += _take(left, per_bucket - len(picked), rng, detectors)
        chosen += picked
    return chosen


def execute(chosen: list[dict], single_object: bool, views: int, scenes: int, progress: bool, cfg=None,
            partial: str | None = None) -> None:
    """Run the trials in place (``c["trial"]``); every 20 trials the done ones go to ``partial`` (JSON)."""
    from tqdm import tqdm

    from envs.datasets import TestSet
    from envs.gripper_trial import GripperTrial

    ts = TestSet("seen", scenes=scenes, views=views)
    cache: dict[int, dict] = {}
    with GripperTrial(cfg) as trial:
        bar = tqdm(chosen, desc="execute", unit="grasp", disable=not progress, file=sys.stderr, dynamic_ncols=True)
        ok = 0
        for k, c in enumerate(bar):
            if c["scene"] not in cache:
                cache[c["scene"]] = ts[c["scene"]]
            scene = cache[c["scene"]]
            objs = list(zip([str(n) for n in scene["object_catalogue"]], scene["T_world_obj"]))
            target = c["object"]
            if single_object:
                objs, target = [objs[target]], 0
            t0 = time.perf_counter()
            r = trial.run(objs, target, np.array(c["t"]), np.array(c["R"]), c["width"], c["depth"])
            c["trial"] = r.to_dict()
            c["trial_s"] = time.perf_counter() - t0
            ok += r.success
            bar.set_postfix(success=f"{ok / (k + 1):.0%}")
            if partial and (k + 1) % 20 == 0:
                Path(partial).write_text(json.dumps(chosen[:k + 1]))


def summarize(chosen: list[dict], detectors: list[str], scoring: str | None = None) -> list[dict[str, Any]]:
    """Rows per bucket (and -1 kind, and detector): by the score the trials were sampled by (``None``)
    or by protocol ``scoring`` (the ``bucket_<scoring>`` fields of :func:`add_scores`)."""
    from dyngrasp.evaluation.stats import wilson_interval

    bk, kk = ("bucket", "kind") if scoring is None else (f"bucket_{scoring}", f"kind_{scoring}")

    def row(label: str, items: list[dict]) -> dict[str, Any]:
        n = len(items)
        k = sum(1 for c in items if c["trial"]["success"])
        lo, hi = wilson_interval(k, n)
        reasons = Counter(c["trial"]["reason"] for c in items if not c["trial"]["success"])
        lifted = sum(1 for c in items if c["trial"].get("lifted", c["trial"]["success"]))
        return {"bucket": label, "n": n, "successes": k, "success": k / n if n else None, "ci95": [lo, hi],
                "lifted": lifted, "failures": dict(reasons.most_common())}

    rows = []
    for b in BUCKETS:
        items = [c for c in chosen if c[bk] == b]
        rows.append(row(b, items))
        if b == "-1":
            for kind in FAIL_KINDS:
                rows.append(row(f"-1 {kind}", [c for c in items if c[kk] == kind]))
    for d in detectors:
        for b in BUCKETS:
            rows.append(row(f"{b} {d}", [c for c in chosen if c[bk] == b and c["detector"] == d]))
    return rows


def pool_weighted(rows: list[dict[str, Any]], pool_counts: dict[str, int]) -> dict[str, Any] | None:
    """The -1 bucket's physical success as the pool holds it: the per-kind rates (the sample is split
    evenly over the kinds) weighted by each kind's share of the pool's -1 grasps, with a normal-approximation
    95 % interval (stratified variance). None when a kind of the pool has no trial."""
    by = {r["bucket"]: r for r in rows}
    total = sum(pool_counts.get(f"-1 {k}", 0) for k in FAIL_KINDS)
    if not total:
        return None
    p, var = 0.0, 0.0
    for k in FAIL_KINDS:
        w = pool_counts.get(f"-1 {k}", 0) / total
        r = by[f"-1 {k}"]
        if w and not r["n"]:
            return None
        if w:
            p += w * r["success"]
            var += w * w * r["success"] * (1 - r["success"]) / r["n"]
    half = 1.96 * var ** 0.5
    return {"success": p, "ci95": [max(0.0, p - half), min(1.0, p + half)],
            "weights": {k: pool_counts.get(f"-1 {k}", 0) / total for k in FAIL_KINDS}}


def _kind(mu: float, collision: bool, empty: bool) -> str:
    return "" if mu > 0 else ("collision" if collision else "empty" if empty else "no_fc")


def add_scores(chosen: list[dict], scenes: int, views: int) -> None:
    """Score the trials' grasps with every protocol of the current evaluator (``grasp_scores``):
    ``mu_<protocol>``, ``bucket_<protocol>``, ``kind_<protocol>``."""
    from dyngrasp.evaluation.ap import grasp_scores
    from dyngrasp.evaluation.protocols import PROTOCOLS
    from dyngrasp.geometry import invert_transform
    from dyngrasp.grasps import GraspSet
    from envs.datasets import TestSet

    ts = TestSet("seen", scenes=scenes, views=views)
    for c in chosen:
        scene = ts[c["scene"]]
        g = GraspSet(np.array([c["t"]]), np.array([c["R"]]), np.array([c["width"]]), np.array([c["depth"]]),
                     np.array([c["confidence"]]), frame="world")
        g = g.transformed(invert_transform(scene["T_world_cam"][c["view"]]), "camera")
        for name in PROTOCOLS:
            sc = grasp_scores(g, scene, c["view"], protocol=name)
            mu = float(sc["mu"][0])
            c[f"mu_{name}"], c[f"bucket_{name}"] = mu, bucket_of(mu)
            c[f"kind_{name}"] = _kind(mu, bool(sc["collision"][0]), bool(sc["empty"][0]))


def print_table(rows: list[dict[str, Any]]) -> str:
    lines = ["| bucket | n | successes | physical success | Wilson 95 % CI | lifted (no collision rule) | failures |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if not r["n"]:
            lines.append(f"| {r['bucket']} | 0 | - | - | - | - | |")
            continue
        fails = ", ".join(f"{k} {v}" for k, v in r["failures"].items())
        lines.append(f"| {r['bucket']} | {r['n']} | {r['successes']} | {100 * r['success']:.1f} % | "
                     f"{100 * r['ci95'][0]:.1f}-{100 * r['ci95'][1]:.1f} % | {r.get('lifted', '-')} | {fails} |")
    text = "\n".join(lines)
    print(text)
    return text


def plot(series: list[tuple[str, list[dict[str, Any]]]], path: str) -> None:
    """Bars of physical success per bucket with Wilson 95 % intervals, one colour per (label, rows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(BUCKETS) + [f"-1 {k}" for k in FAIL_KINDS]
    colors = ("tab:blue", "tab:orange", "tab:green")
    fig, ax = plt.subplots(figsize=(8, 3.8))
    width = 0.8 / len(series)
    for j, (name, rs) in enumerate(series):
        by = {r["bucket"]: r for r in rs}
        xs, p, err = [], [], [[], []]
        for k, lab in enumerate(labels):
            r = by.get(lab)
            if not r or not r["n"]:
                continue
            x = k + (j - (len(series) - 1) / 2) * width
            xs.append(x)
            p.append(100 * r["success"])
            err[0].append(100 * (r["success"] - r["ci95"][0]))
            err[1].append(100 * (r["ci95"][1] - r["success"]))
            ax.text(x, 2, f"{r['n']}", ha="center", fontsize=7, color="white")
        ax.bar(xs, p, width=width, yerr=err, capsize=3, color=colors[j % len(colors)], label=name)
    ax.axhline(80, ls="--", c="k", lw=0.8)
    ax.axhline(20, ls=":", c="k", lw=0.8)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=20)
    ax.set_ylim(0, 118)
    ax.set_yticks(range(0, 101, 20))
    ax.set_xlabel("AP evaluator's force-closure mu of the grasp (bar labels: n)")
    ax.set_ylabel("physical success (%)")
    ax.set_title("Metric vs PyBullet: free-floating Panda (close, lift 10 cm, shake +-45 deg, hold 1 s;\n"
                 "a spawn overlap > limit or an approach contact above the collision-reflex force fails)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="upper center", ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=20, help="seen test scenes to draw grasps from")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--per-bucket", type=int, default=80)
    ap.add_argument("--detectors", nargs="+", default=["oracle", "heuristic"])
    ap.add_argument("--seed", type=int, default=0, help="sampling (and detector) seed")
    ap.add_argument("--single-object", action="store_true", help="execute on the target object alone")
    ap.add_argument("--out", default="physics_agreement.json")
    ap.add_argument("--plot", default=None, help="PNG bar plot (default: --out with .png)")
    ap.add_argument("--pool-cache", default=None,
                    help="JSON file for the scored pool: reused when its key (detectors, scenes, views, seed, "
                         "test-set fingerprint) matches, else written")
    ap.add_argument("--force-limit", type=float, default=20.0,
                    help="N: an approach contact above it fails the grasp as 'collision' (0 = off; default 20, "
                         "the Panda's collision reflex)")
    ap.add_argument("--approach", type=float, default=0.10,
                    help="m: the hand starts this far back along the approach axis and moves in (default 0.10; "
                         "0: it appears open at the grasp pose, the static test the labels make)")
    ap.add_argument("--spawn-penetration", type=float, default=0.002,
                    help="m: the open hand overlapping any body deeper than this where it appears fails the grasp "
                         "as 'collision' (PyBullet's collision shapes; default 0.002; <0 = off)")
    ap.add_argument("--protocol", default="panda-hull", choices=["panda-hull", "panda", "graspnet"],
                    help="the evaluator protocol the pool is scored and sampled by (default panda-hull, as eval-ap)")
    ap.add_argument("--physics-hz", type=float, default=None, help="override the trial's physics rate")
    ap.add_argument("--solver-iterations", type=int, default=None, help="override the trial's solver iterations")
    ap.add_argument("--rescore", default=None, metavar="JSON",
                    help="no new trials: re-tabulate the trials of an earlier --out file with the current "
                         "evaluator and write --out / --plot")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.rescore:
        return rescore(args)
    from envs.datasets import scene_fingerprint
    from envs.gripper_trial import TrialConfig

    tcfg = TrialConfig(approach_force_limit=args.force_limit if args.force_limit > 0 else None,
                       approach_distance=args.approach,
                       spawn_penetration_limit=args.spawn_penetration if args.spawn_penetration >= 0 else None)
    if args.physics_hz is not None:
        tcfg.physics_hz = args.physics_hz
    if args.solver_iterations is not None:
        tcfg.solver_iterations = args.solver_iterations
    trial_config = dict(tcfg.resolved().__dict__)  # resolved before the trials: a config error fails early
    t0 = time.perf_counter()
    progress = not args.no_progress
    key = {"detectors": args.detectors, "scenes": args.scenes, "views": args.views, "seed": args.seed,
           "testset": scene_fingerprint()}
    key["protocol"] = args.protocol
    pool = None
    if args.pool_cache and Path(args.pool_cache).exists():
        cached = json.loads(Path(args.pool_cache).read_text())
        if cached.get("key") == key:
            pool = cached["pool"]
            print(f"pool: loaded {args.pool_cache}", flush=True)
    if pool is None:
        pool = collect_pool(args.detectors, args.scenes, args.views, args.seed, progress, args.protocol)
        if args.pool_cache:
            Path(args.pool_cache).write_text(json.dumps({"key": key, "pool": pool}))
    counts = defaultdict(int)
    for p in pool:
        counts[(p["bucket"], p["kind"])] += 1
    print(f"pool: {len(pool)} evaluated grasps; " + ", ".join(f"{b}{' ' + k if k else ''}: {n}"
                                                           for (b, k), n in sorted(counts.items())), flush=True)
    t_pool = time.perf_counter() - t0
    chosen = sample(pool, args.per_bucket, args.seed, args.detectors)
    execute(chosen, args.single_object, args.views, args.scenes, progress, tcfg, partial=f"{args.out}.partial")
    mode = "single object" if args.single_object else "whole scene"
    print(f"\n{len(chosen)} grasps executed ({mode}) in {time.perf_counter() - t0 - t_pool:.0f} s "
          f"(pool {t_pool:.0f} s)")
    out = {"args": vars(args), "mode": mode, "testset": key["testset"], "trial_config": trial_config,
           "pool_counts": {f"{b} {k}".strip(): n for (b, k), n in counts.items()}, "trials": chosen,
           "wall_time_s": time.perf_counter() - t0}
    return report(out, args)


def report(out: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """Print and store the tables of ``out["trials"]`` by every protocol; plot them."""
    from dyngrasp.evaluation.protocols import PROTOCOLS

    chosen, detectors = out["trials"], out["args"]["detectors"]
    a = out["args"]
    add_scores(chosen, a["scenes"], a["views"])
    sampled = a.get("protocol")  # None: an output of the script before it had protocols
    out["tables"], series = {}, []
    for name in sorted(PROTOCOLS, key=lambda k: k != sampled):
        rows = summarize(chosen, detectors, name)
        how = "sampled by it" if name == sampled and "rescored_from" not in out else "same trials"
        print(f"\nBuckets by the AP evaluator's protocol {name!r} ({how}), {out['mode']}:\n")
        out["tables"][name] = {"rows": rows, "table": print_table(rows)}
        if name == sampled and out.get("pool_counts"):
            pw = pool_weighted(rows, out["pool_counts"])
            out["tables"][name]["minus1_pool_weighted"] = pw
            if pw:
                print("\n-1 bucket weighted by the pool's kinds (" + ", ".join(
                    f"{k} {100 * w:.1f} %" for k, w in pw["weights"].items()) + f"): {100 * pw['success']:.1f} % "
                      f"(95 % CI {100 * pw['ci95'][0]:.1f}-{100 * pw['ci95'][1]:.1f} %)")
        series.append((f"protocol {name!r} ({how})", rows))
        if name == sampled:
            out["tables"][name]["spawn_penetration_sensitivity"] = penetration_sensitivity(
                chosen, detectors, name, out.get("pool_counts"), out.get("trial_config", {}))
    Path(args.out).write_text(json.dumps(out, indent=1))
    plot(series, args.plot or str(Path(args.out).with_suffix(".png")))
    return out


SPAWN_LIMITS = (0.0, 0.001, 0.002, 0.003, 0.005, None)


def penetration_sensitivity(chosen: list[dict], detectors: list[str], scoring: str,
                            pool_counts: dict[str, int] | None, trial_config: dict[str, Any]) -> list[dict[str, Any]]:
    """The table's success rates had the spawn-overlap limit been each of :data:`SPAWN_LIMITS` (m; None:
    no limit), with the trials' other rules unchanged: a trial succeeds when its target was lifted, no
    approach contact broke the force limit, the approach did not push the target beyond the shift limit,
    and the hand's spawn overlap is within the limit. Printed; empty for trials from before the spawn check."""
    if not chosen or any("spawn_penetration" not in c["trial"] for c in chosen):
        return []
    flim, slim = trial_config.get("approach_force_limit"), trial_config.get("approach_shift_limit")
    out = []
    print("\nSpawn-overlap limit sensitivity (the same trials):")
    for lim in SPAWN_LIMITS:
        alt = []
        for c in chosen:
            tr = dict(c["trial"])
            pen = max(tr["spawn_penetration"].values(), default=0.0)
            blocked = flim is not None and max(tr["approach_force"].values(), default=0.0) > flim
            pushed = slim is not None and tr["target_shift"] > slim
            tr["success"] = bool(tr["lifted"] and not blocked and not pushed and (lim is None or pen <= lim))
            alt.append({**c, "trial": tr})
        rows = {r["bucket"]: r for r in summarize(alt, detectors, scoring)}
        pw = pool_weighted(list(rows.values()), pool_counts) if pool_counts else None
        rec = {"limit_m": lim, "0.2-0.4": rows["0.2-0.4"]["success"], "-1": rows["-1"]["success"],
               "-1_pool_weighted": pw["success"] if pw else None}
        out.append(rec)
        name = "none" if lim is None else f"{1000 * lim:g} mm"
        pct = {k: "-" if rec[k] is None else f"{100 * rec[k]:.1f} %" for k in ("0.2-0.4", "-1", "-1_pool_weighted")}
        print(f"  {name:>7}: mu 0.2-0.4 {pct['0.2-0.4']}, -1 as sampled {pct['-1']}"
              + (f", -1 pool-weighted {pct['-1_pool_weighted']}" if pw else ""))
    return out


def rescore(args: argparse.Namespace) -> dict[str, Any]:
    out = json.loads(Path(args.rescore).read_text())
    out["rescored_from"] = args.rescore
    return report(out, args)


if __name__ == "__main__":
    main()
