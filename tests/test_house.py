"""The house rules that a reader of the code relies on: inference stands alone, and the code carries no
project-management history."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).parents[1] / "src" / "cadgrasp"

BLOCKED = ("cadgrasp.training", "cadgrasp.data", "cadgrasp.synthesis", "cadgrasp.bench")

_PREDICT_BLOCKED = f"""
import importlib.abc, sys
BLOCKED = {BLOCKED!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name in BLOCKED or name.startswith(tuple(b + "." for b in BLOCKED)):
            raise ImportError(f"blocked: inference imported {{name}}")
        return None
sys.meta_path.insert(0, Block())
import dataclasses
from cadgrasp.examples import DEMO_SCENE
from cadgrasp.formats import load_scene
from cadgrasp.stage2 import OptimizerConfig
from cadgrasp.pipeline import PipelineConfig
from cadgrasp.predict import CADGrasp, PredictConfig
from cadgrasp.stage1 import OracleViewConfig, oracle_view
from cadgrasp.stage1.learned import LearnedStage1Config
scene = load_scene(DEMO_SCENE)
ov = oracle_view(scene, config=OracleViewConfig(tries=4))
obs = dataclasses.replace(ov.observation, image_hw=(ov.view.height, ov.view.width))
cfg = PredictConfig(top=1, threads=1, stage1=LearnedStage1Config(n_seeds=256, wrist_top_k=1),
    pipeline=PipelineConfig(skip_invalid=False, optimizer=OptimizerConfig(iterations=5, particles=1)))
pred = CADGrasp.from_pretrained(config=cfg)(obs, object_names=scene.object_names())
assert len(pred.grasp_set()) >= 1, pred
loaded = sorted(m for m in sys.modules if m.startswith(BLOCKED))
assert not loaded, loaded
print("ok", len(pred.grasp_set()))
"""


@pytest.mark.slow
def test_predict_runs_with_the_training_data_synthesis_and_bench_packages_blocked():
    """A robot that only predicts imports no dataset, job, synthesis or benchmark code (the import contract says
    so statically; this runs it: the shipped weights load, a view is predicted)."""
    out = subprocess.run([sys.executable, "-c", _PREDICT_BLOCKED], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-3000:]


def test_the_code_names_no_issue_or_stop_numbers():
    """History belongs in CHANGELOG.md: ``grep -rn "stop [0-9]\\|issue [0-9]" src`` finds nothing."""
    pattern = re.compile(r"\b(stop|issue)s?\s+\d", re.IGNORECASE)
    hits = [
        f"{p.relative_to(SRC)}:{n}"
        for p in SRC.rglob("*")
        if p.suffix in (".py", ".md", ".json", ".txt") and p.is_file()
        for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
        if pattern.search(line)
    ]
    assert not hits, hits


def test_stage2s_old_name_still_imports_with_a_warning():
    """``cadgrasp.optimize`` was renamed ``cadgrasp.stage2``; the old name (and its submodules) works for one
    release and says so."""
    import importlib
    import sys

    import cadgrasp.stage2 as stage2
    import cadgrasp.stage2.optimizer as optimizer

    sys.modules.pop("cadgrasp.optimize", None)
    with pytest.warns(DeprecationWarning, match="cadgrasp.stage2"):
        old = importlib.import_module("cadgrasp.optimize")
    assert old.OptimizerConfig is stage2.OptimizerConfig
    assert importlib.import_module("cadgrasp.optimize.optimizer") is optimizer


def test_configs_share_one_validator():
    import dataclasses

    import pytest

    from cadgrasp.configs import check_fields
    from cadgrasp.errors import ConfigError
    from cadgrasp.stage2 import OptimizerConfig, SettleConfig
    from cadgrasp.stage2.inputs import InputConfig

    @dataclasses.dataclass
    class Toy:
        n: int = 1
        r: float = 0.5

    check_fields(Toy(), "int >= 1", "n")
    check_fields(Toy(), "(0, 1)", "r")
    for bad, rule, words in (
        (Toy(n=0), "int >= 1", "Toy.n = 0"),
        (Toy(n=True), "int >= 0", "integer"),
        (Toy(r=float("nan")), ">= 0", "finite"),
        (Toy(r=1.0), "(0, 1)", "(0, 1)"),
    ):
        with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
            check_fields(bad, rule, "n" if rule.startswith("int") else "r")
    with pytest.raises(ConfigError, match=r"SettleConfig.iterations = -1 .* integer >= 0"):
        SettleConfig(iterations=-1)
    with pytest.raises(ConfigError, match=r"OptimizerConfig.particles = 0 .* integer >= 1"):
        OptimizerConfig(particles=0)
    with pytest.raises(ConfigError, match=r"InputConfig.scene_radius_m .* > 0 \[m\]"):
        InputConfig(scene_radius_m=0.0)
