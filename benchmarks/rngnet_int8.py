"""AP and network time of RNGNet's inference backends and int8 recipes, on the validation scenes.

    python benchmarks/rngnet_int8.py [--scenes 10] [--patch-size 32] [--num-centers 256] [--top-k 10]
        [--variants onnx bf16 int8-stages int8-stages-stem int8-convs int8-all] [--out int8.json]

Each variant runs the same detector (the shipped checkpoint; ``--num-centers`` centres, top ``--top-k``) on the
first ``--scenes`` validation scenes (``TestSet("val")``: seen objects, never test scenes), alone and with
:class:`dyngrasp.detection.HandFilter`, under the AP evaluator's default protocol. ``onnx`` and ``bf16`` are the
detector's backends; ``int8-*`` are ONNX Runtime int8 models of :func:`dyngrasp.rngnet.quantize.quantize_network`
calibrated on the shipped calibration frames: ``stages`` (the residual stages' convolutions), ``stages-stem`` (and
the stem), ``convs`` (every convolution) and ``all`` (every operator: the ``onnx-int8`` backend until recipe version
4), ``all-percentile`` / ``all-entropy`` (its activation ranges from the 99.999th percentile or by entropy instead
of the extremes) and ``all-fp32-ends`` (all but the stem and the heads' matrix products; ``-stem`` and ``-heads``
keep one of them in fp32; ``all-fp32-heads`` is the ``onnx-int8`` backend's recipe). ``--no-hand``: without the
HandFilter rows. Prints AP / AP0.8 / AP0.4 and the median network time per frame; the times come from one process,
so compare them as ratios.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

RECIPES = {"int8-stages": {"parts": ("/stages.",), "all_ops": False},
           "int8-stages-stem": {"parts": ("/stages.", "/stem/"), "all_ops": False},
           "int8-convs": {"parts": ("",), "all_ops": False}, "int8-all": {"all_ops": True, "keep_fp32": ()},
           "int8-all-percentile": {"all_ops": True, "keep_fp32": (), "calibration": "percentile"},
           "int8-all-entropy": {"all_ops": True, "keep_fp32": (), "calibration": "entropy"},
           # every operator but the first convolution and / or the heads' matrix products (Gemm nodes)
           "int8-all-fp32-ends": {"all_ops": True, "keep_fp32": ("/stem/", "Gemm")},
           "int8-all-fp32-stem": {"all_ops": True, "keep_fp32": ("/stem/",)},
           "int8-all-fp32-heads": {"all_ops": True, "keep_fp32": ("Gemm",)}}  # the onnx-int8 backend since v4


class _Timed:
    """A detector wrapper that records the RNGNet network time of each frame."""

    name = "rngnet"

    def __init__(self, detector, rngnet) -> None:
        self.detector, self.rngnet, self.network_s = detector, rngnet, []

    def detect(self, frame, mask=None):
        g = self.detector.detect(frame, mask)
        self.network_s.append(self.rngnet.last_timing["network_s"])
        return g


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--patch-size", type=int, default=32)
    ap.add_argument("--num-centers", type=int, default=256)
    ap.add_argument("--top-k", type=int, default=10)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--variants", nargs="+", default=["onnx", "bf16", *RECIPES])
    ap.add_argument("--no-hand", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    from dyngrasp.app.scene_sources import CachedTestScenes
    from dyngrasp.detection import HandFilter
    from dyngrasp.evaluation.runner import eval_split
    from dyngrasp.rngnet.detector import RNGNetDetector
    from dyngrasp.rngnet.onnx_export import OUTPUTS, ort_session
    from dyngrasp.rngnet.quantize import calibration_frames, quantize_network

    rows = []
    for var in a.variants:
        backend = var if var in ("onnx", "bf16", "onnx-int8") else "onnx"
        det = RNGNetDetector(a.checkpoint, num_centers=a.num_centers, top_k=a.top_k, patch_size=a.patch_size,
                             backend=backend)
        if var in RECIPES:
            with tempfile.TemporaryDirectory() as tmp:
                path = quantize_network(det.net, det.patch_size, [det._calibration_patches(f) for f in
                                                                  calibration_frames()], Path(tmp) / "m.onnx",
                                        **RECIPES[var])
                sess = ort_session(path.read_bytes())

            def fwd(x: torch.Tensor, sess=sess) -> dict[str, torch.Tensor]:
                return {k: torch.from_numpy(v) for k, v in zip(OUTPUTS, sess.run(None, {"patches": x.numpy()}))}

            det._forward = fwd
        for hand in (False,) if a.no_hand else (False, True):
            timed = _Timed(HandFilter(det) if hand else det, det)
            r = eval_split(timed, "val", a.scenes, source=CachedTestScenes(), progress=False)
            net_s = timed.network_s
            row = {"variant": var + ("+hand" if hand else ""), "AP": r["AP"], "AP0.8": r["AP0.8"],
                   "AP0.4": r["AP0.4"], "network_ms": 1000 * float(np.median(net_s)), "images": r["images"]}
            rows.append(row)
            print(f"{row['variant']:>24}: AP {row['AP']:.2f}  AP0.8 {row['AP0.8']:.2f}  AP0.4 {row['AP0.4']:.2f}  "
                  f"network {row['network_ms']:.0f} ms/frame ({r['images']} images)", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps({"args": vars(a), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
