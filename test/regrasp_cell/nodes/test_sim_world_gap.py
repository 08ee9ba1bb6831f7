"""sim_world's reality gap option: off by default, on from a file, recorded with every
randomize, bad values refused by name."""

from __future__ import annotations

import json

import pytest
import yaml
from rclpy.parameter import Parameter
from regrasp_cell_interfaces.srv import RandomizeWorld

from regrasp_cell.nodes.sim_world import SimWorldNode

pytestmark = pytest.mark.ros


def make_world(ros, **values) -> SimWorldNode:
    values.setdefault("scene", yaml.safe_dump({"cameras": [], "cubes": {"count": 1}}))
    overrides = [Parameter("use_sim_time", value=True)] + [
        Parameter(k, value=v) for k, v in values.items()]
    return ros.add(SimWorldNode(context=ros.context, parameter_overrides=overrides))


def test_no_gap_by_default(ros):
    node = make_world(ros)
    assert node.world.reality_gap is None
    assert "reality_gap" not in json.loads(node.hidden_params_json())


def test_the_declared_gap_is_drawn_from_its_seed_and_recorded_with_each_randomize(ros):
    node = make_world(ros, reality_gap="reality_gap.yaml", reality_gap_seed=12)
    gap = node.world.reality_gap
    assert gap is not None and gap.seed == 12
    helper = ros.node("helper")
    client = helper.create_client(RandomizeWorld, "/sim_world/randomize")
    assert ros.spin_until(client.service_is_ready, 10)
    future = client.call_async(RandomizeWorld.Request(seed=5))
    assert ros.spin_until(future.done, 10)
    record = json.loads(future.result().hidden_params_json)
    assert record["seed"] == 5 and record["reality_gap"] == gap.to_dict()
    assert node.world.reality_gap is gap  # one draw per campaign


def test_a_bad_gap_is_refused_naming_the_parameter(ros):
    with pytest.raises(ValueError, match=r"reality_gap.*not found"):
        make_world(ros, reality_gap="missing_gap.yaml")
    with pytest.raises(ValueError, match="reality_gap_seed"):
        make_world(ros, reality_gap="reality_gap.yaml", reality_gap_seed=-1)
