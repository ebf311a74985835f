"""mcrender.aot's flattening of stage arguments: specs, leaves and their inverse."""
from __future__ import annotations

from typing import NamedTuple

import pytest
import torch

from mcrender import aot
from mcrender.samplers.base import Slot
from mcrender.types import Rays


class _Pair(NamedTuple):
    a: torch.Tensor
    b: float


def _args():
    r = Rays.make(torch.zeros(4, 3), torch.ones(4, 3))
    return (r, _Pair(torch.arange(4.0), 0.5), {"k": [torch.ones(2), None, True]}, "mode", 3,
            Slot.camera(4))


def test_flatten_round_trip_and_repeated_calls_give_the_same_spec():
    """Every kind of node: a dataclass (Rays), a named tuple, a dict of a list, plain values and
    a sampler slot (skipped: None). A second call (dataclass fields then cached per type) gives
    the same spec and leaves, and unflatten rebuilds the arguments."""
    args = _args()
    l1, l2 = [], []
    s1, s2 = aot.flatten(args, l1), aot.flatten(args, l2)
    assert s1 == s2 and len(l1) == len(l2) == 6 and all(a is b for a, b in zip(l1, l2))
    assert s1[1][0][0] == "DC" and [n for n, _ in s1[1][0][2]] == ["o", "d", "tmin", "tmax"]
    assert s1[1][5] == ("C", None) and s1[1][3] == ("C", "mode") and s1[1][4] == ("C", 3)
    back = aot.unflatten(s1, iter(l1))
    assert isinstance(back[0], Rays) and torch.equal(back[0].d, args[0].d)
    assert back[1] == args[1] and back[2]["k"][1:] == [None, True] and back[5] is None
    # (plain values of equal value and other types keep their own key text)
    assert aot._spec_text(aot.flatten((1,), [])) != aot._spec_text(aot.flatten((True,), []))
    assert aot._spec_text(aot.flatten((0.0,), [])) != aot._spec_text(aot.flatten((-0.0,), []))


def test_flatten_refuses_what_it_cannot_take():
    with pytest.raises(TypeError, match="cannot be flattened"):
        aot.flatten((object(),), [])


def test_args_key_texts_are_made_once_and_keep_equal_values_of_other_types_apart(monkeypatch):
    """args_key's text is looked up by the spec, its plain values' types and reprs and the
    leaves' metadata: arguments that compare equal but differ in type or sign (1, True, 1.0;
    0.0, -0.0), in a leaf's dtype or shape, or in whether it is batched get the texts written out
    afresh for them, and a repeated structure is not written out again."""
    monkeypatch.setattr(aot, "_ARGS_TEXTS", {})
    x = torch.ones(5, 3)
    texts = {}
    for c in (1, True, 1.0, 0.0, -0.0, False, 0, None, "1"):
        texts[repr(c)] = aot.args_key(((x, c), {}), 5)[0]
    assert len(set(texts.values())) == len(texts), texts
    for c in (1, True, 1.0, 0.0, -0.0, False, 0, None, "1"):   # (from the cache: the same texts)
        assert aot.args_key(((x, c), {}), 5)[0] == texts[repr(c)]
    keyed = {repr(k): aot.args_key((({k: x},), {}), 5)[0] for k in (1, True, 1.0, 0.0, -0.0)}   # (dict keys)
    assert len(set(keyed.values())) == len(keyed), keyed
    written = []
    monkeypatch.setattr(aot, "_spec_text", lambda spec, f=aot._spec_text: written.append(1) or f(spec))
    base = aot.args_key(((x, 2), {}), 5)[0]
    assert aot.args_key(((torch.zeros(7, 3), 2), {}), 7)[0] == base and len(written) == 1  # (batched: any N)
    others = [aot.args_key(((x.double(), 2), {}), 5)[0], aot.args_key(((torch.ones(5, 2), 2), {}), 5)[0],
              aot.args_key(((x, 2), {}), 4)[0]]   # dtype, width, not batched
    assert len({base, *others}) == 4 and len(written) == 4
