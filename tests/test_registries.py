"""The extension points' registries: an operator is its class and one registry line.

(The passivity methods' and the devices' registries are tested in test_methods.py and
test_omega3.py; the impairment models' in test_channel_profiles.py.)
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from core.vec import Vec3
from link.impairment import DELAY_MODELS, LOSS_MODELS
from link.profiles import load_profile
from master.operator import OPERATORS, OperatorKind, OperatorView, register_operator
from quadteleop.cosim import run_teleop
from world.scenario import load_scenario


@dataclass
class HoldNorth:
    """The hand held 2 cm north of the centre: the vehicle flies north at eta times it."""

    done: bool = False
    open_loop = True  # its target depends on the time only

    def hand_target(self, view: OperatorView) -> Vec3:
        return (0.02, 0.0, 0.0)


@pytest.fixture
def hold_north() -> Iterator[str]:
    register_operator(OperatorKind("hold-north", "the hand 2 cm north", False,
                                   lambda inputs: HoldNorth()))  # fmt: skip
    yield "hold-north"
    del OPERATORS["hold-north"]


def test_an_operator_registered_in_a_test_flies_a_scenario_in_both_runtimes(
    hold_north: str, tmp_path: Path
) -> None:
    f = tmp_path / "north.toml"
    f.write_text(
        f'duration_max_s = 2.0\nstart = [-1.5, 0.0, -1.0]\n[operator]\nkind = "{hold_north}"\n'
    )
    scn = load_scenario(f)
    assert scn.operator.kind == hold_north
    runs = [run_teleop(scn, load_profile("none"), jit=jit) for jit in (False, True)]
    for res in runs:
        x = res.series["x"]
        assert x[-1, 0] - x[0, 0] > 0.2  # north, at about eta * 2 cm = 0.2 m/s
        assert abs(x[-1, 1] - x[0, 1]) < 1e-3
    assert np.array_equal(runs[0].series["x"], runs[1].series["x"])  # bit for bit


def test_an_unregistered_operator_is_one_line_naming_the_key(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text('[operator]\nkind = "hold-north"\n')
    with pytest.raises(ValueError, match=r"^bad.toml: operator.kind must be one of task, wiggle"):
        load_scenario(f)


def test_the_registries_name_what_their_files_say() -> None:
    assert tuple(OPERATORS) == ("task", "wiggle", "idle")
    assert tuple(DELAY_MODELS) == ("constant", "uniform", "truncnormal", "trace")
    assert tuple(LOSS_MODELS) == ("none", "bernoulli", "gilbert-elliott", "trace")
    assert all(kind.name == name for name, kind in OPERATORS.items())
    assert [k for k, v in OPERATORS.items() if v.scored] == ["task"]
