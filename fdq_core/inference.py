"""An exported policy (.pt2, or .onnx) ready for single-observation inference, without ROS.

Why its own module: the policy node, the in-process evaluators and the latency benchmark all run the
same loaded policy; the flat numpy/torch programs traced from the exported graph are what make one
call ~25 us instead of ~150 us. An .onnx policy (fdq-export --format onnx) runs on ONNX Runtime, its
input and output bound once to the same preallocated buffers.
"""

from __future__ import annotations

import functools
import operator
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from fdq_core.export import (
    ONNX_INPUT,
    ONNX_OUTPUT,
    PolicyFileError,
    is_onnx_path,
    load_onnx_policy,
    load_policy,
)


def _np_expand(x: Any, sizes: Sequence[int]) -> Any:
    off = len(sizes) - x.ndim
    shape = tuple(x.shape[i - off] if s == -1 else s for i, s in enumerate(sizes))
    return x if shape == x.shape else np.broadcast_to(x, shape)


def _np_unsqueeze(x: Any, d: int) -> Any:
    d = d if d >= 0 else d + x.ndim + 1
    return x.reshape(x.shape[:d] + (1,) + x.shape[d:])


def _mm(a: Any, b: Any) -> Any:
    """matmul (with batch broadcasting) without BLAS."""
    if a.ndim == 1 or b.ndim == 1:
        return np.matmul(a, b)
    return np.einsum("...ij,...jk->...ik", a, b)


def _np_clamp(x: Any, lo: float | None = None, hi: float | None = None) -> Any:
    return np.clip(x, -np.inf if lo is None else lo, np.inf if hi is None else hi).astype(x.dtype, copy=False)


def _np_slice(x: Any, dim: int = 0, start: int | None = None, end: int | None = None, step: int = 1) -> Any:
    """aten.slice (the SAC/CQL actor's mean half of its output); Python slicing clips like torch's."""
    return x[(slice(None),) * (dim % x.ndim) + (slice(start, end, step),)]


def _np_gather(x: Any, dim: int, index: Any) -> Any:
    """torch.gather: reads x only within index's extent in the other dimensions (no broadcasting)."""
    dim %= x.ndim
    window = tuple(slice(None) if d == dim else slice(0, s) for d, s in enumerate(index.shape))
    return np.take_along_axis(x[window], index, axis=dim)


def _np_argmax(x: Any, dim: int | None = None, keepdim: bool = False) -> Any:
    """torch.argmax: the first maximum, as int64 (numpy's argmax also takes the first)."""
    return np.argmax(x, axis=dim, keepdims=keepdim).astype(np.int64, copy=False)


# Shape arithmetic a batch-polymorphic export traces as Python operators on symbolic sizes (BCQ's
# policy: latents x batch rows); the same functions on the concrete ints in both backends.
_SHAPE_OPS: dict[Any, Callable[..., Any]] = {f: f for f in (operator.mul, operator.add, operator.sub, operator.floordiv)}

# aten op (as exported by torch.export for an MLP policy) -> numpy equivalent, default arguments only.
_NUMPY_OPS: dict[str, Callable[..., Any]] = {
    "aten.sub.Tensor": np.subtract, "aten.add.Tensor": np.add, "aten.mul.Tensor": np.multiply,
    "aten.div.Tensor": np.divide, "aten.unsqueeze.default": lambda x, d: _np_unsqueeze(x, d), "aten.expand.default": _np_expand,
    # Products through einsum's own loops, not BLAS: as fast for these sizes, and OpenBLAS' worker
    # threads (not limited by torch.set_num_threads) cost ~0.5 ms per wake-up in a busy executor.
    "aten.baddbmm.default": lambda bias, a, b: bias + _mm(a, b), "aten.addmm.default": lambda bias, a, b: bias + _mm(a, b),
    "aten.mm.default": lambda a, b: _mm(a, b), "aten.bmm.default": lambda a, b: _mm(a, b),
    "aten.matmul.default": lambda a, b: _mm(a, b),
    "aten.linear.default": lambda x, w, b=None: _mm(x, w.T) if b is None else _mm(x, w.T) + b,
    "aten.t.default": np.transpose, "aten.permute.default": np.transpose,
    "aten.relu.default": lambda x: np.maximum(x, x.dtype.type(0)), "aten.tanh.default": np.tanh,
    "aten.sigmoid.default": lambda x: 1 / (1 + np.exp(-x)),
    "aten.select.int": lambda x, dim, i: x[(slice(None),) * (dim % x.ndim) + (i,)],
    "aten.clamp.default": _np_clamp, "aten.view.default": np.reshape, "aten.reshape.default": np.reshape,
    "aten.squeeze.dim": np.squeeze, "aten.slice.Tensor": _np_slice,
    # BCQ's policy: a decoder over a latent set, the perturbation actor, then the argmax of Q.
    "aten.sym_size.int": lambda x, d: x.shape[d], "aten.cat.default": lambda xs, dim=0: np.concatenate(xs, axis=dim),
    "aten.argmax.default": _np_argmax, "aten.gather.default": _np_gather,
}


