"""Region maps: complete coverage of the path, no overlaps, errors that say how to fix them."""
from __future__ import annotations


import numpy as np
import pytest

from common.files import regions
from common.files.regions import RegionError


def _map(*spans, board="test"):
    return {"board": board, "regions": [{"name": f"r{i}", "waypoints": list(s), "model": f"m{i}.safetensors"}
                                        for i, s in enumerate(spans)]}


def test_a_map_that_covers_the_path_once_loads_in_path_order():
    m = regions.from_dict(_map((5, 10), (0, 5)), board="test", waypoints=10)
    assert [(r.first, r.last) for r in m.regions] == [(0, 5), (5, 10)]


@pytest.mark.parametrize(
    "raw, hint",
    [
        (_map((1, 10)), "waypoints 0 to 1 belong to no region"),
        (_map((0, 4), (5, 10)), "waypoints 4 to 5 belong to no region"),
        (_map((0, 6), (5, 10)), "overlap on waypoints 5 to 6"),
        (_map((0, 9)), "the last region ends at waypoint 9, but the path ends at 10"),
        (_map((0, 10), board="brio"), "made for board 'brio'"),
        (_map((3, 3)), "0 <= first < last"),
        ({"regions": []}, "non-empty list"),
        ({"regions": [{"waypoints": [0, 10]}]}, "\"model\" must name a model file"),
        ({"regions": [{"waypoints": [0, 10], "model": "m", "polygon": [[0, 0], [1]]}]}, "at least 3 [x, y] points"),
        ({"regions": [{"waypoints": [0, 10], "model": "m", "polygon": [[0, 0], [0.5, 0], [0, 0.01]]}]}, "off the board"),
    ],
)
def test_broken_maps_are_refused_with_the_fix(raw, hint):
    with pytest.raises(RegionError, match="region map") as info:
        regions.from_dict(raw, board="test", waypoints=10, half_extent=np.array([0.1, 0.1]))
    assert hint in str(info.value)


def test_a_file_that_is_not_json_is_refused(tmp_path):
    bad = tmp_path / "map.json"
    bad.write_bytes(b"\x89PNG\x00\x01")
    with pytest.raises(RegionError, match="not valid JSON"):
        regions.load(bad, board="test", waypoints=10)
    with pytest.raises(RegionError, match="no such file"):
        regions.load(tmp_path / "missing.json", board="test", waypoints=10)


def test_polygon_membership():
    r = regions.Region("trap", 0, 5, "m", ((0.0, 0.0), (0.02, 0.0), (0.02, 0.01), (0.0, 0.01)))
    assert r.contains(np.array([0.01, 0.005])) and not r.contains(np.array([0.03, 0.005]))
    assert not regions.Region("plain", 0, 5, "m").contains(np.zeros(2))
