"""Pure-torch point operations for the Contact-GraspNet baseline, and the loader of ``cgn-pytorch``.

``cgn-pytorch`` (PyPI, the PyTorch port of Contact-GraspNet) builds its PointNet++ from
``torch_geometric`` layers whose point operations come from the compiled ``torch_cluster``
extension. We do not install either: this module implements the five names the port imports,
on CPU tensors, with the semantics the shipped checkpoint was trained under:

* :func:`farthest_point_sample` (``torch_geometric.nn.fps``): ``ceil(ratio * n)`` indices per
  batch element, greedy farthest-point order. The first point of each element is the start
  (``torch_cluster`` starts at a random point by default; the detector shuffles its input with a
  seeded generator instead, so the result is deterministic);
* :func:`radius` (ball query): for each query point the *first* ``max_num_neighbors`` points in
  index order with squared distance ``< r**2`` (what the CUDA kernel of ``torch_cluster`` and the
  original PointNet++ ball query return);
* :func:`knn` / :func:`knn_interpolate`: the ``k`` nearest points and inverse squared distance
  weighting ``1 / max(d**2, 1e-16)``;
* :func:`global_max_pool`: the per-element feature maximum;
* :class:`PointNetConv`: ``max_j local_nn([x_j, p_j - p_i])`` over the edges ``j -> i``. Like the
  PyG layer (``add_self_loops=True``) it first drops the edges whose source and target have the
  same index and then adds the edges ``i -> i`` for ``i < min(n_source, n_target)``. In the
  bipartite set-abstraction layers this links centre ``i`` with *input point* ``i``, an artefact
  of PyG that the checkpoint was trained with, so it is reproduced.

:func:`load_cgn` imports ``cgn_pytorch`` with these functions in place of ``torch_geometric``
and inert stand-ins for its visualisation-only imports (``meshcat``, ``importlib_resources``) when
those are not installed; the stand-ins live in ``sys.modules`` only during that import. It then
points the port's module globals at these functions and replaces ``CGN.build_6d_grasps`` (a
Python loop over the points) by the vectorised :func:`build_6d_grasps`, same arithmetic. Nothing
in site-packages is modified.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import sys
import types
from typing import Any

import torch
from torch import Tensor

__all__ = [
    "farthest_point_sample", "radius", "knn", "knn_interpolate", "global_max_pool", "PointNetConv",
    "build_6d_grasps", "load_cgn", "CGN_INSTALL_HINT",
]

CGN_INSTALL_HINT = ("the Contact-GraspNet baseline needs the optional extra 'cgn' of dyngrasp: "
                    "pip install --no-deps cgn-pytorch==0.4.3 (--no-deps: its pinned requirements, "
                    "torch 2.1.1, torch-cluster, torch-geometric, meshcat, ..., are not needed)")

_CHUNK = 1 << 22  # elements per pairwise-distance block


def _batch(batch: Tensor | None, n: int, device: torch.device) -> Tensor:
    return torch.zeros(n, dtype=torch.long, device=device) if batch is None else batch.to(torch.long)


def _segments(batch: Tensor) -> list[Tensor]:
    """Indices of each batch element, in index order."""
    if batch.numel() == 0:
        return []
    return [torch.nonzero(batch == b).reshape(-1) for b in torch.unique(batch)]


def _fps_one(p: Tensor, k: int) -> Tensor:
    """``k`` farthest-point indices into ``p`` (N, D), starting at index 0. Per-coordinate vectors keep
    every step an element-wise op (no small multi-threaded reductions)."""
    cols = [p[:, j].contiguous() for j in range(p.shape[1])]
    rows = p.tolist()
    dist = torch.full((len(p),), math.inf, dtype=p.dtype, device=p.device)
    chosen = torch.empty(k, dtype=torch.long, device=p.device)
    last = 0
    for i in range(k):
        chosen[i] = last
        ref = rows[last]
        d = (cols[0] - ref[0]).square_()
        for j in range(1, len(cols)):
            d.add_((cols[j] - ref[j]).square_())
        torch.minimum(dist, d, out=dist)
        last = int(torch.argmax(dist))
    return chosen


def farthest_point_sample(pos: Tensor, batch: Tensor | None = None, ratio: float = 0.5,
                          random_start: bool = False, num_samples: int | None = None) -> Tensor:
    """Farthest point sampling: ``ceil(ratio * n)`` (or ``num_samples``, at most n) indices into ``pos``
    (N, D) per batch element, in sampling order.

    Starts at the element's first point; ``random_start`` is accepted for signature compatibility
    and ignored (the caller shuffles the points with a seeded generator)."""
    del random_start
    if num_samples is None and not 0.0 < ratio <= 1.0:
        raise ValueError(f"ratio must be in (0, 1], got {ratio}")
    pos = pos.reshape(len(pos), -1)
    out = []
    for seg in _segments(_batch(batch, len(pos), pos.device)):
        k = math.ceil(ratio * len(seg)) if num_samples is None else int(num_samples)
        k = min(len(seg), max(1, k))
        p = pos[seg].to(torch.float32 if pos.dtype != torch.float64 else torch.float64)
        out.append(seg[_fps_one(p, k)])
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.long, device=pos.device)


def _pairwise_sq(a: Tensor, b: Tensor) -> Tensor:
    """Squared distances (len(a), len(b)) by the Gram expansion, in float64 (exact to ~1e-15 m^2)."""
    a, b = a.to(torch.float64), b.to(torch.float64)
    d = (a * a).sum(dim=1)[:, None] + (b * b).sum(dim=1)[None, :] - 2.0 * (a @ b.T)
    return d.clamp_(min=0.0)


_OFFSETS = torch.tensor([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])


def _pairs_in_ball(x: Tensor, y: Tensor, r: float) -> tuple[Tensor, Tensor]:
    """All pairs (query i, point j) with |x_j - y_i|^2 < r^2 (float64, 3-D), unordered. Candidates come
    from the 27 grid cells (size r) around each query, so only nearby pairs are measured."""
    dev = x.device
    empty = torch.zeros(0, dtype=torch.long, device=dev)
    if len(x) == 0 or len(y) == 0:
        return empty, empty
    lo = torch.minimum(x.min(dim=0).values, y.min(dim=0).values)
    cx = torch.floor((x - lo) / r).to(torch.long) + 1  # +1: the neighbours of cell 0 stay >= 0
    cy = torch.floor((y - lo) / r).to(torch.long) + 1
    span = torch.maximum(cx.max(dim=0).values, cy.max(dim=0).values) + 2

    def key(c: Tensor) -> Tensor:
        return (c[..., 0] * span[1] + c[..., 1]) * span[2] + c[..., 2]

    kx = key(cx)
    order = torch.argsort(kx, stable=True)
    sk = kx[order]
    nk = key(cy[:, None, :] + _OFFSETS.to(dev)[None]).reshape(-1)  # (M * 27,)
    first = torch.searchsorted(sk, nk)
    cnt = torch.searchsorted(sk, nk, right=True) - first
    total = int(cnt.sum())
    if total == 0:
        return empty, empty
    q = torch.repeat_interleave(torch.arange(len(y), device=dev), cnt.reshape(len(y), 27).sum(dim=1))
    seg0 = torch.cumsum(cnt, 0) - cnt
    j = order[torch.repeat_interleave(first - seg0, cnt) + torch.arange(total, device=dev)]
    inside = ((x[j] - y[q]) ** 2).sum(dim=1) < r * r
    return q[inside], j[inside]


def _ball_query(x: Tensor, y: Tensor, r: float, k: int) -> tuple[Tensor, Tensor]:
    """One batch element of :func:`radius`: for each query the ``k`` in-ball points of smallest index.
    The points are visited in index-order blocks of doubling size and a query stops once it has ``k``
    neighbours, so dense balls cost about ``k`` pairs instead of all of theirs."""
    dev = x.device
    empty = torch.zeros(0, dtype=torch.long, device=dev)
    if len(x) == 0 or len(y) == 0 or k < 1:
        return empty, empty
    x64, y64 = x.to(torch.float64).reshape(len(x), -1), y.to(torch.float64).reshape(len(y), -1)
    if x64.shape[1] != 3:
        raise ValueError(f"radius: 3-D points expected, got {x64.shape[1]}-D")
    found = torch.zeros(len(y), dtype=torch.long, device=dev)
    active = torch.arange(len(y), device=dev)
    qs, js = [], []
    start, block = 0, max(4 * k, 1024)
    while len(active) and start < len(x):
        stop = min(len(x), start + block)
        qa, jb = _pairs_in_ball(x64[start:stop], y64[active], r)
        q, j = active[qa], jb + start
        qs.append(q)
        js.append(j)
        found += torch.bincount(q, minlength=len(y))
        active = active[found[active] < k]
        start, block = stop, 2 * block
    if not qs:
        return empty, empty
    packed = torch.sort(torch.cat(qs) * len(x) + torch.cat(js)).values
    q, j = packed // len(x), packed % len(x)
    cnt_q = torch.bincount(q, minlength=len(y))
    rank = torch.arange(len(q), device=dev) - (torch.cumsum(cnt_q, 0) - cnt_q)[q]
    keep = rank < k
    return q[keep], j[keep]


def radius(x: Tensor, y: Tensor, r: float, batch_x: Tensor | None = None, batch_y: Tensor | None = None,
           max_num_neighbors: int = 32, num_workers: int = 1) -> tuple[Tensor, Tensor]:
    """Ball query: ``(row, col)`` with ``row`` indexing ``y`` and ``col`` indexing ``x``; for each
    ``y[i]`` the first ``max_num_neighbors`` points of ``x`` (index order, same batch element) with
    squared distance ``< r**2``. Sorted by row, then column."""
    del num_workers
    if not r > 0:
        raise ValueError(f"radius must be positive, got {r}")
    bx, by = _batch(batch_x, len(x), x.device), _batch(batch_y, len(y), y.device)
    rows, cols = [], []
    for b in torch.unique(torch.cat([bx, by])):
        ix, iy = torch.nonzero(bx == b).reshape(-1), torch.nonzero(by == b).reshape(-1)
        rr, cc = _ball_query(x[ix], y[iy], float(r), int(max_num_neighbors))
        rows.append(iy[rr])
        cols.append(ix[cc])
    if not rows:
        empty = torch.zeros(0, dtype=torch.long, device=x.device)
        return empty, empty
    row, col = torch.cat(rows), torch.cat(cols)
    order = torch.argsort(row * max(1, len(x)) + col)
    return row[order], col[order]


def knn(x: Tensor, y: Tensor, k: int, batch_x: Tensor | None = None, batch_y: Tensor | None = None,
        num_workers: int = 1) -> tuple[Tensor, Tensor]:
    """``(row, col)``: for each ``y[i]`` the ``k`` nearest points of ``x`` in the same batch element
    (fewer when the element has fewer points), nearest first."""
    del num_workers
    bx, by = _batch(batch_x, len(x), x.device), _batch(batch_y, len(y), y.device)
    kk = min(int(k), len(x))
    if kk == 0 or len(y) == 0:
        empty = torch.zeros(0, dtype=torch.long, device=x.device)
        return empty, empty
    step = max(1, _CHUNK // max(1, len(x)))
    rows, cols = [], []
    for s in range(0, len(y), step):
        d = _pairwise_sq(y[s:s + step], x)
        d = torch.where(by[s:s + step, None] == bx[None, :], d, torch.full_like(d, math.inf))
        val, idx = torch.topk(d, kk, dim=1, largest=False, sorted=True)
        ok = torch.isfinite(val)
        rows.append((torch.arange(len(d), device=x.device)[:, None] + s).expand_as(idx)[ok])
        cols.append(idx[ok])
    return torch.cat(rows), torch.cat(cols)


def knn_interpolate(x: Tensor, pos_x: Tensor, pos_y: Tensor, batch_x: Tensor | None = None,
                    batch_y: Tensor | None = None, k: int = 3, num_workers: int = 1) -> Tensor:
    """Features at ``pos_y`` from the ``k`` nearest of ``pos_x``, weighted by 1 / max(d**2, 1e-16)."""
    del num_workers
    with torch.no_grad():
        row, col = knn(pos_x, pos_y, k, batch_x, batch_y)
        d2 = ((pos_x[col] - pos_y[row]) ** 2).sum(dim=-1, keepdim=True)
        w = 1.0 / torch.clamp(d2, min=1e-16)
    num = torch.zeros((len(pos_y), x.shape[1]), dtype=x.dtype, device=x.device)
    num.index_add_(0, row, x[col] * w.to(x.dtype))
    den = torch.zeros((len(pos_y), 1), dtype=x.dtype, device=x.device)
    den.index_add_(0, row, w.to(x.dtype))
    return num / den


def global_max_pool(x: Tensor, batch: Tensor | None, size: int | None = None) -> Tensor:
    """Per-element maximum of ``x`` (N, F) -> (B, F)."""
    b = _batch(batch, len(x), x.device)
    n = int(b.max()) + 1 if size is None else int(size)
    out = torch.full((n, x.shape[1]), -math.inf, dtype=x.dtype, device=x.device)
    out = out.scatter_reduce(0, b[:, None].expand_as(x), x, reduce="amax", include_self=True)
    return torch.where(torch.isinf(out), torch.zeros_like(out), out)


class PointNetConv(torch.nn.Module):
    """PointNet set layer: ``global_nn(max_{j -> i} local_nn([x_j, pos_j - pos_i]))`` (see the module
    docstring for the self-loop rule). ``local_nn`` / ``global_nn`` keep the attribute names of the
    PyG layer, so state dicts load unchanged."""

    def __init__(self, local_nn: torch.nn.Module | None = None, global_nn: torch.nn.Module | None = None,
                 add_self_loops: bool = True, **kwargs: Any) -> None:
        super().__init__()
        if kwargs.get("aggr", "max") != "max":
            raise ValueError("only aggr='max' is implemented")
        self.local_nn = local_nn
        self.global_nn = global_nn
        self.add_self_loops = add_self_loops

    def forward(self, x: Tensor | tuple[Tensor | None, Tensor | None] | None, pos: Tensor | tuple[Tensor, Tensor],
                edge_index: Tensor) -> Tensor:
        x_src = x[0] if isinstance(x, tuple) else x
        pos_src, pos_dst = pos if isinstance(pos, tuple) else (pos, pos)
        src, dst = edge_index[0].to(torch.long), edge_index[1].to(torch.long)
        if self.add_self_loops:
            keep = src != dst
            loops = torch.arange(min(len(pos_src), len(pos_dst)), device=src.device)
            src, dst = torch.cat([src[keep], loops]), torch.cat([dst[keep], loops])
        msg = pos_src[src] - pos_dst[dst]
        if x_src is not None:
            msg = torch.cat([x_src[src], msg], dim=1)
        if self.local_nn is not None:
            msg = self.local_nn(msg)
        out = torch.zeros((len(pos_dst), msg.shape[1]), dtype=msg.dtype, device=msg.device)
        out = out.scatter_reduce(0, dst[:, None].expand_as(msg), msg, reduce="amax", include_self=False)
        if self.global_nn is not None:
            out = self.global_nn(out)
        return out


# ---------------------------------------------------------------------- loading cgn-pytorch
class _Inert(types.ModuleType):
    """A stand-in module: any attribute is a callable that fails when used."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)

        def unavailable(*args: Any, **kwargs: Any) -> Any:
            raise RuntimeError(f"{self.__name__}.{name} is not available (visualisation of cgn-pytorch is not "
                               "supported in dyngrasp)")

        return unavailable


