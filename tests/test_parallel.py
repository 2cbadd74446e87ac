"""The run's thread policy (mcfx.parallel) and that per-frame stages give the same results on 1 and 2 threads."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from mcfx.errors import McfxError
from mcfx.flow import DISFlow
from mcfx.parallel import ENV_THREADS, available_cores, map_ordered, resolve_threads


def test_resolve_threads_order_and_errors(monkeypatch):
    monkeypatch.delenv(ENV_THREADS, raising=False)
    assert resolve_threads() == available_cores() >= 1
    monkeypatch.setenv(ENV_THREADS, "3")
    assert resolve_threads() == 3
    assert resolve_threads(1) == 1  # the option beats the environment
    monkeypatch.setenv(ENV_THREADS, "many")
    with pytest.raises(McfxError, match="MCFX_THREADS='many' is not a whole number"):
        resolve_threads()
    with pytest.raises(McfxError, match="at least 1"):
        resolve_threads(0)


def test_map_ordered_keeps_order_bounds_work_in_flight_and_raises():
    started: list[int] = []
    lock = threading.Lock()

    def slow(i: int) -> int:
        with lock:
            started.append(i)
        time.sleep(0.002 * (i % 3))  # later items often finish first
        return i * i

    consumed = []
    for k, value in enumerate(map_ordered(slow, range(40), threads=2, lookahead=2)):
        consumed.append(value)
        assert len(started) <= k + 1 + 2 * 2  # never more than threads * lookahead ahead of the consumer
    assert consumed == [i * i for i in range(40)]

    def fails(i: int) -> int:
        if i == 5:
            raise ValueError("frame 5 is broken")
        return i

    with pytest.raises(ValueError, match="frame 5"):
        list(map_ordered(fails, range(20), threads=2))
    assert list(map_ordered(lambda i: i + 1, range(3), threads=1)) == [1, 2, 3]


def test_clip_parallax_same_on_two_threads_with_each_flow_computed_once(small_synth_clip):
    from mcfx.parallax import clip_parallax

    clip = small_synth_clip

    class Counting:
        def __init__(self):
            self.calls, self.inner, self.lock = 0, DISFlow("fast"), threading.Lock()

        def flow(self, a, b):
            with self.lock:
                self.calls += 1
            return self.inner.flow(a, b)

    sources_of = {r: [s for s in (r - 3, r + 2, r + 4) if 0 <= s < 14] for r in range(14)}
    runs = {}
    for threads in (1, 2):
        counting = Counting()
        runs[threads] = (dict(clip_parallax(clip.frames, clip.cameras, sources_of, None, counting, threads=threads)),
                         counting.calls)
    (one, calls_one), (two, calls_two) = runs[1], runs[2]
    assert calls_one == calls_two  # the shared flows are not computed twice when two threads want them
    assert sorted(one) == sorted(two) == list(range(14))
    for r in one:
        assert one[r].sources == two[r].sources
        assert np.array_equal(one[r].depth, two[r].depth) and np.array_equal(one[r].confidence, two[r].confidence)


def test_geometric_engine_same_on_two_threads(small_synth_clip):
    from mcfx.engines.base import FrameInputs
    from mcfx.engines.weight_free import GeometricEngine
    from mcfx.parallax import clip_parallax

    clip = small_synth_clip
    idx = list(range(2, 10))
    sources_of = {r: [r - 2, r + 2] for r in idx}
    pp = dict(clip_parallax(clip.frames, clip.cameras, sources_of, None, DISFlow("fast")))
    inputs = [FrameInputs(image=clip.frames[i], parallax_depth=np.where(clip.person_ids[i] > 0, 0, pp[i].depth),
                          confidence=np.where(clip.person_ids[i] > 0, 0, pp[i].confidence),
                          human_mask=clip.person_ids[i] > 0, keypoints_img=np.zeros(clip.frames.shape[1:3], np.int32),
                          camera=clip.cameras[i], sparse_points=np.zeros((0, 3)), index=i) for i in idx]
    one, two = GeometricEngine(threads=1), GeometricEngine(threads=2)
    a, b = one.predict(inputs), two.predict(inputs)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert [[p.kind for p in rep] for rep in one.last_priors] == [[p.kind for p in rep] for rep in two.last_priors]


def test_learned_people_same_on_two_threads(small_synth_clip):
    pytest.importorskip("mediapipe", reason="optional learned source not installed")
    from mcfx.people.base import PeopleContext
    from mcfx.people.learned import MediapipeSource

    frames = small_synth_clip.frames[:8]
    one = MediapipeSource().detect(frames, PeopleContext(threads=1))
    two = MediapipeSource().detect(frames, PeopleContext(threads=2))
    assert any(len(f) for f in one.people)  # the clip's walkers are found, so the comparison means something
    for f1, f2 in zip(one.people, two.people):
        assert len(f1) == len(f2)
        for p, q in zip(f1, f2):
            assert np.array_equal(p.mask, q.mask) and np.array_equal(p.joints, q.joints)
