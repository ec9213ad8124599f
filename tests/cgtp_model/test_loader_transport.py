"""Batches across the worker boundary: shared-memory slots, one-buffer batches, persistent workers."""

from __future__ import annotations

import gc
from dataclasses import fields, replace
from pathlib import Path

import pytest
import torch

from cgtp_model.data import (
    PairBatch,
    StoreDataset,
    batch_layout,
    layout_for,
    make_loader,
    pack_batch,
    unpack_batch,
)
from tests.cgtp_model.store_builder import TINY_DIMS


def _by_id(batches: list[PairBatch]) -> dict[str, dict[str, torch.Tensor]]:
    """sample id -> {"a.goal_xy": row tensor, ...} (copies, so the batches may be freed)."""
    out: dict[str, dict[str, torch.Tensor]] = {}
    for batch in batches:
        for i, sid in enumerate(batch.sample_id):
            row = {f"{side}.{f.name}": getattr(getattr(batch, side), f.name)[i].clone()
                   for side in ("a", "b") for f in fields(getattr(batch, side))}
            row["has_future"] = batch.has_future[i].clone()
            row["is_junction"] = batch.is_junction[i].clone()
            out[sid] = row
    return out


def _same(x: dict[str, dict[str, torch.Tensor]], y: dict[str, dict[str, torch.Tensor]]) -> None:
    assert x.keys() == y.keys()
    for sid in x:
        for key in x[sid]:
            assert x[sid][key].dtype == y[sid][key].dtype and torch.equal(x[sid][key], y[sid][key]), (sid, key)


@pytest.mark.unit
@pytest.mark.parametrize("lane_ids", [True, False])
def test_layout_from_dims_matches_a_real_batch(tiny_store: Path, lane_ids: bool) -> None:
    batch = next(iter(StoreDataset(tiny_store, batch_size=5, shuffle=False, lane_ids=lane_ids)))
    assert batch_layout(batch) == layout_for(TINY_DIMS, 5, lane_ids)
    assert all(p.offset % 64 == 0 for p in batch_layout(batch).places)


@pytest.mark.unit
def test_one_buffer_batch_round_trip_and_stale_buffer(tiny_store: Path) -> None:
    batch = next(iter(StoreDataset(tiny_store, batch_size=5, shuffle=False)))
    packed = pack_batch(batch)
    _same(_by_id([batch]), _by_id([packed]))
    storages = {t.untyped_storage().data_ptr() for side in ("a", "b")
                for t in (getattr(getattr(packed, side), f.name) for f in fields(packed.a))}
    assert len(storages) == 1  # one segment to share, one copy to pin or to move
    assert packed.to("cpu") is packed
    buffer, layout = packed._packed  # type: ignore[attr-defined]
    again = unpack_batch(buffer.clone(), layout, packed.sample_id)
    _same(_by_id([packed]), _by_id([again]))
    # A field replaced after packing: the buffer no longer describes the batch, so it is not used.
    changed = replace(packed, a=replace(packed.a, goal_xy=packed.a.goal_xy + 1.0))
    changed._packed = packed._packed  # type: ignore[attr-defined]
    moved = changed.to("cpu")
    assert torch.equal(moved.a.goal_xy, packed.a.goal_xy + 1.0)


@pytest.mark.integration
@pytest.mark.parametrize(("workers", "lane_ids"), [(1, True), (2, False)])
def test_worker_batches_equal_in_process_batches(tiny_store: Path, workers: int, lane_ids: bool) -> None:
    ds = StoreDataset(tiny_store, batch_size=5, shuffle=True, shuffle_buffer=8, seed=2, lane_ids=lane_ids)
    ds.set_epoch(1)
    expected = _by_id(list(make_loader(ds, num_workers=0)))
    loader = make_loader(ds, num_workers=workers)
    assert loader.slots is not None  # type: ignore[attr-defined]
    got: dict[str, dict[str, torch.Tensor]] = {}
    for batch in loader:  # one batch held at a time: every batch comes through a slot
        packed = batch._packed_buffer()
        assert packed is not None
        slab = loader.slots.buffers  # type: ignore[attr-defined]
        start = slab.data_ptr()
        assert start <= packed[0].data_ptr() < start + slab.numel()  # a view of the main process's own slots
        got.update(_by_id([batch]))
        del batch, packed
    _same(expected, got)
    gc.collect()
    assert int(loader.slots.state.sum()) == 0  # type: ignore[attr-defined]  # every slot handed back


@pytest.mark.integration
def test_a_consumer_holding_every_batch_gets_them_all(tiny_store: Path) -> None:
    ds = StoreDataset(tiny_store, batch_size=2, shuffle=False)
    loader = make_loader(ds, num_workers=1, prefetch_factor=2)  # 4 slots, 24 batches
    held = list(loader)
    assert len(held) == 24
    assert int(loader.slots.state.sum()) == 4  # type: ignore[attr-defined]  # the first four are still held ...
    _same(_by_id(list(make_loader(ds))), _by_id(held))  # ... and the rest came in their own buffers, intact
    del held
    gc.collect()
    assert int(loader.slots.state.sum()) == 0  # type: ignore[attr-defined]


@pytest.mark.integration
def test_persistent_workers_follow_set_epoch(tiny_store: Path) -> None:
    ds = StoreDataset(tiny_store, batch_size=4, shuffle=True, shuffle_buffer=8, seed=5)
    orders = []
    for epoch in (0, 1):
        ds.set_epoch(epoch)
        orders.append([sid for b in make_loader(ds, num_workers=2) for sid in b.sample_id])
    assert orders[0] != orders[1]
    kept = make_loader(ds, num_workers=2, persistent_workers=True)
    for epoch in (0, 1):
        ds.set_epoch(epoch)
        assert [sid for b in kept for sid in b.sample_id] == orders[epoch]


@pytest.mark.unit
def test_pin_and_prefetch_defaults(tiny_store: Path) -> None:
    ds = StoreDataset(tiny_store, batch_size=4)
    cuda = make_loader(ds, num_workers=1, device="cuda")  # (not iterated: this machine may have no GPU)
    assert cuda.pin_memory and cuda.prefetch_factor == 4  # one worker keeps 4 batches ready
    cpu = make_loader(ds, num_workers=2, device="cpu")
    assert not cpu.pin_memory and cpu.prefetch_factor == 2  # 2 each: still 4 in flight
    assert cpu.slots.per_worker == 4  # type: ignore[attr-defined]  # prefetch + the one in use + the last one
    assert not make_loader(ds).pin_memory


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_pinned_one_copy_to_cuda(tiny_store: Path) -> None:
    ds = StoreDataset(tiny_store, batch_size=4, shuffle=False)
    loader = make_loader(ds, num_workers=1, device="cuda")
    assert loader.pin_memory
    for batch in loader:
        assert batch.a.goal_xy.is_pinned()
        on_gpu = batch.to("cuda", non_blocking=True)
        assert on_gpu.a.goal_xy.is_cuda and on_gpu._packed_buffer() is not None
        torch.testing.assert_close(on_gpu.a.goal_xy.cpu(), batch.a.goal_xy)
