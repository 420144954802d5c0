"""The leave-one-group-out tuner of ``gyrofree`` (benchmarks/tune_gyrofree.py) on a known objective."""

from __future__ import annotations

import math

from benchmarks.tune_gyrofree import FIXED, GROUPS, START, TUNED, tune


class Bowl:
    """A separable objective with its minimum at ``opt`` (log scale; gates: absolute)."""

    def __init__(self, opt: dict[str, float]):
        self.opt = opt
        self.calls = 0

    def mean(self, params: dict[str, float], trials: list[str]) -> float:
        self.calls += 1
        v = 0.0
        for k, o in self.opt.items():
            x = params[k]
            v += (x - o) ** 2 if k.endswith(("_gate", "_cut")) else math.log(x / o) ** 2
        return v


def test_the_groups_are_the_17_shared_trials_once_each() -> None:
    trials = [t for ts in GROUPS.values() for t in ts]
    assert len(trials) == len(set(trials)) == 17
    assert [t[:2] for t in GROUPS["attached magnet"]] == ["32", "34", "35", "36"]
    assert set(START) == set(TUNED) | set(FIXED) and not set(TUNED) & set(FIXED)


def test_coordinate_descent_reaches_an_optimum_on_its_grid() -> None:
    # optimum one coarse and one fine step away for some parameters, at the start for the others
    opt = dict(START)
    opt["qw"] = START["qw"] * 3 * math.sqrt(3)
    opt["sigma_mag"] = START["sigma_mag"] / 3
    opt["mag_gate"] = 1.5
    bowl = Bowl(opt)
    best, val = tune(bowl, ["a"], dict(START))  # type: ignore[arg-type]
    assert math.isclose(best["sigma_mag"], opt["sigma_mag"], rel_tol=1e-5)
    assert math.isclose(best["qw"], opt["qw"], rel_tol=1e-5)
    assert best["mag_gate"] == 1.5
    assert val < 1e-9
    for k in TUNED:
        if k not in ("qw", "sigma_mag", "mag_gate"):
            assert best[k] == START[k]
