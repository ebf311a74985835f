"""Split a stage's small vector rows into components before AOTInductor compiles it.

The shading stages work on rows of 3-vectors: positions, normals and colours of shape (N, 3),
uv pairs (N, 2), weights (N, 1). Inductor's C++ backend vectorizes a loop along its innermost,
contiguous index only; for an (N, 3) tensor that index runs over the row's 3 entries, so the
whole fused loop is emitted as scalar code, and a row sum or a `cat` along the row becomes a
chain of index computations and selects. Written with one (N,) tensor per component, the same
math vectorizes along N (a triangle-sampling kernel through torch.compile on the 2-core
AVX-512 CPU: 15.2 ns per row as (N, 3) tensor ops, 8.2 ns after this pass, 7.1 ns written by
hand with (N,) components between a load and a store of (N, 3) rows;
`python benchmarks/stage_components.py`).

`split(graph)` rewrites an exported graph (core ATen, after `run_decompositions`) that way:

- every (N, K) node (K <= MAX_K, N the dynamic batch size) that an elementwise op, a dtype
  conversion, a `cat` or `slice` along the row, columns picked at constant indices (the
  `index_select` by `(arange(3) + 1) % 3` that torch.cross decomposes into), an `unsqueeze`,
  `expand` of a column, `full_like` or a row gather from a small table produces is replaced by K
  component nodes of shape (N,);
- reductions along the row (`sum`, counts of a bool row included, 2-norm, `amax`, `any`,
  `mean`) become chains of component ops, `select` of a component and `squeeze` of an (N, 1)
  column become that component;
- any other consumer (a graph output, an op this pass does not know) gets the row tensor back,
  stacked from the components once, so the graph computes what it computed before.

Each such stack is a separate loop of inductor's CPU code writing one column after another
(its `cat` lowering), read back by strided loads: the constant-index columns, dtype conversions,
counts and squeezes were the readers left in the renderer's stages, and splitting them too took
the Cornell box's hit stage from 34-37 to 21-26 ns per row and the Veach scene's light stage
from 80 to 57 (split-clang, 2-core AVX-512 EPYC, alternated processes).

The values are the same operations on the same numbers, except that a row sum adds its entries
left to right and a 2-norm is sqrt(sum of squares), which can round an ulp away from ATen's
kernels (tests/test_components.py compares split and unsplit graphs, the renderer's stages
included, to float32 rounding). The stage's outputs keep their names, so the exported program's
signature stays valid.
"""
from __future__ import annotations

import torch
from torch.fx import Graph, Node

aten = torch.ops.aten
MAX_K = 4   # rows up to this width are split (3-vectors, uv pairs, (N, 1) weights)
_BIG = 1 << 62  # a slice end at least this large means "to the end"

# elementwise ops: one output per component, arguments broadcast entry by entry
_POINTWISE = {
    aten.add.Tensor, aten.add.Scalar, aten.sub.Tensor, aten.sub.Scalar, aten.mul.Tensor,
    aten.mul.Scalar, aten.div.Tensor, aten.div.Scalar, aten.div.Tensor_mode, aten.where.self,
    aten.clamp.default, aten.clamp.Tensor, aten.clamp_min.default, aten.clamp_max.default,
    aten.abs.default, aten.neg.default, aten.sqrt.default, aten.rsqrt.default,
    aten.reciprocal.default, aten.exp.default, aten.log.default, aten.sin.default,
    aten.cos.default, aten.sign.default, aten.pow.Tensor_Scalar, aten.pow.Tensor_Tensor,
    aten.minimum.default, aten.maximum.default, aten.gt.Scalar, aten.gt.Tensor, aten.ge.Scalar,
    aten.ge.Tensor, aten.lt.Scalar, aten.lt.Tensor, aten.le.Scalar, aten.le.Tensor,
    aten.eq.Scalar, aten.eq.Tensor, aten.ne.Scalar, aten.ne.Tensor, aten.bitwise_and.Tensor,
    aten.bitwise_or.Tensor, aten.bitwise_xor.Tensor, aten.bitwise_not.default,
    aten.logical_and.default, aten.logical_or.default, aten.logical_not.default,
    aten.isinf.default, aten.isnan.default, aten.nextafter.default, aten.floor.default,
    aten.ceil.default, aten.trunc.default, aten.fmod.Scalar, aten.remainder.Scalar,
    aten.alias.default, aten.clone.default, aten.atan2.default, aten.exp2.default,
    aten.log2.default, aten.copysign.Tensor, aten.sigmoid.default, aten.tanh.default,
    aten.expm1.default, aten.log1p.default, aten.acos.default, aten.asin.default,
    aten.atan.default, aten.tan.default, aten.erf.default,
}