_PRODUCTS = ("aten.baddbmm.default", "aten.addmm.default", "aten.mm.default", "aten.bmm.default",
             "aten.matmul.default", "aten.linear.default")
# Above this many multiply-adds per action einsum's own loops lose to torch's GEMM: BCQ's policy at
# (256, 256) (~22M: 100 latents through decoder, perturbation actor and critic) runs ~3x slower in
# numpy than in the torch graph; a default MLP actor (~70k) runs faster in numpy.
NUMPY_MAX_MACS = 1_000_000


def product_macs(gm: Any, obs_dim: int) -> int | None:
    """Multiply-adds of the graph's products for one observation (None: no numpy graph). Why: auto
    picks numpy or torch by this count, a property of the graph, not a timing, so the same file
    always runs on the same backend."""
    count = [0]

    def counted(name: str) -> Callable[..., Any]:
        op = _NUMPY_OPS[name]

        def run(*args: Any) -> Any:
            out = op(*args)
            x = args[0] if name in ("aten.linear.default", "aten.mm.default", "aten.bmm.default",
                                    "aten.matmul.default") else args[1]
            count[0] += int(np.prod(np.shape(out))) * int(np.shape(x)[-1])
            return out
        return run

    fast = flat_program(gm, "numpy", ops={**_NUMPY_OPS, **{name: counted(name) for name in _PRODUCTS}})
    if fast is None:
        return None
    try:
        fast(np.zeros((1, obs_dim), dtype=np.float32))
    except Exception:  # noqa: BLE001 - a graph the numpy ops cannot run: no count
        return None
    return count[0]


def _node_function(node: Any, backend: str, numpy_ops: dict[str, Callable[..., Any]]) -> Callable[..., Any] | None:
    """What the flat program calls for a call_function node: a shape op, the aten op itself, or
    (backend "numpy") its numpy equivalent; None for an op or arguments it does not map."""
    if node.target in _SHAPE_OPS:
        return _SHAPE_OPS[node.target]
    if backend != "numpy":
        return getattr(node.target, "_op", None)
    if node.kwargs or str(node.target) in ("aten.sub.Tensor", "aten.add.Tensor") and len(node.args) > 2:
        return None  # alpha / out / memory-format arguments: not mapped
    return numpy_ops.get(str(node.target))


def flat_program(gm: Any, backend: str = "torch", ops: dict[str, Callable[..., Any]] | None = None) \
        -> Callable[[Any], Any] | None:
    """The exported program's graph as one flat Python function of a (B, obs_dim) input, or None.

    Why: calling the unlifted `torch.export` module costs 3-4x the arithmetic of a small MLP (pytree
    flattening, input guards, module attribute lookups per call). This compiles the same aten ops, in
    the same order, on the same tensors into straight-line code; LoadedPolicy checks it returns
    bit-identical outputs before using it. The input guards are skipped: the caller owns the input
    buffer and its shape. backend="numpy" maps each aten op to its numpy equivalent (a float32 numpy
    input; lower per-op overhead than torch for a small MLP); only the ops in _NUMPY_OPS with
    default arguments are known, anything else returns None. LoadedPolicy accepts it only within
    float32 rounding of the exported module (matmuls sum in another order: not bit-identical).
    `ops` replaces the numpy op table (product_macs counts the products through it).
    """
    numpy_ops = _NUMPY_OPS if ops is None else ops

    env: dict[str, Any] = {}
    names: dict[Any, str] = {}
    lines: list[str] = []
    placeholder = None

    def const(value: Any) -> str:
        key = f"k{len(env)}"
        env[key] = value
        return key

    def arg(a: Any) -> str:
        if isinstance(a, torch.fx.Node):
            return names[a]
        if isinstance(a, (list, tuple)):
            if any(isinstance(v, torch.fx.Node) for v in a):
                inner = ", ".join(arg(v) for v in a)
                return f"[{inner}]" if isinstance(a, list) else f"({inner},)"
            return const(a)
        return const(a)

    try:
        for node in gm.graph.nodes:
            if node.op == "placeholder":
                if placeholder is not None:
                    return None
                placeholder = names[node] = "x"
            elif node.op == "get_attr":
                obj = functools.reduce(getattr, str(node.target).split("."), gm)
                if not isinstance(obj, torch.Tensor):
                    return None
                names[node] = const(obj.detach().cpu().numpy().copy() if backend == "numpy" else obj)
            elif node.op == "call_module":
                if node.target != "_guards_fn":
                    return None
                names[node] = const(None)
            elif node.op == "call_function":
                fn = _node_function(node, backend, numpy_ops)
                if fn is None:
                    return None
                args = [arg(a) for a in node.args] + [f"{k}={arg(v)}" for k, v in node.kwargs.items()]
                names[node] = f"v{len(lines)}"
                lines.append(f"    {names[node]} = {const(fn)}({', '.join(args)})")
            elif node.op == "output":
                out = node.args[0]
                while isinstance(out, (list, tuple)) and len(out) == 1:
                    out = out[0]
                if not isinstance(out, torch.fx.Node):
                    return None
                lines.append(f"    return {names[out]}")
            else:
                return None
        if placeholder is None or not lines or not lines[-1].startswith("    return"):
            return None
        code = "def run(x):\n" + "\n".join(lines) + "\n"
        exec(compile(code, "<fdq policy graph>", "exec"), env)  # noqa: S102 - code generated from the graph above
        return env["run"]
    except Exception:  # noqa: BLE001 - unknown graph shape: the caller keeps the exported module
        return None


