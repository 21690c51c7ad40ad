"""recent.py: the per-process cache of the fits' shared inputs."""

from pathlib import Path

import pytest

from motorbench.factory import plant_key
from motorbench.recent import Recent
from motorbench.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_keeps_the_most_recently_used_and_makes_each_value_once():
    made = []
    cache: Recent[str] = Recent(2)

    def make(key):
        return lambda: made.append(key) or f"value {key}"

    assert cache.get("a", make("a")) == "value a" and cache.get("b", make("b")) == "value b"
    assert cache.get("a", make("a")) == "value a"  # kept: not made again, and now the most recent
    cache.get("c", make("c"))  # evicts b, the least recently used
    assert len(cache) == 2 and made == ["a", "b", "c"]
    cache.get("b", make("b"))
    assert made == ["a", "b", "c", "b"]


def test_size_must_be_positive():
    with pytest.raises(ValueError, match="size must be >= 1"):
        Recent(0)


def test_plant_key_ignores_the_controllers_but_not_the_plant_or_the_seed():
    s = load_scenario(CONFIGS / "case2.yaml")
    assert plant_key(s.select(["PID"]), 1) == plant_key(s.with_overrides({"controllers.PID.params.kp": 0.5}), 1)
    assert plant_key(s, 1) != plant_key(s, 2)
    assert plant_key(s, 1) != plant_key(s.with_overrides({"duration": 7.0}), 1)
