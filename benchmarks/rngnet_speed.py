"""Per-frame latency of RNGNetDetector on this CPU, split into patch extraction / network / decode + NMS.

    python benchmarks/rngnet_speed.py [--checkpoint panda,panda-kd,out/run/model.pt] [--repeats 15] [--threads 2]
        [--out speed.json] [--kernels on,off] [--center-mode heatmap --heatmap panda]

Frame: view 0 of seen test scene 0 (640 x 360). For S in (32, 64) and every backend of
``dyngrasp.rngnet.detector.BACKENDS``: median over ``--repeats`` runs (after 2 warm-up runs) with 48
centres, and the network's relative error against eager fp32 on the same patches. All rows are
measured in one process, so compare them as ratios. ``--threads`` sets torch's (and ONNX Runtime's) threads;
the NumPy stages are single-threaded. ``--kernels on,off`` measures the CPU stages both with the compiled loops of
``dyngrasp.kernels`` and with their NumPy references on the same detector, in alternating blocks (so a change of
load hits both alike); the default is the installed setting only. ``--checkpoint`` takes a comma list, measured one
after the other in this process (so the rows of two checkpoints compare as ratios); ``--center-mode`` (and
``--heatmap``) set how the centres are chosen, whose cost is part of the patches column.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import sys

import torch


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", default=None, help="comma list of model.pt paths or shipped names (default: the "
                                                       "default checkpoint)")
    p.add_argument("--center-mode", default="auto", help="auto | uniform | fps | heatmap")
    p.add_argument("--heatmap", default=None, help="center-mode heatmap: heatmap.pt or a shipped name")
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--sizes", default="32,64")
    p.add_argument("--backends", default=None, help="comma list (default: all)")
    p.add_argument("--kernels", default=None, help="comma list of on / off (default: as installed)")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    from dyngrasp import kernels
    from dyngrasp.evaluation.runner import scene_frame
    from dyngrasp.rngnet.detector import BACKENDS, RNGNetDetector
    from envs.datasets import TestSet

    frame = scene_frame(TestSet("seen", scenes=1)[0], 0)
    backends = a.backends.split(",") if a.backends else list(BACKENDS)
    rows = []
    for ckpt, size in [(c, int(s)) for c in (a.checkpoint.split(",") if a.checkpoint else [None])
                       for s in a.sizes.split(",")]:
        ref = None
        for b in backends:
            try:
                det = RNGNetDetector(ckpt, num_centers=48, patch_size=size, backend=b, threads=a.threads,
                                     center_mode=a.center_mode, heatmap=a.heatmap)
            except Exception as e:  # report a backend that cannot be built here and go on
                rows.append({"S": size, "backend": b, "error": f"{type(e).__name__}: {e}"})
                print(f"S={size} {b}: failed: {e}", file=sys.stderr)
                continue
            modes = a.kernels.split(",") if a.kernels else ["on" if kernels.ENABLED else "off"]
            if "on" in modes and importlib.util.find_spec("numba") is None:
                raise SystemExit("--kernels on needs numba: pip install 'dyngrasp[speed]'")
            times: dict[str, list] = {m: [] for m in modes}
            # blocks on, off, on, off, ... of repeats / 2 runs after 2 warm-ups each: a NumPy-path frame slows the
            # torch network of the frame after it (2x at S = 32, measured), so runs of one mode are not interleaved
            half = max(a.repeats // 2, 1)
            for m in modes * 2:
                kernels.ENABLED = m == "on"
                for r in range(2 + half):
                    det.detect(frame)
                    if r >= 2:
                        times[m].append(det.last_timing)
            # network error vs eager on identical patches
            from dyngrasp.rngnet.patches import gather_patches

            depth, _ = det.preprocess(frame)
            x = torch.from_numpy(gather_patches(frame.rgb, depth, frame.K, det.centres(frame), det.gripper.w_ref,
                                                size))
            out = det._forward(x)
            if ref is None:
                ref = out
            err = max(float((out[k] - ref[k]).abs().max() / (ref[k].abs().max() + 1e-6)) for k in out)
            for m in modes:
                med = {k: statistics.median(t[k] for t in times[m]) * 1000 for k in times[m][0]}
                total = statistics.median(sum(t.values()) for t in times[m]) * 1000
                row = {"checkpoint": ckpt or "default", "center_mode": a.center_mode, "S": size, "backend": b,
                       "kernels": m, "patches_ms": med["patches_s"],
                       "network_ms": med["network_s"], "decode_nms_ms": med["decode_s"], "total_ms": total,
                       "rel_err_vs_eager": err}
                rows.append(row)
                print(f"{ckpt or 'default':<14} S={size:<3} {b:<17} kernels {m:<3}  patches {row['patches_ms']:6.1f}  "
                      f"network {row['network_ms']:7.1f}  decode+nms {row['decode_nms_ms']:6.1f}  "
                      f"total {total:7.1f} ms  rel.err {err:.1e}", flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"threads": a.threads, "repeats": a.repeats, "center_mode": a.center_mode, "heatmap": a.heatmap,
                       "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