class LoadedPolicy:
    """An exported policy ready for single-observation inference without allocation per call.

    `obs` is a preallocated float32 numpy view of the input tensor: write the observation into it,
    call `infer()`, read the float64 action.

    The backend follows the file: a .pt2 runs on numpy, torch or module (auto: see below); an .onnx
    (fdq-export --format onnx) on onnxruntime, the only backend for it (auto picks it).
    """

    BACKENDS = ("auto", "numpy", "torch", "module", "onnxruntime")
    PT2_BACKENDS = ("numpy", "torch", "module")
    module: Any  # the exported torch module as loaded (None for an .onnx policy)
    metadata: dict[str, Any]

    def __init__(self, path: str | os.PathLike, num_threads: int = 1, backend: str = "auto") -> None:
        if backend not in self.BACKENDS:
            raise ValueError(f"inference backend {backend!r}: use one of {self.BACKENDS}")
        self.path = str(path)
        onnx = is_onnx_path(self.path)
        if onnx and backend in self.PT2_BACKENDS:
            raise ValueError(f"inference backend {backend!r} runs .pt2 programs; {self.path} is an ONNX model: "
                             "use onnxruntime (or auto)")
        if not onnx and backend == "onnxruntime":
            raise ValueError(f"inference backend onnxruntime serves .onnx policies, not {self.path}: export one "
                             "with `fdq-export RUN --format onnx --out policy.onnx` and serve that file")
        if num_threads > 0 and not onnx:
            torch.set_num_threads(int(num_threads))
        if not os.path.isfile(self.path):
            raise FileNotFoundError(f"policy file {self.path} does not exist: export one with the trainer "
                                    "(policy.pt2 in its output directory) or fdq-export")
        self.product_macs: int | None = None
        if onnx:
            self._load_onnx(num_threads)
            return
        self.module, self.metadata = load_policy(self.path)  # verified: PolicyFileError if damaged
        self.obs_dim, self.act_dim = self._dims()
        self._torch = torch
        self._obs_t = torch.zeros(1, self.obs_dim, dtype=torch.float32)
        self._obs_np = self._obs_t.numpy()  # shares memory with the tensor
        self.obs = self._obs_np[0]
        self.action = np.zeros(self.act_dim, dtype=np.float64)
        self._forward: Callable[[], Any] = lambda: self.module(self._obs_t)
        self.backend = "module"
        # auto: the numpy graph (~25 us for the default MLP, products via einsum, no BLAS threads), else the
        # torch graph (~35 us, bit-identical), else the exported module as loaded (~120-200 us). A graph
        # with more than NUMPY_MAX_MACS of products (BCQ's) tries torch first: its GEMMs beat einsum.
        order = {"auto": ("numpy", "torch"), "numpy": ("numpy",), "torch": ("torch",), "module": ()}[backend]
        self.product_macs = product_macs(self.module, self.obs_dim) if backend == "auto" else None
        if self.product_macs is not None and self.product_macs > NUMPY_MAX_MACS:
            order = ("torch", "numpy")
        for name in order:
            fast = flat_program(self.module, name)
            if fast is not None and self._agrees(fast, name):
                arg: Any = self._obs_np if name == "numpy" else self._obs_t
                self._forward = functools.partial(fast, arg)
                self.backend = name
                break
        self.fast_path = self.backend != "module"
        self.infer()  # warm up (first call of an exported program is slower)

    def _dims(self) -> tuple[int, int]:
        try:
            return int(self.metadata["obs_dim"]), int(self.metadata["act_dim"])
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"policy file {self.path}: its metadata has no valid obs_dim/act_dim ({exc!r}): "
                                  "export it again with fdq-train or the trainer node") from exc

    def _load_onnx(self, num_threads: int) -> None:
        """An .onnx policy on ONNX Runtime: input and output bound once to preallocated buffers
        (`run_with_iobinding`: ~17 us of overhead per call for the default MLP against ~25 us for
        `run` with a feed dict, which allocates its outputs)."""
        import onnxruntime as ort  # type: ignore[import-untyped]  # no type information

        session, self.metadata = load_onnx_policy(self.path, num_threads)  # verified: PolicyFileError if damaged
        self.obs_dim, self.act_dim = self._dims()
        inputs, outputs = session.get_inputs(), session.get_outputs()
        shapes = [(i.name, i.shape[1:]) for i in inputs], [(o.name, o.shape[1:]) for o in outputs]
        if shapes != ([(ONNX_INPUT, [self.obs_dim])], [(ONNX_OUTPUT, [self.act_dim])]):
            raise PolicyFileError(f"policy file {self.path}: its graph takes {shapes[0]} and returns {shapes[1]}, "
                                  f"not {ONNX_INPUT} (batch, {self.obs_dim}) -> {ONNX_OUTPUT} (batch, {self.act_dim}) "
                                  "as its metadata says: export it again")
        self.module = None  # no torch program: the model is the file
        self.session = session
        self._obs_np = np.zeros((1, self.obs_dim), dtype=np.float32)
        self.obs = self._obs_np[0]
        self._out_np = np.zeros((1, self.act_dim), dtype=np.float32)
        self.action = np.zeros(self.act_dim, dtype=np.float64)
        binding = session.io_binding()  # OrtValues over the numpy buffers: no copy, no allocation per call
        binding.bind_ortvalue_input(ONNX_INPUT, ort.OrtValue.ortvalue_from_numpy(self._obs_np))
        binding.bind_ortvalue_output(ONNX_OUTPUT, ort.OrtValue.ortvalue_from_numpy(self._out_np))
        self._forward = functools.partial(session.run_with_iobinding, binding)
        self.backend = "onnxruntime"
        self.fast_path = True
        self.infer()  # warm up

    def _agrees(self, fast: Callable[[Any], Any], backend: str) -> bool:
        """The flat program gives the exported module's outputs (bit-identical for torch, float32
        rounding for numpy: |error| <= 1e-5 of the action range, growing with extreme inputs) on random,
        in-distribution (the normaliser's mean +- std) and extreme inputs."""
        torch = self._torch
        gen = torch.Generator().manual_seed(0)
        mean = getattr(self.module, "mean", None)  # DeployablePolicy's normaliser: inputs like the data's
        std = getattr(self.module, "std", None)
        in_dist = isinstance(mean, torch.Tensor) and isinstance(std, torch.Tensor) \
            and tuple(mean.shape) == tuple(std.shape) == (self.obs_dim,)
        with torch.inference_mode():
            for scale in (0.0, 0.1, 1.0, 10.0, 1e4):
                for k in range(6):
                    x = torch.randn(1, self.obs_dim, generator=gen) * scale
                    if in_dist and k % 2:
                        x = mean + std * x
                    try:
                        ref = self.module(x)
                        if backend == "numpy":
                            got = np.asarray(fast(x.numpy()))
                            if got.shape != tuple(ref.shape) or got.dtype != np.float32 or \
                                    not np.allclose(got, ref.numpy(), rtol=1e-5, atol=1e-5 * max(1.0, scale)):
                                return False
                        elif not torch.equal(fast(x), ref):
                            return False
                    except Exception:  # noqa: BLE001 - any failure: use the exported module as is
                        return False
        return True

    def infer(self) -> np.ndarray:
        """Action for the observation in `self.obs` (float64, reused buffer)."""
        if self.backend == "numpy":
            self.action[:] = self._forward()[0]
            return self.action
        if self.backend == "onnxruntime":
            self._forward()
            self.action[:] = self._out_np[0]
            return self.action
        with self._torch.inference_mode():
            out = self._forward()
        self.action[:] = out.numpy()[0]
        return self.action

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Raw observation (obs_dim,) -> action (act_dim,) float64 (a copy)."""
        self.obs[:] = obs
        return self.infer().copy()

