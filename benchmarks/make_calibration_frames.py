"""Write the int8 calibration frames shipped with the checkpoint (``checkpoints/calibration_frames.npz``).

    python benchmarks/make_calibration_frames.py --data out/rngnet_data_panda [--images 8] [--out PATH]

Takes ``--images`` training images (seen objects, training cameras; never test scenes), evenly spread over the
dataset of ``dyngrasp data build``, and stores their RGB (uint8), depth (float16, m) and intrinsics.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="dataset folder of `dyngrasp data build`")
    ap.add_argument("--images", type=int, default=8)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "dyngrasp" / "rngnet" / "checkpoints"
                                         / "calibration_frames.npz"))
    a = ap.parse_args()
    files = sorted(Path(a.data).glob("shard_*.npz"))
    if not files:
        raise SystemExit(f"no shard_*.npz in {a.data}")
    picks = np.linspace(0, len(files) - 1, a.images).round().astype(int)
    rgb, depth, K = [], [], []
    for j, f in enumerate(files[k] for k in picks):
        with np.load(f) as d:
            i = j % len(d["K"])
            rgb.append(d["rgb"][i])
            depth.append(d["depth"][i].astype(np.float16))
            K.append(d["K"][i].astype(np.float32))
    np.savez_compressed(a.out, rgb=np.stack(rgb), depth=np.stack(depth), K=np.stack(K),
                        source=np.array([str(files[k].name) for k in picks]))
    print(f"wrote {a.out}: {len(rgb)} frames, {Path(a.out).stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
