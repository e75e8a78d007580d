"""Equal tensors give equal checkpoint files: safetensors writes its metadata in a hash map's
order, which changes from call to call; ``safetensors_bytes`` sorts it (a checkpoint's content
key is the hash of its files)."""

from __future__ import annotations

import torch
from safetensors import safe_open
from safetensors.torch import load

from bilateral_il.io import safetensors_bytes


def test_equal_tensors_and_metadata_give_equal_bytes_that_load_back(tmp_path) -> None:
    g = torch.Generator().manual_seed(0)
    tensors = {
        "w": torch.randn(3, 4, generator=g),
        "b": torch.zeros(4, dtype=torch.float64),
        "n": torch.arange(5),
    }
    meta = {"kind": "act", "format": "bilateral-il-policy", "z": "1", "a": "2"}
    blobs = {safetensors_bytes(tensors, meta) for _ in range(20)}
    assert len(blobs) == 1  # (the library alone gives several orders in 20 calls)
    (blob,) = blobs
    back = load(blob)
    assert back.keys() == tensors.keys() and all(torch.equal(back[k], tensors[k]) for k in tensors)
    (tmp_path / "m.safetensors").write_bytes(blob)
    with safe_open(str(tmp_path / "m.safetensors"), "pt") as f:
        assert f.metadata() == meta
    n = int.from_bytes(blob[:8], "little")
    assert blob[8 : 8 + n].index(b'"a":"2"') < blob[8 : 8 + n].index(b'"z":"1"')  # sorted in the file
    assert safetensors_bytes(tensors) == safetensors_bytes(tensors)  # no metadata: the library's bytes