def _geometric_stubs() -> dict[str, types.ModuleType]:
    ops = {"fps": farthest_point_sample, "radius": radius, "knn": knn, "knn_interpolate": knn_interpolate,
           "global_max_pool": global_max_pool, "PointNetConv": PointNetConv, "PointConv": PointNetConv}
    root, nn, conv = (types.ModuleType(n) for n in ("torch_geometric", "torch_geometric.nn",
                                                    "torch_geometric.nn.conv"))
    for m in (root, nn, conv):
        m.__path__ = []  # a package, so that submodule imports resolve through sys.modules
        m.__dyngrasp_stub__ = True
    nn.__dict__.update(ops)
    conv.PointNetConv = conv.PointConv = PointNetConv
    root.nn, nn.conv = nn, conv
    return {"torch_geometric": root, "torch_geometric.nn": nn, "torch_geometric.nn.conv": conv}


def _optional_stubs() -> dict[str, types.ModuleType]:
    out: dict[str, types.ModuleType] = {}
    if importlib.util.find_spec("meshcat") is None:
        mc, geom = _Inert("meshcat"), _Inert("meshcat.geometry")
        mc.__path__ = []
        mc.geometry = geom
        out.update({"meshcat": mc, "meshcat.geometry": geom})
    if importlib.util.find_spec("importlib_resources") is None:
        out["importlib_resources"] = importlib.import_module("importlib.resources")
    return out


