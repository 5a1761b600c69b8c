"""The learned stage 1's three models, loaded and checked together (the sampler is ``cadgrasp.stage1.learned``)."""

from dataclasses import dataclass, field
from pathlib import Path

from cadgrasp.errors import InputError
from cadgrasp.models.ibs_diffusion import IBSDiffusion
from cadgrasp.models.loading import RECORDED, load_pretrained, recorded_scene_folder, recorded_scene_net
from cadgrasp.models.scene_net import SceneNet
from cadgrasp.models.wrist_diffusion import WristDiffusion


@dataclass(frozen=True)
class LearnedModels:
    """The scene network, the wrist-pose diffusion and the IBS diffusion of one stage 1, checked to fit together:
    the wrist model reads the scene network's features."""

    scene_net: SceneNet
    wrist: WristDiffusion
    ibs: IBSDiffusion
    records: dict[str, dict] = field(default_factory=dict)
    """Training records (config.json ``extra``) by ``scene_net`` / ``ibs_diffusion``: the cloud sizes the models were
    trained with."""

    def __post_init__(self) -> None:
        for name, m, cls in (
            ("scene_net", self.scene_net, SceneNet),
            ("wrist", self.wrist, WristDiffusion),
            ("ibs", self.ibs, IBSDiffusion),
        ):
            if not isinstance(m, cls):
                raise InputError(f"LearnedStage1: {name} must be a {cls.__name__}, got {type(m).__name__}")
        if self.wrist.config.feature_dim != self.scene_net.feature_dim:
            raise InputError(
                f"the wrist model takes {self.wrist.config.feature_dim}-d features but the scene network gives "
                f"{self.scene_net.feature_dim}-d; pass the scene network the wrist model was trained with"
            )

    @classmethod
    def load(
        cls,
        scene: str | Path | SceneNet = "default",
        wrist: str | Path | WristDiffusion = "default",
        ibs: str | Path | IBSDiffusion = "default",
        device: str = "cpu",
    ) -> "LearnedModels":
        """Each model from a run / weights folder, ``"default"`` (the shipped weights) or an instance.

        ``scene="recorded"`` takes the scene network the wrist model records it was trained on (a ``ci`` run's
        random one included). A wrist model recording another scene network than ``scene`` is refused: its
        features would mean nothing to it. Missing weights raise ``MissingWeightsError`` naming the fix."""
        w, _, w_rec = load_pretrained("wrist_diffusion", WristDiffusion, wrist, "wrist", device)
        if isinstance(scene, str) and scene == RECORDED:
            s, s_rec = recorded_scene_net(w_rec, device)
        else:
            s, s_dir, s_rec = load_pretrained("scene_net", SceneNet, scene, "scene", device)
            data = w_rec.get("data") if isinstance(w_rec.get("data"), dict) else {}
            want = recorded_scene_folder(w_rec)
            if s_dir is not None and data.get("random_scene") is not None:
                raise InputError(
                    f"the wrist model was trained on a randomly initialised scene network (a ci run), not on "
                    f"{s_dir}; pass scene='{RECORDED}'"
                )
            if s_dir is not None and want is not None and want.resolve() != s_dir.resolve():
                raise InputError(
                    f"the wrist model was trained on the scene network {data.get('scene_weights')!r} but "
                    f"scene={str(scene)!r} is {s_dir}; pass that scene network (or scene='{RECORDED}')"
                )
        i, _, i_rec = load_pretrained("ibs_diffusion", IBSDiffusion, ibs, "ibs", device)
        return cls(s, w, i, {"scene_net": s_rec, "ibs_diffusion": i_rec})
