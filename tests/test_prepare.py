"""`cadgrasp data prepare DIR`: views, graspness and IBS labels of a synthesized folder in one resumable command."""

import json
import shutil

import pytest

from cadgrasp.cli.main import main
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.prepare import prepare_dataset
from cadgrasp.errors import CadGraspError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.formats import save_grasps


def test_prepare_makes_what_training_reads_and_resumes_with_the_folders_settings(tmp_path, box_grasps, capsys):
    shutil.copy(BOX_SCENE, tmp_path / "box_scene.json")
    with pytest.raises(CadGraspError, match="cadgrasp synth"):  # no grasps yet: says which command makes them
        prepare_dataset(tmp_path)
    layout = DatasetLayout(tmp_path)
    save_grasps(box_grasps["leap"], layout.grasps("box_scene"))
    first = prepare_dataset(tmp_path, views=2)
    assert len(layout.list_views("box_scene")) == 2
    assert first.render["views_written"] == 2 and first.graspness["views_labelled"] == 2
    assert first.ibs["ibs_written"] == len(box_grasps["leap"]) and layout.ibs("box_scene").is_file()
    assert first.configs["ibs"].views == "all"  # the IBS labels carry every view's visibility flags
    # a rerun without options resumes with the folder's own settings and redoes nothing
    assert main(["data", "prepare", str(tmp_path), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["render"]["views_written"] == 0 and again["graspness"]["views_labelled"] == 0
    assert again["ibs"]["ibs_written"] == 0
    # the graspness step alone, as its own verb: up to date
    assert main(["data", "graspness", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["views_labelled"] == 0
    # another view count is refused with the count the folder holds
    assert main(["data", "prepare", str(tmp_path), "--views", "3"]) == 2
    assert "--views 2" in capsys.readouterr().err
