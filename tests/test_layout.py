"""DatasetLayout: the dataset folder's names."""

import pytest

from cadgrasp.data.ibs_labels import grasp_file
from cadgrasp.data.layout import DatasetLayout
from cadgrasp.data.render import scene_files
from cadgrasp.errors import CadGraspError


def test_paths_and_lookups(tmp_path):
    lay = DatasetLayout(tmp_path)
    for name in ("s1.json", "s0.json", "manifest.json", "config.json"):
        (tmp_path / name).write_text("{}")
    assert lay.scene_names() == ["s0", "s1"] and scene_files(tmp_path) == lay.scene_files()
    assert lay.grasps("s0") == tmp_path / "grasps" / "s0.npz" and lay.find_grasps("s0") is None
    (tmp_path / "grasps").mkdir()
    (tmp_path / "grasps" / "s0.json").write_text("{}")
    assert lay.find_grasps("s0") == grasp_file(tmp_path, "s0") == tmp_path / "grasps" / "s0.json"
    lay.grasps("s0").write_bytes(b"")
    assert lay.find_grasps("s0") == lay.grasps("s0")  # .npz wins over .json
    assert lay.view("s0", 12) == tmp_path / "views" / "s0" / "view_0012.npz"
    assert lay.graspness("s0", 3) == tmp_path / "graspness" / "s0" / "view_0003.npz"
    assert lay.ibs("s0") == tmp_path / "ibs" / "s0.npz"
    assert lay.manifest("generate") == tmp_path / "manifest.json"
    assert lay.config("ibs") == tmp_path / "ibs" / "config.json"
    for k in (10, 2, 10000):
        lay.view("s0", k).parent.mkdir(parents=True, exist_ok=True)
        lay.view("s0", k).write_bytes(b"")
    (lay.views_dir / "s0" / "view_x.npz").write_bytes(b"")
    assert [lay.view_index(p) for p in lay.list_views("s0")] == [2, 10, 10000]
    assert lay.relative(lay.view("s0", 2)) == "views/s0/view_0002.npz"


def test_errors_name_the_fix(tmp_path):
    with pytest.raises(CadGraspError, match="cadgrasp scenes generate"):
        DatasetLayout(tmp_path).scene_files()
    with pytest.raises(CadGraspError, match="unknown job"):
        DatasetLayout(tmp_path).manifest("train")
    with pytest.raises(CadGraspError, match="view_XXXX"):
        DatasetLayout.view_index(tmp_path / "v.npz")
