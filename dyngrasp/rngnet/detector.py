"""``RNGNetDetector``: the GraspDetector of the seed paper on one RGB-D frame.

Pipeline: patch centres (uniform in a workspace mask, farthest-point samples of the foreground, or given
by the caller) -> depth-adaptive NGS patches -> RNGNet -> top-k anchor cells per patch -> optional
model-free collision check against the observed cloud -> grasp NMS. Camera frame, OpenCV-style, metres.
"""

from __future__ import annotations

import dataclasses
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..geometry import RGBDFrame, depth_no_reading
from ..grasps import GraspSet
from ..grippers import PANDA, GripperSpec
from ..pointcloud import voxel_cloud
from .decode import collision_free, decode
from .model import CHECKPOINT_FORMAT, ModelConfig, RNGNet
from .onnx_export import OUTPUTS, FlatRNGNet, export_onnx, ort_session
from .patches import (
    denoise_depth,
    estimate_depth_noise,
    foreground_centres,
    gather_patches,
    lift_pixels,
    residual_noise,
    uniform_centres,
)

__all__ = ["RNGNetDetector", "default_checkpoint", "load_checkpoint", "CheckpointError", "make_forward", "BACKENDS",
           "SHIPPED_CHECKPOINTS", "RETIRED_CHECKPOINTS", "DEFAULT_CHECKPOINT", "INT8_BY_DEFAULT"]

CENTER_MODES = ("auto", "uniform", "fps", "heatmap")
BACKENDS = ("eager", "channels-last", "bf16", "torchscript", "torchscript-bf16", "onnx", "onnx-int8")
def make_forward(net: RNGNet, backend: str, patch_size: int = 32, make_patches=None):
    """A function patches (N, 6, S, S) -> the decoder's outputs (float32 dict), for one inference backend:
    ``eager`` (fp32), ``channels-last`` (fp32, NHWC), ``bf16`` (channels-last, bfloat16 autocast),
    ``torchscript`` / ``torchscript-bf16`` (traced and frozen), ``onnx`` (ONNX Runtime, fp32, torch's thread count,
    no spinning), ``onnx-int8`` (ONNX Runtime, the int8 model of :mod:`dyngrasp.rngnet.quantize`, built and cached
    on first use from the calibration frames cut by ``make_patches(frame) -> (N, 6, S, S)``)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    net = net.eval()
    flat = FlatRNGNet(net).eval()
    example = torch.zeros(8, 6, patch_size, patch_size)
    if backend in ("onnx", "onnx-int8"):
        try:
            import onnxruntime  # noqa: F401
        except ImportError as e:
            raise ValueError(f"backend {backend!r} needs onnxruntime: pip install 'dyngrasp[speed]'") from e
        if backend == "onnx-int8":
            from .quantize import int8_model_path

            if make_patches is None:
                raise ValueError("backend 'onnx-int8' needs make_patches (RNGNetDetector passes its own)")
            model = int8_model_path(net, patch_size, make_patches).read_bytes()
        else:
            model = export_onnx(net, patch_size)
        sess = ort_session(model)

        def fwd_onnx(x: torch.Tensor) -> dict[str, torch.Tensor]:
            res = sess.run(None, {"patches": x.numpy()})
            return {k: torch.from_numpy(v) for k, v in zip(OUTPUTS, res)}

        return fwd_onnx
    bf16 = backend in ("bf16", "torchscript-bf16")
    cl = backend != "eager"
    module: torch.nn.Module = flat.to(memory_format=torch.channels_last) if cl else flat
    if backend.startswith("torchscript"):
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            ex = example.contiguous(memory_format=torch.channels_last)
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                module = torch.jit.freeze(torch.jit.trace(module, ex, check_trace=False))
            module(ex)

    def fwd(x: torch.Tensor) -> dict[str, torch.Tensor]:
        if cl:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            res = module(x)
        return {k: v.float() for k, v in zip(OUTPUTS, res)}

    return fwd


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or does not match the network."""


