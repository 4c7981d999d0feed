"""A region map planned from where each network fails (common.files.regions.plan_from_failures)."""
import pytest

from common.files import regions


def test_each_stretch_goes_to_the_network_that_gets_past_it():
    runs = {"a.safetensors": [30, 31, 30, 89], "b.safetensors": [60, 61, 59, 60]}  # goal is waypoint 89
    raw = regions.plan_from_failures(runs, board="brio", waypoints=90, stretches=2)
    spans = [(r["waypoints"], r["model"]) for r in raw["regions"]]
    assert spans == [([0, 45], "b.safetensors"), ([45, 90], "a.safetensors")]
    first = raw["regions"][0]["pass_rates"]
    assert first["b.safetensors"] == pytest.approx(5 / 6, abs=1e-4) and first["a.safetensors"] == pytest.approx(2 / 6, abs=1e-4)
    regions.from_dict(raw, board="brio", waypoints=90)  # a valid map


def test_one_stretch_is_the_best_network_everywhere():
    raw = regions.plan_from_failures({"a": [10, 20], "b": [89, 89]}, board="brio", waypoints=90, stretches=1)
    assert [(r["waypoints"], r["model"]) for r in raw["regions"]] == [([0, 90], "b")]


def test_no_more_borders_than_failure_clusters():
    raw = regions.plan_from_failures({"a": [40, 40, 89]}, board="brio", waypoints=90, stretches=4)
    assert [r["waypoints"] for r in raw["regions"]] == [[0, 90]]


def test_bad_plans_are_refused():
    with pytest.raises(regions.RegionError, match="at least 1"):
        regions.plan_from_failures({"a": [1]}, board="brio", waypoints=90, stretches=0)
    with pytest.raises(regions.RegionError, match="evaluation runs"):
        regions.plan_from_failures({}, board="brio", waypoints=90, stretches=2)


def test_a_network_that_never_reached_a_stretch_is_not_chosen_for_it():
    # "far" fails past 50 half the time; "short" never gets beyond 4, so it is untested on [27, 90)
    runs = {"short": [3, 4, 3, 4], "far": [50, 89, 50, 89]}
    raw = regions.plan_from_failures(runs, board="brio", waypoints=90, stretches=2)
    assert [(r["waypoints"], r["model"]) for r in raw["regions"]] == [([0, 27], "far"), ([27, 90], "far")]
    assert raw["regions"][1]["pass_rates"]["short"] is None
