"""One scene loader for every node: YAML text, a file path, a parameter file's section."""

from __future__ import annotations

from pathlib import Path

import pytest

from regrasp_cell.sim.scene import SceneConfig, load_scene

SCENE = "platform: {center_xy: [0.5, 0.2], edge_side: '+x'}\n"


def test_text_file_and_section_give_the_same_scene(tmp_path: Path) -> None:
    from_text = load_scene(SCENE)
    assert from_text.platform.center_xy == pytest.approx((0.5, 0.2))
    (tmp_path / "cell.yaml").write_text(SCENE)
    (tmp_path / "wrapped.yml").write_text("scene:\n  " + SCENE)
    assert load_scene(str(tmp_path / "cell.yaml")) == from_text
    assert load_scene(str(tmp_path / "wrapped.yml")) == from_text
    # a relative name is looked up in the search folders (the config folders of the nodes)
    assert load_scene("cell.yaml", [tmp_path / "nowhere", tmp_path]) == from_text
    assert load_scene("  ") == SceneConfig()


def test_bad_scenes_are_refused_naming_the_parameter(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"'scene': file 'missing\.yaml' not found"):
        load_scene("missing.yaml", [tmp_path])
    with pytest.raises(ValueError, match="'scene' is not valid YAML"):
        load_scene("platform: {center_xy: [0.5")
    with pytest.raises(ValueError, match=r"'scene'.*edge_side"):
        load_scene("platform: {edge_side: 'z'}")