#: the checkpoints shipped with the package, by name (see their JSON cards beside them)
SHIPPED_CHECKPOINTS = {"panda": "rngnet_panda.pt", "panda-fast-64": "rngnet_panda_fast64.pt",
                       "panda-kd": "rngnet_panda_kd.pt"}
#: the checkpoint a detector loads when none is named: within 1 AP of ``panda`` on every test split in its auto
#: backend (int8) and 21.8 ms a frame against panda's 50.9 (rngnet.md, rngnet-speed.md, 2026-12-18)
DEFAULT_CHECKPOINT = "panda-kd"
#: names once shipped, and the checkpoint that replaced each (docs/benchmarks/history.md, 2026-12-18)
RETIRED_CHECKPOINTS = {"panda-fast": "panda-kd"}
#: shipped checkpoints whose ``backend="auto"`` is int8 ONNX at their trained patch size: the fastest backend, and
#: measured accurate (rngnet.md, int8 recipe 4, seen / similar / novel: panda-kd +0.62 / +0.18 / -0.12 AP against its
#: fp32; panda-fast-64 79.50 / 80.45 / 80.60, against 79.97 / 80.26 / 81.13 in recipe 3, which was -0.86 / -0.28 /
#: +0.21 against its fp32 on the scenes before the shape families). An earlier half-width checkpoint lost 0.4-1.4 AP
#: in int8, and the current ``panda`` was not measured in it, so it stays fp32.
INT8_BY_DEFAULT = ("panda-fast-64", "panda-kd")


def default_checkpoint(name: str = DEFAULT_CHECKPOINT) -> Path:
    """A checkpoint shipped with the package (trained on the seen objects, Panda w_ref 0.06 m): ``panda-kd`` (the
    default, :data:`DEFAULT_CHECKPOINT`: ``panda`` distilled into the quarter-width network), ``panda`` (the
    half-width teacher: 0.10 and 0.70 AP higher on similar and novel, 0.24 lower on seen, about 2.3x slower) or
    ``panda-fast-64`` (a quarter-width network fine-tuned at S = 64; the others were trained at S = 32, and those
    measured at 64 lost most of their AP there). A retired name (:data:`RETIRED_CHECKPOINTS`) is refused with the
    name of its replacement."""
    if name in RETIRED_CHECKPOINTS:
        raise CheckpointError(f"the shipped RNGNet checkpoint {name!r} was retired on 2026-12-18: use "
                              f"{RETIRED_CHECKPOINTS[name]!r} (the same network and speed, 1.2-2.9 AP higher; "
                              "docs/benchmarks/history.md)")
    if name not in SHIPPED_CHECKPOINTS:
        raise CheckpointError(f"no shipped RNGNet checkpoint named {name!r}; shipped: {', '.join(SHIPPED_CHECKPOINTS)}")
    return Path(str(resources.files("dyngrasp.rngnet") / "checkpoints" / SHIPPED_CHECKPOINTS[name]))


def _shipped_name(path: str | Path | None) -> bool:
    """Whether ``path`` names a shipped (or retired) checkpoint rather than a file: None or one of the names."""
    return path is None or (isinstance(path, str) and (path in SHIPPED_CHECKPOINTS or path in RETIRED_CHECKPOINTS))


def _checkpoint_path(path: str | Path | None) -> Path:
    return default_checkpoint(path or DEFAULT_CHECKPOINT) if _shipped_name(path) else Path(path)