def _val(x):
    return x.meta.get("val") if isinstance(x, Node) else None


def _rows(x):
    """K when x is an (N, K) tensor node with the dynamic batch size N and K <= MAX_K."""
    v = _val(x)
    if isinstance(v, torch.Tensor) and v.ndim == 2 and isinstance(v.shape[0], torch.SymInt) \
            and isinstance(v.shape[1], int) and 1 <= v.shape[1] <= MAX_K:
        return v.shape[1]
    return None


def _last(dim) -> bool:
    """dim names the row (the last of two dimensions)."""
    return isinstance(dim, int) and dim in (1, -1)


_REDUCTIONS = (aten.sum.dim_IntList, aten.mean.dim, aten.amax.default, aten.any.dim,
               aten.linalg_vector_norm.default)


_INT_OPS = {aten.add.Tensor: lambda x, y: x + y, aten.add.Scalar: lambda x, y: x + y,
            aten.sub.Tensor: lambda x, y: x - y, aten.sub.Scalar: lambda x, y: x - y,
            aten.mul.Tensor: lambda x, y: x * y, aten.mul.Scalar: lambda x, y: x * y,
            aten.remainder.Scalar: lambda x, y: x % y, aten.remainder.Tensor: lambda x, y: x % y}


def _const_ints(x, depth: int = 0):
    """The values of an int64 index vector that the graph computes from constants alone (an
    arange and integer arithmetic, as torch.cross's decomposition builds (i + 1) % 3), or None.
    (Python's % rounds as torch.remainder: the sign of the divisor.)"""
    if isinstance(x, bool) or depth > 8:
        return None
    if isinstance(x, int):
        return x
    if not isinstance(x, Node) or x.op != "call_function" or x.kwargs.get("dtype", torch.int64) != torch.int64:
        return None
    t, a = x.target, x.args
    if t in (aten.arange.default, aten.arange.start, aten.arange.start_step) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in a):
        return list(range(*a))
    if t in _INT_OPS and len(a) == 2 and not x.kwargs:   # (no alpha: add(x, y, alpha=2) is x + 2 y)
        u, v = _const_ints(a[0], depth + 1), _const_ints(a[1], depth + 1)
        if u is None or v is None:
            return None
        if isinstance(u, int) and isinstance(v, int):
            return None  # (a 0-d result: not an index vector)
        us = u if isinstance(u, list) else [u] * len(v)
        vs = v if isinstance(v, list) else [v] * len(u)
        if len(us) != len(vs) or (t in (aten.remainder.Scalar, aten.remainder.Tensor) and 0 in vs):
            return None
        return [_INT_OPS[t](i, j) for i, j in zip(us, vs)]
    return None


