"""RNGNet as ONNX: the fp32 export (with a tuple output) and the ONNX Runtime session the detector runs it in.
Shared by the detector's ``onnx`` backends and the int8 quantizer (:mod:`dyngrasp.rngnet.quantize`)."""

from __future__ import annotations

import torch

from .model import RNGNet

__all__ = ["OUTPUTS", "FlatRNGNet", "export_onnx", "ort_session"]

OUTPUTS = ("theta_logits", "theta_offsets", "log_widths", "anchor_logits", "anchor_offsets")


class FlatRNGNet(torch.nn.Module):
    """RNGNet with a tuple output (for TorchScript and ONNX export)."""

    def __init__(self, net: RNGNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        o = self.net(x)
        return o["theta_logits"], o["theta_offsets"], o["log_widths"], o["anchor_logits"], o["anchor_offsets"]


def export_onnx(net: RNGNet, patch_size: int) -> bytes:
    """The fp32 ONNX model of ``net`` (input ``patches`` (n, 6, S, S), the :data:`OUTPUTS`, dynamic n)."""
    import io
    import warnings

    buf = io.BytesIO()
    with warnings.catch_warnings():  # the gate's shape test is constant for one patch size
        warnings.simplefilter("ignore")
        torch.onnx.export(FlatRNGNet(net.eval()).eval(), torch.zeros(8, 6, patch_size, patch_size), buf,
                          input_names=["patches"], output_names=list(OUTPUTS),
                          dynamic_axes={"patches": {0: "n"}, **{k: {0: "n"} for k in OUTPUTS}}, dynamo=False)
    return buf.getvalue()


def ort_session(model: bytes):
    """An ONNX Runtime CPU session for ``model`` with torch's thread count, one inter-op thread and no spinning."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = max(torch.get_num_threads(), 1)
    opts.inter_op_num_threads = 1
    # no busy-waiting between runs: spinning workers steal the core that the NumPy stages (and, in the closed
    # loop, the simulator) need; on the shared 2-core machine S=32 ran 198 -> 134 ms with spinning off
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