def load_checkpoint(path: str | Path | None = None) -> tuple[RNGNet, dict[str, Any]]:
    """Network (eval mode) and checkpoint dict of a ``model.pt`` path or a shipped name (None: the default); clear
    errors for a missing file or mismatched weights."""
    shipped = _shipped_name(path)
    p = _checkpoint_path(path)
    if not p.exists():
        hint = " (the shipped checkpoint is missing: reinstall dyngrasp)" if shipped else ""
        raise CheckpointError(f"RNGNet checkpoint not found: {p}{hint}")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as e:
        raise CheckpointError(f"cannot read RNGNet checkpoint {p}: {type(e).__name__}: {e}") from e
    if not isinstance(ck, dict) or "model" not in ck:
        raise CheckpointError(f"{p} is not an RNGNet checkpoint (no 'model' entry); train.py's last.pt holds the "
                              "optimiser: use model.pt")
    if ck.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{p}: checkpoint format {ck.get('format')!r}, this dyngrasp reads {CHECKPOINT_FORMAT}")
    try:
        cfg = ModelConfig(**ck["model_config"])
    except TypeError as e:
        raise CheckpointError(f"{p}: model_config does not match this dyngrasp's ModelConfig: {e}") from e
    net = RNGNet(cfg)
    own = net.state_dict()
    missing = sorted(set(own) - set(ck["model"]))
    unexpected = sorted(set(ck["model"]) - set(own))
    shapes = [f"{k}: checkpoint {tuple(ck['model'][k].shape)} vs network {tuple(own[k].shape)}"
              for k in own if k in ck["model"] and tuple(ck["model"][k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} tensors (e.g. {', '.join(missing[:3])})")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} tensors (e.g. {', '.join(unexpected[:3])})")
        if shapes:
            parts.append("shape mismatch: " + "; ".join(shapes[:3]))
        raise CheckpointError(f"{p} does not match RNGNet({cfg}): " + "; ".join(parts))
    net.load_state_dict(ck["model"])
    net.eval()
    for k in ("gamma", "beta"):
        if k not in ck or len(ck[k]) != cfg.anchors:
            raise CheckpointError(f"{p}: learned anchors '{k}' missing or not of length {cfg.anchors}")
    return net, ck


class RNGNetDetector:
    """RNGNet grasp detector (implements ``GraspDetector``).

    checkpoint: path of a ``model.pt``, or the name of a shipped one (None: :data:`DEFAULT_CHECKPOINT`, ``panda-kd``,
    panda distilled into the quarter-width network; ``panda``: the half-width teacher; ``panda-fast-64``: a
    quarter-width network at S = 64; see :data:`SHIPPED_CHECKPOINTS`). gripper:
    sets w_ref (NGS), so a scaled gripper gets a proportionally larger receptive field without retraining.
    num_centers: patches per frame. patch_size: S (None: the size the checkpoint was trained at; another size
    costs most of the AP of the shipped checkpoints). center_mode: ``auto`` (uniform inside ``mask`` when given,
    else farthest-point samples of the foreground), ``uniform``, ``fps`` or ``heatmap`` (the peaks of the grasp
    heatmap network ``heatmap``, a path or a shipped name of :data:`~dyngrasp.rngnet.heatmap.SHIPPED_HEATMAPS`,
    inside ``mask`` when given, topped up with foreground samples: :mod:`dyngrasp.rngnet.heatmap`). top_k: anchor
    cells decoded per patch.
    width_margin (m): each jaw opens this much beyond the predicted contact width
    (the opening is clipped to the gripper's); None = w_ref / 6 (1 cm for the Panda), which scales with the
    gripper. collision_check: drop grasps whose fingers or palm hit the observed cloud (at the opening).
    denoise: ``auto`` (estimate the depth noise of each frame, :func:`~dyngrasp.rngnet.patches.estimate_depth_noise`,
    and when it exceeds 1 mm filter the depth edge-preservingly before anything else and widen the plane-fit
    and foreground tolerances to the noise left; a clean frame is not touched), ``off``, or the
    noise sigma in metres when it is known.
    backend: ``auto`` (ONNX Runtime when installed, the fastest accurate backend measured in BENCHMARKS.md: int8
    for the checkpoints in :data:`INT8_BY_DEFAULT` at their trained patch size, fp32 otherwise; else
    channels-last) or one of :func:`make_forward`'s.
    grasp_depth (m): how far the fingertips reach beyond the predicted grasp point, along the approach. The
    network learns its translations from labels of depth w_ref / 3 (2 cm); a smaller depth keeps the predicted
    point and holds the hand further back. None = w_ref / 6 (1 cm for the Panda), which scales with the
    gripper: on the validation scenes the top grasps held in physics 92.5 % of the time at 1 cm against 80.0 %
    at 2 cm and 88.8 % at 5 mm (``benchmarks/grasp_depth_physics.py``, BENCHMARKS.md).
    """

    name = "rngnet"

    def __init__(self, checkpoint: str | Path | None = None, gripper: GripperSpec = PANDA, device: str = "cpu",
                 num_centers: int = 48, patch_size: int | None = None, center_mode: str = "auto", top_k: int = 10,
                 collision_check: bool = True, nms: bool = True, threads: int | None = 2, seed: int = 0,
                 backend: str = "auto", max_grasps: int | None = 300, denoise: str | float = "auto",
                 width_margin: float | None = None, grasp_depth: float | None = None,
                 heatmap: str | Path | None = None) -> None:
        if backend != "auto" and backend not in BACKENDS:
            raise ValueError(f"backend must be auto or one of {', '.join(BACKENDS)}, got {backend!r}")
        if center_mode not in CENTER_MODES:
            raise ValueError(f"center_mode must be one of {', '.join(CENTER_MODES)}, got {center_mode!r}")
        if not (denoise in ("auto", "off")
                or (isinstance(denoise, (int, float)) and not isinstance(denoise, bool) and denoise >= 0)):
            raise ValueError(f"denoise must be 'auto', 'off' or a noise sigma >= 0 (m), got {denoise!r}")
        self.denoise = denoise
        if width_margin is not None and not (np.isfinite(width_margin) and width_margin >= 0):
            raise ValueError(f"width_margin must be >= 0 (m) or None, got {width_margin!r}")
        self.width_margin = gripper.w_ref / 6.0 if width_margin is None else float(width_margin)
        if grasp_depth is not None and not (np.isfinite(grasp_depth) and 0 < grasp_depth <= gripper.finger_length):
            raise ValueError(f"grasp_depth must be in (0, finger length {gripper.finger_length}] m or None, "
                             f"got {grasp_depth!r}")
        self.grasp_depth = gripper.w_ref / 6.0 if grasp_depth is None else float(grasp_depth)
        if num_centers < 1:
            raise ValueError(f"num_centers must be >= 1, got {num_centers}")
        if device != "cpu" and not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but CUDA is not available; use device='cpu'")
        if threads:
            torch.set_num_threads(int(threads))
        self.net, ck = load_checkpoint(checkpoint)
        self.checkpoint_path = _checkpoint_path(checkpoint)
        self.device = torch.device(device)
        self.net.to(self.device)
        self.gamma, self.beta = ck["gamma"].float(), ck["beta"].float()
        trained = int(ck.get("sampler_config", {}).get("patch_size", 32))
        self.patch_size = int(patch_size) if patch_size is not None else trained
        if self.patch_size < 8:
            raise ValueError(f"patch_size must be >= 8, got {self.patch_size}")
        sc = ck.get("sampler_config", {})
        self.adaptive = bool(sc.get("adaptive", True))
        self.fixed_side_px = float(sc.get("fixed_side_px", 110.0))
        self.normalise = bool(sc.get("normalise", True))
        self.centred = bool(sc.get("centre", True))
        self.trained_w_ref = float(ck.get("w_ref", PANDA.w_ref))
        self.gripper, self.num_centers, self.center_mode = gripper, int(num_centers), center_mode
        self.heatmap_net = self.heatmap_path = self.last_heat = None
        if center_mode == "heatmap":
            from .heatmap import heatmap_path, load_heatmap

            self.heatmap_net, _ = load_heatmap(heatmap)
            self.heatmap_path = heatmap_path(heatmap)
        self.top_k, self.collision_check, self.nms, self.seed = int(top_k), collision_check, nms, seed
        if backend == "auto":
            import importlib.util

            backend = "channels-last"
            if importlib.util.find_spec("onnxruntime") is not None:
                name = DEFAULT_CHECKPOINT if checkpoint is None else checkpoint
                int8 = name in INT8_BY_DEFAULT and self.patch_size == trained
                backend = "onnx-int8" if int8 else "onnx"
        self.max_grasps, self.backend = max_grasps, backend
        self.checkpoint_info = {k: ck.get(k) for k in ("step", "elapsed_s")}
        self._forward = self._make_forward(backend)
        self.last_timing: dict[str, float] = {}

    def resolved(self) -> dict[str, Any]:
        """What this detector runs with, for result files: the checkpoint (path, SHA-256), the backend that
        ``auto`` chose, the patch size, centres, grasp depth and width margin (m) and torch's thread count."""
        import hashlib

        return {"checkpoint": str(self.checkpoint_path),
                "checkpoint_sha256": hashlib.sha256(self.checkpoint_path.read_bytes()).hexdigest(),
                "backend": self.backend, "patch_size": self.patch_size, "num_centers": self.num_centers,
                "center_mode": self.center_mode, "top_k": self.top_k, "grasp_depth": self.grasp_depth,
                "width_margin": self.width_margin, "torch_threads": torch.get_num_threads(),
                **({"heatmap": str(self.heatmap_path), "heatmap_sha256": hashlib.sha256(
                    self.heatmap_path.read_bytes()).hexdigest()} if self.heatmap_path is not None else {}),
                "trained_step": self.checkpoint_info.get("step")}

    def _make_forward(self, backend: str):
        return make_forward(self.net, backend, self.patch_size, self._calibration_patches)

    def _calibration_patches(self, frame: RGBDFrame) -> np.ndarray:
        """The patches (N, 6, S, S) this detector cuts around ``CALIBRATION_CENTRES`` foreground samples of
        ``frame`` (int8 calibration)."""
        from .quantize import CALIBRATION_CENTRES

        depth, noise = self.preprocess(frame)
        if not (depth > 0).any():
            return np.zeros((0, 6, self.patch_size, self.patch_size), np.float32)
        cloud = self._cloud(depth, frame.K)
        c = foreground_centres(depth, frame.K, None, CALIBRATION_CENTRES, np.random.default_rng(0),
                               self.gripper.w_ref, noise=noise, cloud=cloud)
        if len(c) == 0:
            return np.zeros((0, 6, self.patch_size, self.patch_size), np.float32)
        return self._patches(frame.rgb, depth, frame.K, c)

    def _patches(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The network input (M, 6, S, S) at camera-frame centres ``c`` (M, 3)."""
        x = gather_patches(rgb, depth, K, c, self.gripper.w_ref, self.patch_size, adaptive=self.adaptive,
                           fixed_side_px=self.fixed_side_px, centred=self.centred)
        if not self.normalise and self.centred:
            x[:, 3:] *= self.gripper.w_ref / self.trained_w_ref
        return x

    # ------------------------------------------------------------------ steps
    def preprocess(self, frame: RGBDFrame) -> tuple[np.ndarray, float]:
        """The depth the detector works on and the noise (m) left in it (see ``denoise`` in the class doc)."""
        if self.denoise == "off":
            return frame.depth, 0.0
        sigma = estimate_depth_noise(frame.depth) if self.denoise == "auto" else float(self.denoise)
        return denoise_depth(frame.depth, sigma), residual_noise(sigma)

    def _cloud(self, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
        """The voxel cloud (camera frame) of the whole frame at w_ref / 12: centre sampling and collision check."""
        return voxel_cloud(depth, K, self.gripper.w_ref / 12.0)

    def _centres(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None, noise: float,
                 cloud: np.ndarray | None) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        mode = self.center_mode
        if mode == "auto":
            mode = "uniform" if mask is not None else "fps"
        if mode == "heatmap":
            return self._heatmap_centres(rgb, depth, K, mask, noise, cloud, rng)
        if mode == "uniform":
            uv = uniform_centres(depth, mask, self.num_centers, rng)
            return lift_pixels(depth, K, uv) if len(uv) else np.zeros((0, 3))
        return foreground_centres(depth, K, mask, self.num_centers, rng, self.gripper.w_ref, noise=noise,
                                  cloud=cloud if mask is None else None)

    def _heatmap_centres(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None,
                         noise: float, cloud: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        """The heat peaks (:func:`~dyngrasp.rngnet.heatmap.peak_centres`, at least w_ref / 4 apart), then
        foreground samples for the centres the peaks leave."""
        from .heatmap import heatmap_input, peak_centres

        s = self.heatmap_net.cfg.stride
        with torch.no_grad():
            heat = torch.sigmoid(self.heatmap_net(torch.from_numpy(heatmap_input(rgb, depth, s))[None]))[0, 0].numpy()
        self.last_heat = heat
        c = peak_centres(heat, depth, K, self.num_centers, s, self.gripper.w_ref / 4.0, mask)
        if len(c) < self.num_centers:
            more = foreground_centres(depth, K, mask, self.num_centers - len(c), rng, self.gripper.w_ref,
                                      noise=noise, cloud=cloud if mask is None else None)
            c = np.concatenate([c, more]) if len(more) else c
        return c

    def centres(self, frame: RGBDFrame, mask: np.ndarray | None = None) -> np.ndarray:
        """(M, 3) camera-frame patch centres for ``frame`` by ``center_mode`` (see the class doc)."""
        depth, noise = self.preprocess(frame)
        return self._centres(frame.rgb, depth, frame.K, mask, noise, None)

    def detect(self, frame: RGBDFrame, mask: np.ndarray | None = None,
               centers: np.ndarray | None = None) -> GraspSet:
        """Grasps (camera frame, sorted by score) in ``frame``; ``centers`` (M, 3) camera points override the
        sampling (target-oriented grasping). An image without valid depth gives an empty set; NaN/inf depth is no
        reading (0), as in :class:`RGBDFrame`."""
        t0 = time.perf_counter()
        if not np.isfinite(frame.depth).all():  # a frame whose depth was replaced after construction
            frame = dataclasses.replace(frame, depth=depth_no_reading(frame.depth, stacklevel=3))
        if mask is not None and np.asarray(mask).shape != frame.depth.shape:
            raise ValueError(f"mask shape {np.asarray(mask).shape} != depth shape {frame.depth.shape}")
        depth, noise = self.preprocess(frame)
        K = frame.K
        need_cloud = self.collision_check or (centers is None and mask is None and self.center_mode != "uniform")
        cloud = self._cloud(depth, K) if need_cloud and (depth > 0).any() else None
        if centers is None:
            c = self._centres(frame.rgb, depth, K, mask, noise, cloud)
        else:
            c = np.asarray(centers, dtype=float).reshape(-1, 3)
        if len(c) == 0 or not (frame.depth > 0).any():
            self.last_timing = {"patches_s": time.perf_counter() - t0, "network_s": 0.0, "decode_s": 0.0}
            return GraspSet.empty("camera")
        if (c[:, 2] <= 0).any():
            raise ValueError("patch centres must lie in front of the camera (z > 0)")
        w = self.gripper.w_ref
        x = self._patches(frame.rgb, depth, K, c)
        t1 = time.perf_counter()
        out = self._forward(torch.from_numpy(x).to(self.device))
        out = {k: v.cpu() for k, v in out.items()}
        t2 = time.perf_counter()
        g = decode(out, c, w if self.normalise else self.trained_w_ref, self.gamma, self.beta, self.gripper,
                   self.top_k, depth=self.grasp_depth)
        if self.width_margin > 0 and len(g):  # g is decode's own, checked set: widen it in place (widths stay >= 0)
            g.widths = np.minimum(g.widths + 2.0 * self.width_margin, self.gripper.max_width)
        if self.collision_check and len(g):
            # no noise margin on the boxes: shrinking them by 2x the residual noise lost AP (19.8 -> 17.8)
            ok = collision_free(g, cloud if cloud is not None else np.zeros((0, 3)), self.gripper, voxel=0.0)
            g = g[np.nonzero(ok)[0]]
        g = g.sorted()
        if self.nms and len(g):
            g = g.nms(translation_thresh=0.5 * w)  # 3 cm at w_ref 0.06 m: scales with the gripper
        if self.max_grasps is not None:
            g = g[np.arange(min(len(g), self.max_grasps))]
        t3 = time.perf_counter()
        self.last_timing = {"patches_s": t1 - t0, "network_s": t2 - t1, "decode_s": t3 - t2}
        return g