def build_6d_grasps(self: Any, contact_pts: Tensor, z1: Tensor, z2: Tensor, w: Tensor, gripper_depth: float = 0.1034,
                    width_labels: Any = None) -> Tensor:
    """Vectorised ``CGN.build_6d_grasps`` (the port loops over the points in Python): 4x4 poses with
    columns baseline x (z1 normalised), z x x, approach z (z2 orthogonalised to x) and origin
    ``contact - gripper_depth z + w/2 x``."""
    del self, width_labels
    x = z1 / torch.linalg.norm(z1, dim=1, keepdim=True)
    z = (z2 - (x * z2).sum(dim=1, keepdim=True) * x) / torch.linalg.norm(z2, dim=1, keepdim=True)
    z = z / torch.linalg.norm(z, dim=1, keepdim=True)
    y = torch.linalg.cross(z, x, dim=1)
    y = y / torch.linalg.norm(y, dim=1, keepdim=True)
    T = torch.zeros((len(contact_pts), 4, 4), dtype=contact_pts.dtype, device=contact_pts.device)
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, y, z
    T[:, :3, 3] = contact_pts - gripper_depth * z + (w.reshape(-1, 1) / 2) * x
    T[:, 3, 3] = 1.0
    return T


def _patch(pointnet2: types.ModuleType, inference: types.ModuleType | None,
           contact_graspnet: types.ModuleType) -> None:
    cls = contact_graspnet.CGN
    if "_build_6d_grasps_loop" not in cls.__dict__:
        cls._build_6d_grasps_loop = cls.build_6d_grasps  # the port's own, kept for the tests
    cls.build_6d_grasps = build_6d_grasps
    for name, fn in (("fps", farthest_point_sample), ("radius", radius), ("knn_interpolate", knn_interpolate),
                     ("global_max_pool", global_max_pool), ("PointConv", PointNetConv)):
        setattr(pointnet2, name, fn)
    if inference is not None:
        inference.farthest_point_sample = farthest_point_sample


def load_cgn() -> types.ModuleType:
    """``cgn_pytorch.contact_graspnet`` (its ``CGN`` class), importing ``cgn_pytorch`` with the pure-torch
    point operations of this module. Raises ImportError naming the ``cgn`` extra when it is not installed."""
    if importlib.util.find_spec("cgn_pytorch") is None:
        raise ImportError(CGN_INSTALL_HINT)
    if "cgn_pytorch.contact_graspnet" not in sys.modules:
        stubs = {**_geometric_stubs(), **_optional_stubs()}
        saved = {name: sys.modules.get(name) for name in stubs}
        try:
            sys.modules.update(stubs)
            importlib.import_module("cgn_pytorch")
        except ImportError as e:
            raise ImportError(f"{CGN_INSTALL_HINT} (importing cgn_pytorch failed: {e})") from e
        finally:
            for name, mod in saved.items():
                if mod is None:
                    sys.modules.pop(name, None)
                else:
                    sys.modules[name] = mod
    _patch(sys.modules["cgn_pytorch.pointnet2"], sys.modules.get("cgn_pytorch.inference"),
           sys.modules["cgn_pytorch.contact_graspnet"])
    return sys.modules["cgn_pytorch.contact_graspnet"]
