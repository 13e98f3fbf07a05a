"""The one planner registry: every name builds its planner, its parameters are data."""

from __future__ import annotations

import dataclasses
import pickle

import pytest

from mpc4wis.errors import ConfigurationError
from mpc4wis.flip_manager import FlipManager, FlipSettings
from mpc4wis.model import Robot
from mpc4wis.mpc import DaqpOptions, OsqpOptions
from mpc4wis.planning.dwa.planner import DwaPlanner
from mpc4wis.planning.follower import PathFollower
from mpc4wis.planning.interfaces import LocalPlanner
from mpc4wis.planning.mpc_planner import DwaMpcPlanner, MpcPlanner
from mpc4wis.planning.registry import (
    PLANNERS,
    PlannerParams,
    make_flip_manager,
    make_planner,
    planner_entry,
    planner_names,
    planner_params,
    register_planner,
)

PAPER = Robot.paper()
EVERY_NAME = (
    "follow",
    "baseline-1",
    "baseline-2",
    "aug-DWA-1",
    "aug-DWA-2",
    "aug-DWA-3",
    "aug-DWA-4",
    "mpc-osqp",
    "mpc-casadi",
    "mpc-daqp",
    "dwa-mpc",
)
KIND_CLASS = {
    "follow": PathFollower,
    "dwa": DwaPlanner,
    "mpc": MpcPlanner,
    "dwa-mpc": DwaMpcPlanner,
}


def test_every_name_is_registered_in_order() -> None:
    assert planner_names()[: len(EVERY_NAME)] == EVERY_NAME


@pytest.mark.parametrize("name", EVERY_NAME)
def test_every_name_builds_its_planner(name: str) -> None:
    params = planner_params(name)
    planner = make_planner(name, PAPER)
    assert isinstance(planner, LocalPlanner)
    assert isinstance(planner, KIND_CLASS[params.kind])
    assert planner.name == name
    fm = make_flip_manager(name, PAPER)
    assert fm.policy == params.policy and fm.settings == params.flip_manager
    # parameters travel to worker processes and build the same planner there
    clone = pickle.loads(pickle.dumps(params))
    assert clone == params
    assert type(make_planner(clone, PAPER)) is type(planner)


def test_paper_and_tracker_policies() -> None:
    assert planner_params("baseline-2").policy == "shortest"
    assert planner_params("aug-DWA-4").policy == "basic"
    assert planner_params("aug-DWA-4").flip_manager.thrash_guard is False
    for name in ("follow", "mpc-osqp", "mpc-daqp", "dwa-mpc"):
        assert planner_params(name).policy == "sticky"
        assert planner_params(name).flip_manager == FlipSettings()
    assert planner_params("mpc-daqp").backend == "daqp"
    assert planner_params("dwa-mpc").reference is not None


def test_a_label_renames_the_runs() -> None:
    params = dataclasses.replace(planner_params("aug-DWA-2"), label="my-dwa")
    assert make_planner(params, PAPER).name == "my-dwa"


def test_unknown_names_and_bad_parameters_are_refused() -> None:
    with pytest.raises(ConfigurationError, match=r"unknown planner 'teleport'.*follow"):
        make_planner("teleport", PAPER)
    with pytest.raises(ConfigurationError, match="policy"):
        dataclasses.replace(planner_params("follow"), policy="greedy")
    with pytest.raises(ConfigurationError, match="planner: a dwa planner takes DwaSettings"):
        dataclasses.replace(planner_params("aug-DWA-1"), planner=planner_params("follow").planner)
    mpc = planner_params("mpc-osqp")
    wrong = dataclasses.replace(mpc.planner, solver=DaqpOptions())
    with pytest.raises(ConfigurationError, match="the osqp backend takes OsqpOptions"):
        dataclasses.replace(mpc, planner=wrong)
    fine = dataclasses.replace(mpc, planner=dataclasses.replace(mpc.planner, solver=OsqpOptions()))
    assert make_planner(fine, PAPER).name == "mpc-osqp"
    with pytest.raises(ConfigurationError, match="backend"):
        dataclasses.replace(mpc, backend="gurobi")


class _Still:
    name = "still"

    def reset(self, robot: Robot) -> None:
        pass

    def plan(self, context):  # pragma: no cover - never planned here
        raise NotImplementedError


def test_planners_of_your_own() -> None:
    try:
        entry = register_planner("still", lambda robot: _Still(), policy="basic")
        assert planner_entry("still") is entry
        assert isinstance(make_planner("still", PAPER), _Still)
        assert make_flip_manager("still", PAPER).policy == "basic"
        assert isinstance(make_flip_manager("still", PAPER), FlipManager)
        register_planner("not-a-planner", lambda robot: object())
        with pytest.raises(ConfigurationError, match="lacks the LocalPlanner methods"):
            make_planner("not-a-planner", PAPER)
        with pytest.raises(ConfigurationError, match="policy"):
            register_planner("x", lambda robot: _Still(), policy="fast")
        with pytest.raises(ConfigurationError, match="callable"):
            register_planner("y", "module:attr")  # type: ignore[arg-type]
    finally:
        for name in ("still", "not-a-planner", "x", "y"):
            PLANNERS.pop(name, None)


def test_params_are_validated_at_construction() -> None:
    with pytest.raises(ConfigurationError, match="kind"):
        PlannerParams("z", "quantum")
    with pytest.raises(ConfigurationError, match="backend"):
        PlannerParams("z", "mpc", planner=planner_params("mpc-osqp").planner)
