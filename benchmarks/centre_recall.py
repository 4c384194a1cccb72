"""How well each way of choosing RNGNet's patch centres covers the labels: the fraction of an image's labelled grasp
centres within ``--radius`` of one of its 48 patch centres, on the images the heatmap training held out (the last
``--images`` images of the dataset).

    python benchmarks/centre_recall.py --data out/rngnet_data_hull --heatmap out/heatmap/heatmap.pt [--images 50]

Modes: ``fps`` (farthest-point samples of the foreground, the detector's default without a mask), ``uniform``
(uniform over the valid pixels), ``heatmap peaks`` (the heat's peaks alone), ``heatmap`` (the peaks topped up with
foreground samples, as ``center_mode="heatmap"`` does) and ``fps x3 ranked by heat`` (144 foreground samples, the 48
hottest kept).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--heatmap", required=True)
    p.add_argument("--images", type=int, default=50)
    p.add_argument("--centres", type=int, default=48)
    p.add_argument("--radius", type=float, default=0.02, help="m")
    a = p.parse_args()
    import torch
    from scipy.spatial import cKDTree

    from dyngrasp.pointcloud import project
    from dyngrasp.rngnet.data import load_shards
    from dyngrasp.rngnet.heatmap import heatmap_input, load_heatmap, peak_centres
    from dyngrasp.rngnet.patches import foreground_centres, lift_pixels, uniform_centres

    torch.set_num_threads(1)
    d = load_shards(a.data)
    net, _ = load_heatmap(a.heatmap)
    s, n = net.cfg.stride, a.centres
    hits: dict[str, list[int]] = {}
    for i in range(len(d["K"]) - a.images, len(d["K"])):
        t = d["grasp_t"][d["grasp_image"] == i]
        if not len(t):
            continue
        depth, K = d["depth"][i].astype(np.float32), d["K"][i]
        with torch.no_grad():
            heat = torch.sigmoid(net(torch.from_numpy(heatmap_input(d["rgb"][i], depth, s))[None]))[0, 0].numpy()

        def rng(i: int = i) -> np.random.Generator:  # the same draws for every mode
            return np.random.default_rng(i)

        peaks = peak_centres(heat, depth, K, n, s, 0.015)
        fill = foreground_centres(depth, K, None, n - len(peaks), rng(), 0.06) if len(peaks) < n else peaks[:0]
        cand = foreground_centres(depth, K, None, 3 * n, rng(), 0.06)
        uv = project(cand, K)
        hot = heat[np.clip((uv[:, 1] // s).astype(int), 0, heat.shape[0] - 1),
                   np.clip((uv[:, 0] // s).astype(int), 0, heat.shape[1] - 1)]
        modes = {"fps": foreground_centres(depth, K, None, n, rng(), 0.06),
                 "uniform": lift_pixels(depth, K, uniform_centres(depth, None, n, rng())),
                 "heatmap peaks": peaks, "heatmap": np.concatenate([peaks, fill]),
                 "fps x3 ranked by heat": cand[np.argsort(-hot)[:n]]}
        for k, c in modes.items():
            h = hits.setdefault(k, [0, 0, 0])
            if len(c):
                dist, _ = cKDTree(c).query(t)
                h[0] += int((dist <= a.radius).sum())
            h[1] += len(t)
            h[2] += len(c)
    images = a.images
    print(f"label recall within {100 * a.radius:.0f} cm of {n} centres, {images} held-out images of {a.data}")
    for k, (h, tot, cs) in hits.items():
        print(f"  {k:<24} {100 * h / tot:5.1f} %   ({cs / images:.1f} centres per image)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
