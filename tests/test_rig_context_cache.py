"""The rig contexts ``sampling.on_rig.rig_context`` keeps: the same one for the same contents (not the same
objects), a new one when anything it is made from changes, never modified, and the same values as one made afresh."""

from __future__ import annotations

import numpy as np
import pytest

from kinetween.data.bvh import load_bvh
from kinetween.data.motion import Motion
from kinetween.data.retarget import rig_floor
from kinetween.sampling import on_rig
from kinetween.sampling.on_rig import CONTEXT_CACHE_SIZE, clear_context_cache, resolve_mapping, rig_context
from test_retarget import FIXTURES, everything


@pytest.fixture(scope="module")
def rig():
    return everything(load_bvh(FIXTURES / "dataset-1_walk_happy_002.bvh"))


def _copy(m: Motion) -> Motion:
    return Motion(m.skeleton, m.fps, m.local_rotations.copy(), m.local_positions.copy())


def test_same_contents_give_the_kept_context_and_the_values_of_a_fresh_one(model, rig):
    clear_context_cache()
    ctx = rig_context(model, rig)
    assert rig_context(model, _copy(rig)) is ctx  # equal arrays in other objects
    assert resolve_mapping(None, rig.skeleton) is ctx.mapping
    for value in vars(ctx.plan).values():
        if isinstance(value, np.ndarray):
            assert not value.flags.writeable
            with pytest.raises(ValueError):
                value[...] = 0
    clear_context_cache()
    fresh = rig_context(model, rig)
    assert fresh is not ctx and fresh.floor == ctx.floor
    assert np.array_equal(fresh.plan.M, ctx.plan.M) and np.array_equal(fresh.plan.W, ctx.plan.W)
    a, b = ctx.to_body(rig), fresh.to_body(rig)
    assert np.array_equal(a.local_rotations, b.local_rotations) and np.array_equal(a.local_positions, b.local_positions)


def test_anything_it_is_made_from_changing_gives_another_context(model, rig):
    clear_context_cache()
    ctx = rig_context(model, rig)
    moved = _copy(rig)
    moved.local_positions[3, 0, 1] += 1e-9  # one value of one frame
    assert rig_context(model, moved) is not ctx
    assert rig_context(model, rig, reference_frame=2) is not ctx
    assert rig_context(model, rig, reference_frame=2) is rig_context(model, rig, reference_frame=2)
    later = rig_context(model, rig, floor_from=rig.slice(10))  # another start frame: its own floor, the same plan
    assert later is not ctx and later.plan is ctx.plan
    assert later.floor == rig_floor(rig.slice(10), ctx.mapping, ctx.plan, ctx.body)
    assert rig_context(model, Motion(rig.skeleton, rig.fps * 2, rig.local_rotations, rig.local_positions)) is not ctx
    assert rig_context(model, rig) is ctx  # still kept (4 made since, fewer than CONTEXT_CACHE_SIZE)


def test_only_the_last_few_are_kept(model, rig):
    clear_context_cache()
    first = rig_context(model, rig)
    for k in range(CONTEXT_CACHE_SIZE):
        rig_context(model, rig.slice(0, rig.num_frames - 1 - k))
    assert len(on_rig._contexts) == CONTEXT_CACHE_SIZE
    assert rig_context(model, rig) is not first