class _Splitter:
    def __init__(self, graph: Graph):
        self.g = graph
        self.comps: dict = {}     # node -> its K component nodes, each (N,)
        self.cols: dict = {}      # node -> its columns selected from the row tensor
        self.stacked: dict = {}   # node -> its row tensor rebuilt from the components
        self.counts = {"split": 0, "reduced": 0, "stacked": 0}

    def op(self, target, args, kwargs=None) -> Node:
        return self.g.call_function(target, tuple(args), kwargs or {})

    def chain(self, target, parts) -> Node:
        out = parts[0]
        for p in parts[1:]:
            out = self.op(target, (out, p))
        return out

    def parts(self, x, k: int):
        """x's entries broadcast against k components: (list of k, batched) or None."""
        if not isinstance(x, Node):
            return [x] * k, False                            # a Python number
        if x in self.comps:
            c = self.comps[x]
            if len(c) not in (1, k):
                return None
            return (c * k if len(c) == 1 else c), True
        v = _val(x)
        if not isinstance(v, torch.Tensor):
            return None
        if v.ndim == 0:
            return [x] * k, False
        if v.ndim == 1 and isinstance(v.shape[0], int) and v.shape[0] in (1, k):  # e.g. (3,)
            return self.columns(x, 0, v.shape[0], keep=True) * (k // v.shape[0]), False
        if v.ndim == 2 and isinstance(v.shape[1], int) and v.shape[1] in (1, k):
            batched = isinstance(v.shape[0], torch.SymInt)
            if not batched and v.shape[0] != 1:
                return None
            return self.columns(x, 1, v.shape[1]) * (k // v.shape[1]), batched
        return None

    def columns(self, x: Node, dim: int, k: int, keep: bool = False) -> list:
        """x's entries along `dim` as select nodes (made once, at the first reader); keep: as
        (1,) slices instead, for a constant row whose entries must keep taking part in type
        promotion (a 0-d tensor does not: float32 rows times a float64 (3,) constant give
        float64, times a 0-d float64 tensor float32)."""
        if x not in self.cols:
            self.cols[x] = [self.op(aten.slice.Tensor, (x, dim, j, j + 1)) if keep else
                            self.op(aten.select.int, (x, dim, j)) for j in range(k)]
        return self.cols[x]

    def stack(self, x: Node, before: Node) -> Node:
        """x's row tensor, stacked from its components (once, before its first such reader)."""
        if x not in self.stacked:
            with self.g.inserting_before(before):
                cols = [self.op(aten.unsqueeze.default, (c, 1)) for c in self.comps[x]]
                self.stacked[x] = self.op(aten.cat.default, (cols, 1))
            self.stacked[x].meta["val"] = x.meta.get("val")
            self.counts["stacked"] += 1
        return self.stacked[x]

    # -- one node -----------------------------------------------------------------------------
    def visit(self, n: Node) -> None:
        k = _rows(n)
        with self.g.inserting_before(n):
            if k is not None:
                c = self.rows(n, k)
                if c is None and k == 1:
                    r = self.reduce(n)             # (a keepdim reduction: one component)
                    c = None if r is None else [r]
                if c is not None:
                    self.comps[n] = c
                    self.counts["split"] += 1
                    return
            else:
                r = self.reduce(n)
                if r is not None:
                    if isinstance(r, Node) and "val" not in r.meta:
                        r.meta["val"] = n.meta.get("val")
                    n.replace_all_uses_with(r)
                    self.counts["reduced"] += 1
                    return
        if n.target is aten._assert_tensor_metadata.default and n.args[0] in self.comps:
            self.g.erase_node(n)     # (a check of an intermediate that is no longer built)
            return
        self.read_rows(n)

    def read_rows(self, n: Node) -> None:
        """n reads the row tensors of its split arguments."""
        for a in list(n.all_input_nodes):
            if a in self.comps:
                n.replace_input_with(a, self.stack(a, n))

    def rows(self, n: Node, k: int):
        """The k components of the (N, k) node n, or None where this pass does not split n."""
        t, a, kw = n.target, n.args, n.kwargs
        if t in _POINTWISE:
            per, batched = [], False
            for x in list(a) + list(kw.values()):
                if isinstance(x, Node):
                    p = self.parts(x, k)
                    if p is None:
                        return None
                    per.append(p[0])
                    batched |= p[1]
            if not batched:
                return None          # (every argument broadcast: no (N,) component)
            out = []
            for j in range(k):
                it = iter([p[j] for p in per])
                aj = [next(it) if isinstance(x, Node) else x for x in a]
                kj = {key: (next(it) if isinstance(x, Node) else x) for key, x in kw.items()}
                out.append(self.op(t, aj, kj))
            return out
        if t is aten.slice.Tensor and not kw:
            x = a[0]
            dim, start, end, step = (list(a[1:]) + [0, 0, _BIG, 1][len(a) - 1:])[:4]
            kx = _rows(x)
            if kx is None or step != 1 or not isinstance(start, int) or not isinstance(end, int):
                return None
            p = self.parts(x, kx)
            if p is None or not p[1]:
                return None
            if dim == 0 and start == 0 and end >= _BIG:
                return p[0]
            return p[0][start:end] if _last(dim) else None
        if t is aten.unsqueeze.default and _last(a[1]):
            v = _val(a[0])
            if isinstance(v, torch.Tensor) and v.ndim == 1 and isinstance(v.shape[0], torch.SymInt):
                return [a[0]]
            return None
        if t is aten.cat.default and len(a) > 1 and _last(a[1]):
            out = []
            for x in a[0]:   # (pieces of other dtypes: cat promotes them, components would not)
                if _val(x) is None or _val(x).dtype != _val(n).dtype:
                    return None
                kx = _rows(x)
                p = None if kx is None else self.parts(x, kx)
                if p is None or not p[1]:
                    return None
                out += p[0]
            return out if len(out) == k else None
        if t is aten.expand.default and _rows(a[0]) == 1 and a[0] in self.comps:
            return self.comps[a[0]] * k
        if t is aten.full_like.default and a[0] in self.comps:
            return [self.op(t, (c,) + tuple(a[1:]), kw) for c in self.comps[a[0]]]
        if t is aten.index_select.default and _last(a[1]):   # columns picked by constant indices
            kx = _rows(a[0])
            p = None if kx is None else self.parts(a[0], kx)
            idx = _const_ints(a[2])
            if p is None or not p[1] or not isinstance(idx, list) or len(idx) != k or not all(0 <= i < kx for i in idx):
                return None
            return [p[0][i] for i in idx]        # (torch.cross decomposes into these: (i + 1) % 3 ...)
        if t is aten._to_copy.default and set(kw) <= {"dtype"} and len(a) == 1 and a[0] in self.comps:
            return [self.op(t, (c,), kw) for c in self.comps[a[0]]]   # (a dtype conversion, entry by entry)
        if t in (aten.index_select.default, aten.index.Tensor):   # rows gathered from a table
            v = _val(a[0])
            if not (isinstance(v, torch.Tensor) and v.ndim == 2 and v.shape[1] == k):
                return None
            cols = self.comps[a[0]] if a[0] in self.comps else self.columns(a[0], 1, k)
            if t is aten.index_select.default:
                return None if a[1] != 0 else [self.op(t, (c, 0, a[2])) for c in cols]
            if len(a[1]) != 1 or a[1][0] is None:
                return None
            return [self.op(t, (c, [a[1][0]])) for c in cols]
        return None

    def reduce(self, n: Node):
        """n as one (N,) node when it selects or reduces along the row of a split node."""
        t, a, kw = n.target, n.args, n.kwargs
        if not a or not isinstance(a[0], Node):
            return None
        if a[0] in self.comps:
            c = self.comps[a[0]]
        elif t in _REDUCTIONS and _rows(a[0]) is not None:   # (a row tensor from elsewhere)
            c = self.columns(a[0], 1, _rows(a[0]))
        else:
            return None
        if t is aten.select.int:
            return c[a[2]] if _last(a[1]) else None
        if t is aten.squeeze.dims and len(c) == 1 and list(a[1]) in ([1], [-1]):
            return c[0]                                    # (an (N, 1) column squeezed)
        if t not in _REDUCTIONS or kw.get("dtype") is not None:
            return None
        if t is aten.linalg_vector_norm.default:
            order, dims = (list(a[1:3]) + [2, None][len(a) - 1:])[:2]
            order, dims = kw.get("ord", order), kw.get("dim", dims)
        else:
            dims = a[1] if len(a) > 1 else kw.get("dim")
            order = None
        dims = [dims] if isinstance(dims, int) else dims
        if not (isinstance(dims, (list, tuple)) and len(dims) == 1 and _last(dims[0])):
            return None
        if t is aten.sum.dim_IntList and len(a) > 3:
            return None                                    # (a dtype argument)
        dtype = _val(a[0]).dtype
        if t is aten.any.dim:
            return self.chain(aten.bitwise_or.Tensor, c) if dtype == torch.bool else None
        if t is aten.amax.default:    # (exact in any dtype)
            return self.chain(aten.maximum.default, c)
        if t is aten.sum.dim_IntList and dtype == torch.bool:   # (a count: int64, as ATen's)
            return self.chain(aten.add.Tensor, [self.op(aten._to_copy.default, (p,), {"dtype": torch.int64})
                                                for p in c])
        if dtype not in (torch.float32, torch.float64):
            return None   # (half precision: ATen accumulates its sums in float32)
        if t is aten.sum.dim_IntList:
            return self.chain(aten.add.Tensor, c)
        if t is aten.mean.dim:
            return self.op(aten.div.Tensor, (self.chain(aten.add.Tensor, c), len(c)))
        if order != 2:
            return None
        return self.op(aten.sqrt.default,
                       (self.chain(aten.add.Tensor, [self.op(aten.mul.Tensor, (p, p)) for p in c]),))


def split(graph: Graph) -> dict:
    """Rewrite `graph` in place (see the module docstring). Returns counts: the nodes split,
    the reductions and selects replaced, the row tensors rebuilt for other readers."""
    s = _Splitter(graph)
    for n in list(graph.nodes):
        if n.op == "call_function":
            s.visit(n)
        elif n.op == "output":
            s.read_rows(n)
    graph.eliminate_dead_code()
    return s.counts


def split_program(ep):
    """A copy of the exported program `ep` in core ATen with its graph `split`; returns it with
    the counts. (The outputs the pass rebuilds get new nodes: the signature is renamed to them.)"""
    from torch.export.graph_signature import TensorArgument
    prog = ep.run_decompositions()
    gm = prog.graph_module
    out = next(n for n in gm.graph.nodes if n.op == "output")
    counts = split(gm.graph)
    for spec, node in zip(prog.graph_signature.output_specs, out.args[0]):
        if isinstance(spec.arg, TensorArgument) and isinstance(node, Node):
            spec.arg = TensorArgument(name=node.name)
    gm.graph.lint()
    gm.recompile()
    return prog, counts
