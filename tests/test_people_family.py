"""people_family: the generated clips of the people-edges benchmark (configs only, no clip is generated)."""

import pytest

from mcfx.synth.family import SPLITS, people_family


def test_deterministic_and_distinct():
    a, b = people_family(), people_family()
    assert a == b
    assert len(a) == 10
    assert len({m.name for m in a}) == len(a)
    assert len({m.config.seed for m in a}) == len(a)
    assert people_family(base_seed=5001) != a


def test_splits_alternate_and_each_holds_every_people_count():
    members = people_family()
    assert [m.split for m in members] == [SPLITS[i % 2] for i in range(len(members))]
    for split in SPLITS:
        half = [m.config for m in members if m.split == split]
        assert {c.n_people + c.static_people for c in half} == {2, 3, 4}
        assert {c.static_people for c in half} == {0, 1}


def test_people_and_cameras_spread():
    members = people_family()
    configs = [m.config for m in members]
    for m, c in zip(members, configs):
        assert 2 <= c.n_people + c.static_people <= 4 and c.n_people >= 1
        assert m.name.startswith(f"ppl{members.index(m):02d}-{c.n_people + c.static_people}people-")
        assert c.camera_motion == "handheld" and c.jitter > 0 and 0.6 <= c.camera_travel <= 1.5
        assert m.kind == "translating" and m.travel_m == c.camera_travel
        assert (c.n_frames, c.width, c.height) == (60, 512, 288)
        assert 45 <= c.fov_deg <= 80 and 0 <= c.noise <= 3 and c.foreground_objects in (0, 1)
    scales = sorted(c.person_scale for c in configs)
    assert 0.6 <= scales[0] < 0.7 and 1.05 < scales[-1] <= 1.15
    for split in SPLITS:
        half = [m.config.person_scale for m in members if m.split == split]
        assert max(half) - min(half) > 0.35
    travels = [c.camera_travel for c in configs]
    assert max(travels) - min(travels) > 0.6
    assert any(c.shadows for c in configs) and not all(c.shadows for c in configs)
    assert any(c.foreground_objects for c in configs) and not all(c.foreground_objects for c in configs)


def test_larger_family_and_too_small():
    big = people_family(count=16)
    assert len(big) == 16 and len({m.name for m in big}) == 16
    assert all(2 <= m.config.n_people + m.config.static_people <= 4 for m in big)
    with pytest.raises(ValueError):
        people_family(count=4)
