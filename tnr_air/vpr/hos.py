"""Histogram of shifts (HoS): similarity and image shift between a query and K reference images.

For each query/reference pair: matches on descriptors (each query keypoint with its `neighbours` nearest
reference keypoints, or mutual nearest neighbours when `neighbours` is 1; see docs/vpr.md); each match's shift
d = xy_query - xy_ref votes into a 2D histogram of shifts with weight score_query + score_ref; the histogram
is blurred by a Gaussian. Similarity = the histogram's maximum, shift = where the maximum is, refined below the
bin size by the weighted mean of the votes near the peak. All K references are handled in one batched call.

Shifts are in pixels of the input images; bins and ranges come from the config in pixels of the working
resolution and are scaled by the query's `Features.scale`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import torch

from tnr_air.config import HosConfig
from tnr_air.features.base import Features


@dataclass(frozen=True)
class ShiftResult:
    """HoS of one query/reference pair. dx, dy are None when the pair has too few matches (e.g. a black frame)."""

    similarity: float
    dx: Optional[float]
    dy: Optional[float]
    n_matches: int
    peak_votes: float = 0.0  # summed weight of the matches within the refinement radius of the peak

    @property
    def has_shift(self) -> bool:
        return self.dx is not None


@dataclass
class PaddedFeatures:
    """K feature sets padded to a common length M, as tensors: xy (K, M, 2), desc (K, M, D), score (K, M),
    valid (K, M) bool. Build once per reference set and reuse it across queries."""

    xy: torch.Tensor
    desc: torch.Tensor
    score: torch.Tensor
    valid: torch.Tensor
    _desc_t: dict = field(default_factory=dict, repr=False)

    def desc_t(self, dtype: torch.dtype) -> torch.Tensor:
        """All descriptors as one (D, K*M) matrix in `dtype`, made once: one matmul against the query then
        gives (N, K, M), whose reductions over both axes run on contiguous memory. A low-precision matrix gets an
        extra row of ones (see `_LOW_PRECISION_OFFSET`)."""
        if dtype not in self._desc_t:
            k, m, d = self.desc.shape
            flat = self.desc.reshape(k * m, d)
            if dtype != torch.float32:
                flat = torch.cat([flat, torch.ones(k * m, 1, device=flat.device)], dim=1)
            self._desc_t[dtype] = flat.t().to(dtype).contiguous()
        return self._desc_t[dtype]

    @classmethod
    def stack(cls, feats: Sequence[Features], dim: int | None = None, device: str = "cpu") -> "PaddedFeatures":
        k = len(feats)
        if dim is None:
            dim = next((f.dim for f in feats if len(f)), feats[0].descriptors.shape[1] if k else 1)
        m = max([len(f) for f in feats] + [1])
        xy = np.zeros((k, m, 2), np.float32)
        desc = np.zeros((k, m, dim), np.float32)
        score = np.zeros((k, m), np.float32)
        valid = np.zeros((k, m), bool)
        for i, f in enumerate(feats):
            n = len(f)
            if n == 0:
                continue
            if f.descriptors.shape[1] != dim:
                raise ValueError(f"reference {i} has {f.descriptors.shape[1]}-D descriptors, expected {dim}-D")
            xy[i, :n] = f.keypoints
            desc[i, :n] = f.descriptors
            score[i, :n] = f.scores
            valid[i, :n] = True
        t = lambda a: torch.from_numpy(a).to(device)  # noqa: E731
        return cls(t(xy), t(desc), t(score), t(valid))

    def __len__(self) -> int:
        return int(self.xy.shape[0])


def _gaussian_kernel(sigma_bins: float) -> torch.Tensor:
    radius = max(1, int(math.ceil(3 * sigma_bins)))
    x = torch.arange(-radius, radius + 1, dtype=torch.float32)
    k = torch.exp(-0.5 * (x / sigma_bins) ** 2)
    return k / k.sum()


# A bfloat16 matmul rounds its output to 8 significant bits: 0.004 near a cosine of 0.9, enough for near-ties
# between candidates to come out equal. With one more descriptor dimension (-c in the query, 1 in the
# references) the matmul returns cosine - c instead, a number near zero where bfloat16 steps are 4-16x finer, at
# no extra cost; the ranking does not change.
_LOW_PRECISION_OFFSET = 0.8
# rounding of the inputs (~3e-4 on a 64-D cosine) and of the output (1e-3 near 0.2) together stay below this
_LOW_PRECISION_TOLERANCE = 2e-3
# size of one block of similarities on a CPU (measured best of 4-32 MB for K = 10 and 50 at 1,024 keypoints)
_BLOCK_BYTES = 16 << 20


def _band_matrix(kernel: torch.Tensor, n: int) -> torch.Tensor:
    """(n, n) matrix B with (B @ v)[i] = sum_j kernel[j - i + r] v[j]: a zero-padded 1-D convolution."""
    r = kernel.numel() // 2
    offset = torch.arange(n)[None, :] - torch.arange(n)[:, None] + r
    inside = (offset >= 0) & (offset < kernel.numel())
    return torch.where(inside, kernel[offset.clamp(0, kernel.numel() - 1)], torch.zeros(()))


def _matmul_dtype(precision: str, device: str) -> torch.dtype:
    """bfloat16 halves the descriptor matmul's cost where the CPU has native bf16 (AMX/AVX512-BF16) or on CUDA;
    nearest-neighbour choices barely change at its 3 significant digits."""
    if precision == "float32":
        return torch.float32
    if precision == "bfloat16":
        return torch.bfloat16
    if device.startswith("cuda"):
        return torch.bfloat16
    try:
        native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        native = False
    return torch.bfloat16 if native else torch.float32


def _onnx_nearest(threads: int):
    """An ONNX Runtime session that gives, for a query (N, D) and a block of references (B*M, D), each query
    point's `count` most similar reference points in every one of the B references: outputs (N, B, count)
    cosines and indices. Its matmul (MLAS) is 2-3x faster than torch's on an AMD CPU, and the similarities
    never leave it. None where ONNX Runtime is not installed."""
    try:
        import onnxruntime as ort
        from onnx import TensorProto, helper
    except ImportError:
        return None
    f32, i64 = TensorProto.FLOAT, TensorProto.INT64
    graph = helper.make_graph(
        [helper.make_node("Gemm", ["query", "refs"], ["sim"], transB=1),
         helper.make_node("Reshape", ["sim", "shape"], ["sim3"]),
         helper.make_node("TopK", ["sim3", "count"], ["value", "index"], axis=-1, largest=1, sorted=0)],
        "nearest",
        [helper.make_tensor_value_info("query", f32, ["n", "d"]),
         helper.make_tensor_value_info("refs", f32, ["bm", "d"]),
         helper.make_tensor_value_info("shape", i64, [3]), helper.make_tensor_value_info("count", i64, [1])],
        [helper.make_tensor_value_info("value", f32, ["n", "b", "c"]),
         helper.make_tensor_value_info("index", i64, ["n", "b", "c"])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # the keep-alive shares the cores
    so.log_severity_level = 3
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])


class HistogramOfShifts:
    """Batched HoS with fixed parameters. Call `compare(query, refs)`; refs are Features or PaddedFeatures."""

    def __init__(self, cfg: HosConfig, device: str = "cpu"):
        # unset matching keys take the default extractor's values; callers that know the extractor pass
        # `cfg.for_extractor(name)`
        self.cfg = cfg.for_extractor("xfeat")
        self.device = device
        s = cfg.sigma_px / cfg.bin_px
        self._kernel = _gaussian_kernel(s).to(device) if s > 0.05 else None
        self.dtype = _matmul_dtype(cfg.precision, device)
        # ONNX Runtime for the float32 nearest neighbours on a CPU (torch's threads: the caller's setting)
        self._onnx = _onnx_nearest(torch.get_num_threads()) if cfg.runtime == "auto" and device == "cpu" \
            and self.dtype == torch.float32 else None
        self.runtime = "onnxruntime" if self._onnx is not None else "torch"
        self._blur_cache: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]] = {}

    def _blur_matrices(self, ny: int, nx: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The separable Gaussian blur as two banded matrices (zero outside the histogram): on a CPU two small
        matmuls take a tenth of the time of the equivalent convolutions."""
        key = (ny, nx)
        if key not in self._blur_cache:
            self._blur_cache[key] = (_band_matrix(self._kernel, ny).to(self.device),
                                     _band_matrix(self._kernel, nx).t().contiguous().to(self.device))
        return self._blur_cache[key]

    def compare(self, query: Features, refs: Sequence[Features] | PaddedFeatures) -> list[ShiftResult]:
        padded = refs if isinstance(refs, PaddedFeatures) else PaddedFeatures.stack(
            refs, dim=query.dim if len(query) else None, device=self.device)
        k = len(padded)
        if k == 0:
            return []
        if len(query) == 0 or not bool(padded.valid.any()):
            return [ShiftResult(0.0, None, None, 0)] * k
        if padded.desc.shape[2] != query.dim:
            raise ValueError(f"query has {query.dim}-D descriptors, references {padded.desc.shape[2]}-D")
        with torch.inference_mode():
            return self._compare(query, padded)

    def mutual_matches(self, query: Features, ref: Features) -> tuple[np.ndarray, np.ndarray]:
        """One-to-one matches between a query and one reference: mutual nearest neighbours with cosine at least
        `min_similarity`, whatever `neighbours` says (geometry needs a single partner per point). Returns the
        matched keypoint indices into the query and into the reference, (P,) each."""
        none = np.zeros(0, np.int64)
        if len(query) == 0 or len(ref) == 0:
            return none, none
        if ref.dim != query.dim:
            raise ValueError(f"query has {query.dim}-D descriptors, the reference {ref.dim}-D")
        padded = PaddedFeatures.stack([ref], dim=query.dim, device=self.device)
        with torch.inference_mode():
            q_idx, r_idx, ok = self._mutual_matches(torch.from_numpy(query.descriptors).to(self.device), padded)
        keep = ok[0]
        return q_idx[0][keep].cpu().numpy(), r_idx[0][keep].cpu().numpy()

    def _similarity_blocks(self, qdesc: torch.Tensor, ref: PaddedFeatures):
        """(k0, k1, (N, k1 - k0, M) cosine similarities) for consecutive blocks of references (minus
        `_LOW_PRECISION_OFFSET` in low precision). A block takes about `_BLOCK_BYTES`: on a CPU the full
        (N, K, M) product of a global search is 100 MB (K = 50 at 1,024 keypoints), and writing it, then reading
        it back for the reductions, costs more than the arithmetic. Padded reference rows have zero descriptors,
        so they score 0 and are removed by the validity checks; no masked copy is needed."""
        n = qdesc.shape[0]
        k, m = ref.valid.shape
        qmat = qdesc
        if self.dtype != torch.float32:
            qmat = torch.cat([qdesc, torch.full((n, 1), -_LOW_PRECISION_OFFSET, device=self.device)], dim=1)
        qmat = qmat.to(self.dtype)
        desc_t = ref.desc_t(self.dtype)
        per_ref = max(1, n * m * qmat.element_size())
        step = k if self.device.startswith("cuda") else max(1, _BLOCK_BYTES // per_ref)
        for k0 in range(0, k, step):
            k1 = min(k, k0 + step)
            yield k0, k1, torch.matmul(qmat, desc_t[:, k0 * m:k1 * m]).view(n, k1 - k0, m)

    def _exact_similarity(self, qdesc: torch.Tensor, q_idx: torch.Tensor, ref: PaddedFeatures,
                          r_idx: torch.Tensor) -> torch.Tensor:
        """float32 cosine of each chosen pair (K, V): for the threshold and the low-precision tie-break."""
        d = qdesc.shape[1]
        rdesc = torch.gather(ref.desc, 1, r_idx[..., None].expand(*r_idx.shape, d))
        return (qdesc[q_idx] * rdesc).sum(-1)

    def _mutual_matches(self, qdesc: torch.Tensor, ref: PaddedFeatures):
        """Mutual nearest neighbours: query index (K, N), reference index (K, N), kept (K, N)."""
        dev = self.device
        n = qdesc.shape[0]
        k, m = ref.valid.shape
        best_q = torch.empty(k, n, dtype=self.dtype, device=dev)
        q2r = torch.empty(k, n, dtype=torch.long, device=dev)
        col_max = torch.empty(k, m, dtype=self.dtype, device=dev)
        for k0, k1, sim in self._similarity_blocks(qdesc, ref):
            v, i = sim.max(dim=2)  # (N, k1 - k0): each query point's best reference point
            best_q[k0:k1], q2r[k0:k1] = v.t(), i.t()
            col_max[k0:k1] = sim.amax(dim=0)  # best similarity of each reference keypoint to any query keypoint
            del sim  # freed before the next block is made, so its memory is reused
        q_idx = torch.arange(n, device=dev).expand(k, n)
        low_precision = self.dtype != torch.float32
        # in low precision, a query point within rounding of the column's best still claims the reference point;
        # the exact tie-break below keeps the truly closest claimant
        tolerance = _LOW_PRECISION_TOLERANCE if low_precision else 0.0
        mutual = best_q.float() >= torch.gather(col_max, 1, q2r).float() - tolerance
        exact = self._exact_similarity(qdesc, q_idx, ref, q2r) if low_precision else best_q  # float32: exact
        mutual &= exact >= self.cfg.min_similarity
        mutual &= torch.gather(ref.valid, 1, q2r)
        if low_precision:
            # several query points can claim one reference point: keep only the truly closest (as float32 does)
            claim = torch.where(mutual, exact, torch.full_like(exact, -2.0))
            best_claim = torch.full((k, m), -2.0, device=dev).scatter_reduce(1, q2r, claim, "amax")
            mutual &= claim >= torch.gather(best_claim, 1, q2r)
        return q_idx, q2r, mutual

    def _nearest_blocks(self, qdesc: torch.Tensor, ref: PaddedFeatures, count: int):
        """(k0, k1, cosines (N, k1 - k0, count), indices) of each query point's `count` nearest points in each
        reference of consecutive blocks: in ONNX Runtime where it runs, else from torch's blocks of similarities."""
        if self._onnx is None:
            for k0, k1, sim in self._similarity_blocks(qdesc, ref):
                yield k0, k1, *sim.topk(count, dim=2, sorted=False)
                del sim  # freed before the next block is made, so its memory is reused
            return
        n = qdesc.shape[0]
        k, m = ref.valid.shape
        query = np.ascontiguousarray(qdesc.numpy())
        flat = np.ascontiguousarray(ref.desc.reshape(k * m, -1).numpy())
        step = max(1, _BLOCK_BYTES // max(1, n * m * 4))
        for k0 in range(0, k, step):
            k1 = min(k, k0 + step)
            v, i = self._onnx.run(None, {"query": query, "refs": flat[k0 * m:k1 * m],
                                         "shape": np.array([n, k1 - k0, m], np.int64),
                                         "count": np.array([count], np.int64)})
            yield k0, k1, torch.from_numpy(v), torch.from_numpy(i)

    def _nearest_matches(self, qdesc: torch.Tensor, ref: PaddedFeatures, count: int):
        """Each query point with its `count` nearest reference points (no mutual check): (K, N*count) each."""
        n = qdesc.shape[0]
        k, m = ref.valid.shape
        count = min(count, m)
        r_idx = torch.empty(k, n, count, dtype=torch.long, device=self.device)
        value = torch.empty(k, n, count, dtype=self.dtype, device=self.device)
        for k0, k1, v, i in self._nearest_blocks(qdesc, ref, count):  # v, i: (N, k1 - k0, count)
            value[k0:k1], r_idx[k0:k1] = v.permute(1, 0, 2), i.permute(1, 0, 2)
        r_idx = r_idx.view(k, n * count)
        q_idx = torch.arange(n, device=self.device).repeat_interleave(count).expand(k, n * count)
        # float32: the matmul's own values are the cosines (gathering every chosen pair's descriptors again, 125 MB
        # for a stage-2 search over 60 nodes, took longer than the matmul); low precision: recomputed exactly
        exact = value.view(k, n * count) if self.dtype == torch.float32 else \
            self._exact_similarity(qdesc, q_idx, ref, r_idx)
        ok = exact >= self.cfg.min_similarity
        ok &= torch.gather(ref.valid, 1, r_idx)
        return q_idx, r_idx, ok

    def _compare(self, query: Features, ref: PaddedFeatures) -> list[ShiftResult]:
        cfg = self.cfg
        dev = self.device
        qxy = torch.from_numpy(query.keypoints).to(dev)  # (N, 2)
        qdesc = torch.from_numpy(query.descriptors).to(dev)  # (N, D)
        qscore = torch.from_numpy(query.scores).to(dev)  # (N,)
        k = len(ref)

        if cfg.neighbours == 1:
            q_idx, r_idx, ok = self._mutual_matches(qdesc, ref)
        else:
            q_idx, r_idx, ok = self._nearest_matches(qdesc, ref, cfg.neighbours)
        rxy = torch.gather(ref.xy, 1, r_idx[..., None].expand(*r_idx.shape, 2))  # (K, V, 2)
        shift = qxy[q_idx] - rxy  # (K, V, 2) input pixels
        weight = (qscore[q_idx] + torch.gather(ref.score, 1, r_idx)) * ok

        # histogram in working-resolution pixels, so the config's bins mean the same at any input size
        sx, sy = query.scale
        bx, by = cfg.bin_px * sx, cfg.bin_px * sy
        nx = 2 * int(math.ceil(cfg.max_shift_x_px / cfg.bin_px)) + 1
        ny = 2 * int(math.ceil(cfg.max_shift_y_px / cfg.bin_px)) + 1
        ix = torch.round(shift[..., 0] / bx).long() + nx // 2
        iy = torch.round(shift[..., 1] / by).long() + ny // 2
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & ok
        flat = torch.where(inside, iy * nx + ix, torch.zeros_like(ix))
        hist = torch.zeros(k, ny * nx, device=dev)
        hist.scatter_add_(1, flat, weight * inside)
        if self._kernel is not None:
            blur_y, blur_x = self._blur_matrices(ny, nx)
            hist = torch.matmul(blur_y, torch.matmul(hist.view(k, ny, nx), blur_x))
        hist = hist.reshape(k, ny * nx)
        peak_val, peak_idx = hist.max(dim=1)
        px = ((peak_idx % nx) - nx // 2).float() * bx  # (K,)
        py = ((peak_idx // nx) - ny // 2).float() * by

        # sub-bin refinement: weighted mean of the votes within the radius of the peak (elliptic in input pixels)
        rad_x, rad_y = cfg.refine_radius_px * sx, cfg.refine_radius_px * sy
        near = (((shift[..., 0] - px[:, None]) / rad_x) ** 2 + ((shift[..., 1] - py[:, None]) / rad_y) ** 2) <= 1.0
        w_near = weight * (near & inside)
        w_sum = w_near.sum(dim=1)
        safe = w_sum.clamp_min(1e-12)
        rdx = (w_near * shift[..., 0]).sum(1) / safe
        rdy = (w_near * shift[..., 1]).sum(1) / safe
        n_matches = inside.sum(dim=1)

        out = []
        for i, (val, cnt, ws, dx, dy) in enumerate(zip(peak_val.tolist(), n_matches.tolist(), w_sum.tolist(),
                                                       rdx.tolist(), rdy.tolist())):
            if cnt < cfg.min_matches or ws <= 0:
                out.append(ShiftResult(0.0, None, None, int(cnt)))
            else:
                out.append(ShiftResult(float(val), float(dx), float(dy), int(cnt), float(ws)))
        return out


def histogram_of_shifts(query: Features, refs: Sequence[Features], cfg: HosConfig | None = None) -> list[ShiftResult]:
    """One-shot convenience wrapper around HistogramOfShifts."""
    return HistogramOfShifts(cfg or HosConfig()).compare(query, refs)
