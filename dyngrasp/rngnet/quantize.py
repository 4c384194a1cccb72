"""int8 RNGNet for ONNX Runtime: static QDQ quantization calibrated on real patches, cached on disk.

The network is exported to ONNX (fp32), then ONNX Runtime's ``quantize_static`` turns it into an int8
QDQ model: per-channel int8 weights, uint8 activations with MinMax ranges from calibration patches.
The patches come from the calibration frames shipped beside the checkpoint
(``checkpoints/calibration_frames.npz``: training-distribution RGB-D images of seen objects, never
test scenes), cut by the detector's own pipeline (centres, depth-adaptive patches, NGS).

Every operator ONNX Runtime can quantize is quantized (convolutions, the gates' products and the residual sums)
except the heads' matrix products (:data:`INT8_KEEP_FP32`), which stay fp32: with them in int8 too (the recipe
before 2026-12-18, version 3) the first ``panda-kd`` lost 0.42 AP on the 40 validation images against fp32, and with
them in fp32 it gained 0.40, with a faster network (``benchmarks/rngnet_int8.py``, rngnet.md). On the test splits
the shipped ``panda-kd`` in int8 is +0.62 / +0.18 / -0.12 AP against its fp32 (seen / similar / novel). The loss
depends on the checkpoint: on the 2026-12-15 checkpoint the all-operator recipe lost 1.3-1.7 AP (calibrated then on
256 centres per frame), and quantizing only the convolutions (:data:`INT8_PARTS`, ``all_ops=False``) lost 0.1-0.5 at
less speed. So measure a checkpoint of your own before you use this backend with it.

The quantized model is cached as ``<cache root>/rngnet_int8/<key>.onnx``, keyed by the checkpoint's
weights, the patch size, the calibration frames and this module's settings, so it is built once (a few
seconds) per checkpoint and size.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from ..geometry import RGBDFrame

__all__ = ["calibration_frames", "int8_model_path", "quantize_network", "INT8_PARTS", "INT8_KEEP_FP32",
           "CALIBRATION_FILE", "CALIBRATION_CENTRES"]

#: with ``all_ops=False``: the ONNX Conv nodes quantized are those whose name holds one of these ("": every Conv)
INT8_PARTS = ("",)
#: the detector's recipe keeps the nodes whose name holds one of these in fp32: the heads' matrix products. On the
#: validation scenes (panda-kd, 48 centres, 2026-12-18) that gave AP 84.44, against 83.62 with every operator in
#: int8 and 84.04 in fp32, and a faster network than either (``benchmarks/rngnet_int8.py``, rngnet.md)
INT8_KEEP_FP32 = ("Gemm",)
#: patch centres per calibration frame (fixed, so the calibration does not depend on the detector's settings)
CALIBRATION_CENTRES = 48
CALIBRATION_FILE = "calibration_frames.npz"
_VERSION = 4  # bump when the quantization recipe changes: cached models are rebuilt


def _calibration_path(path: str | Path | None) -> Path:
    p = Path(path) if path is not None else Path(str(resources.files("dyngrasp.rngnet") / "checkpoints"
                                                     / CALIBRATION_FILE))
    if not p.exists():
        raise FileNotFoundError(f"int8 calibration frames not found: {p}")
    return p


def calibration_frames(path: str | Path | None = None) -> list[RGBDFrame]:
    """The shipped calibration frames (or those in ``path``: an ``.npz`` with ``rgb`` (I, H, W, 3) uint8,
    ``depth`` (I, H, W) metres, ``K`` (I, 3, 3))."""
    with np.load(_calibration_path(path)) as d:
        return [RGBDFrame(d["rgb"][i], d["depth"][i].astype(np.float32), d["K"][i].astype(float), np.eye(4))
                for i in range(len(d["K"]))]


def _cache_dir() -> Path:
    from ..labels.object_labels import labels_cache_dir

    return labels_cache_dir().parent / "rngnet_int8"  # beside the labels, under the same cache root


def _key(net: torch.nn.Module, patch_size: int, calib: Path) -> str:
    h = hashlib.sha1(f"v{_VERSION}/S{patch_size}/all-ops/fp32:{','.join(INT8_KEEP_FP32)}".encode())
    for k, v in net.state_dict().items():
        h.update(k.encode())
        h.update(v.detach().cpu().numpy().tobytes())
    h.update(calib.read_bytes())
    return h.hexdigest()[:20]


def quantize_network(net: torch.nn.Module, patch_size: int, patches: list[np.ndarray], out: str | Path,
                     parts: tuple[str, ...] = INT8_PARTS, all_ops: bool = True, calibration: str = "minmax",
                     keep_fp32: tuple[str, ...] = INT8_KEEP_FP32) -> Path:
    """Write the int8 QDQ model of ``net`` at ``patch_size``, calibrated on ``patches`` (a list of (N, 6, S, S) float
    arrays, one ONNX Runtime calibration batch each), to ``out``. ``parts``: the Conv nodes whose name holds one of
    these are quantized (``("",)``: every Conv) when ``all_ops`` is False; ``all_ops`` (default, the detector's
    recipe): every operator ONNX Runtime can, ``parts`` ignored, except the nodes whose name holds one of
    ``keep_fp32`` (default :data:`INT8_KEEP_FP32`; ``()``: every operator). ``calibration``: how activation ranges
    are set, ``minmax`` (the detector's recipe), ``percentile`` (99.999 %) or ``entropy``. The other recipes are for
    ``benchmarks/rngnet_int8.py``."""
    import logging

    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    from .onnx_export import export_onnx

    if not patches or any(p.ndim != 4 or p.shape[1:] != (6, patch_size, patch_size) for p in patches):
        raise ValueError(f"calibration patches must be a non-empty list of (N, 6, {patch_size}, {patch_size}) arrays")

    class _Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._it = iter([{"patches": np.ascontiguousarray(p, dtype=np.float32)} for p in patches])

        def get_next(self):
            return next(self._it, None)

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        fp32, pre = Path(tmp) / "fp32.onnx", Path(tmp) / "pre.onnx"
        fp32.write_bytes(export_onnx(net, patch_size))
        quant_pre_process(str(fp32), str(pre))
        methods = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile,
                   "entropy": CalibrationMethod.Entropy}
        if calibration not in methods:
            raise ValueError(f"calibration must be one of {', '.join(methods)}, got {calibration!r}")
        nodes = onnx.load(str(pre)).graph.node
        keep = ([n.name for n in nodes if any(k in n.name for k in keep_fp32)] if all_ops else
                [n.name for n in nodes if n.op_type == "Conv" and not any(k in n.name for k in parts)])
        level = logging.getLogger().level
        logging.getLogger().setLevel(logging.ERROR)  # per-tensor notes on the 1-D weights of the fp32 heads
        try:
            tmp_out = Path(tmp) / "int8.onnx"
            quantize_static(str(pre), str(tmp_out), _Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                            op_types_to_quantize=None if all_ops else ["Conv"], nodes_to_exclude=keep,
                            calibrate_method=methods[calibration])
        finally:
            logging.getLogger().setLevel(level)
        tmp_copy = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        tmp_copy.write_bytes(tmp_out.read_bytes())
        tmp_copy.replace(out)
    return out


def int8_model_path(net: torch.nn.Module, patch_size: int, make_patches: Callable[[RGBDFrame], np.ndarray],
                    calib: str | Path | None = None) -> Path:
    """The cached int8 model of ``net`` at ``patch_size`` (built on first use): ``make_patches(frame)`` cuts
    the detector's patches (N, 6, S, S) from each calibration frame."""
    from ..kernels import file_lock

    calib_path = _calibration_path(calib)
    path = _cache_dir() / f"{_key(net, patch_size, calib_path)}.onnx"
    if not path.exists():
        with file_lock(path.with_suffix(".lock")):  # workers starting together: one builds, the others wait for it
            if not path.exists():
                patches = [make_patches(f) for f in calibration_frames(calib_path)]
                quantize_network(net, patch_size, [p for p in patches if len(p)], path)
    return path
