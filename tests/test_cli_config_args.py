"""The argparse generator over config dataclasses (cli/_config_args) and the config files (configs)."""

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Literal

import pytest

from cadgrasp.cli._common import CliParser
from cadgrasp.cli._config_args import add_config_arguments, add_preset_argument, config_from_args
from cadgrasp.configs import config_from_dict, config_hash, config_to_dict, field_docs, load_config, write_config
from cadgrasp.errors import ConfigError, FormatError


@dataclasses.dataclass(frozen=True)
class Inner:
    scale: float = 1.5
    """Scale of 100% of things [m]."""


@dataclasses.dataclass(frozen=True)
class Job:
    count: int = 8
    """Items per round."""
    step_m: float = 0.01
    """Step length [m]."""
    name: str = "box"
    """A name."""
    noise: bool = False
    """Add depth noise."""
    fast: bool = True
    """Take shortcuts."""
    density: Literal["dense", "loose"] = "dense"
    """How tightly packed."""
    size: tuple[int, int] = (640, 480)
    """Image width x height [px]."""
    views: tuple[int, ...] = (0, 3)
    """View indices."""
    iterations: int | None = None
    """Optimizer steps; none = the optimizer's default."""
    out: Path = Path("out")
    """Output folder."""
    hand: str = "leap"
    """The hand."""
    inner: Inner = dataclasses.field(default_factory=Inner)
    """Nested settings."""
    tagged: int = dataclasses.field(default=3, metadata={"help": "from metadata"})

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ConfigError("Job", "count", self.count, "must be an integer >= 1")
        if self.step_m <= 0:
            raise ValueError(f"step_m must be positive, got {self.step_m}")  # an unconverted config


def _parser(**kw) -> CliParser:
    p = CliParser(prog="cadgrasp job")
    add_config_arguments(p, Job, exclude=["inner"], **kw)
    return p


def test_field_docs_reads_attribute_docstrings_and_metadata():
    d = field_docs(Job)
    assert d["count"] == "Items per round."
    assert d["size"] == "Image width x height [px]."
    assert d["tagged"] == "from metadata"
    assert field_docs(Inner)["scale"].startswith("Scale of 100%")


def test_defaults_come_from_the_dataclass():
    args = _parser().parse_args([])
    assert config_from_args(Job, args) == Job()
    # Nothing the user did not type is in the namespace: the dataclass is the only source of defaults.
    assert not hasattr(args, "count") and not hasattr(args, "noise")


def test_types_of_each_annotation():
    p = _parser()
    cfg = config_from_args(
        Job,
        p.parse_args(
            ["--count", "3", "--step-m", "0.5", "--name", "mug", "--noise", "--no-fast", "--density", "loose"]
            + [
                "--size",
                "64x48",
                "--views",
                "1",
                "2",
                "5",
                "--iterations",
                "20",
                "--out",
                "/tmp/x",
                "--hand",
                "allegro",
            ]
        ),
    )
    assert cfg.count == 3 and isinstance(cfg.count, int)
    assert cfg.step_m == 0.5 and cfg.name == "mug"
    assert cfg.noise is True and cfg.fast is False
    assert cfg.density == "loose"
    assert cfg.size == (64, 48)
    assert cfg.views == (1, 2, 5)
    assert cfg.iterations == 20
    assert cfg.out == Path("/tmp/x")
    assert cfg.hand == "allegro"
    # The other spellings of a fixed tuple and of None.
    assert config_from_args(Job, p.parse_args(["--size", "32,24"])).size == (32, 24)
    assert config_from_args(Job, p.parse_args(["--size", "32", "24"])).size == (32, 24)
    assert config_from_args(Job, p.parse_args(["--iterations", "none"])).iterations is None


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--density", "sparse"], "invalid choice: 'sparse'"),
        (["--count", "two"], "--count"),
        (["--size", "64"], "expected 2 numbers like 640x480"),
        (["--size", "64xab"], "expected 2 numbers like 640x480"),
        (["--hand", "shadow"], "unknown hand 'shadow'; registered hands: allegro, leap"),
        (["--cuont", "2"], "unrecognized arguments: --cuont"),
    ],
)
def test_bad_flag_values_are_one_line_usage_errors(capsys, argv, fragment):
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cadgrasp job: error: ") and fragment in lines[0], err
    assert lines[0].endswith("(see cadgrasp job --help)")


def test_help_shows_docstring_and_default(capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "Items per round. (default: 8)" in out
    assert "Step length [m]. (default: 0.01)" in out
    assert "Image width x height [px]. (default: 640x480)" in out
    assert "Add depth noise. (default: off)" in out and "--noise, --no-noise" in out
    assert "Take shortcuts. (default: on)" in out
    assert "{dense,loose}" in out and "How tightly packed. (default: dense)" in out
    assert "(default: none)" in out  # iterations
    assert "from metadata (default: 3)" in out


def test_include_rename_prefix_and_required(capsys):
    @dataclasses.dataclass
    class Req:
        dataset: str
        """The dataset folder."""
        n_workers: int = 2
        """Threads."""

    p = CliParser(prog="cadgrasp req")
    flags = add_config_arguments(p, Req, rename={"n_workers": "workers"}, prefix="x-")
    assert flags == {"dataset": "--x-dataset", "n_workers": "--x-workers"}
    assert config_from_args(Req, p.parse_args(["--x-dataset", "d", "--x-workers", "4"])) == Req("d", 4)
    with pytest.raises(SystemExit):
        p.parse_args([])
    assert "the following arguments are required: --x-dataset" in capsys.readouterr().err

    q = CliParser(prog="cadgrasp req")
    add_config_arguments(q, Req, include=["dataset"], positional=["dataset"])
    assert config_from_args(Req, q.parse_args(["folder"])) == Req("folder")
    with pytest.raises(TypeError, match="no fields"):
        add_config_arguments(CliParser(), Req, include=["nope"])


def test_unsupported_annotation_is_a_build_time_error():
    with pytest.raises(TypeError, match="field inner"):
        add_config_arguments(CliParser(), Job)  # the nested dataclass needs its own call


def test_presets_are_overridden_by_explicit_flags():
    presets = {"quick": Job(count=2, noise=True, density="loose"), "full": Job(count=64)}
    p = _parser()
    add_preset_argument(p, presets)
    assert config_from_args(Job, p.parse_args([])) == Job()
    assert config_from_args(Job, p.parse_args(["--preset", "quick"])) == presets["quick"]
    cfg = config_from_args(Job, p.parse_args(["--preset", "quick", "--count", "5", "--no-noise"]))
    assert cfg == Job(count=5, noise=False, density="loose")  # explicit flags win, the rest is the preset's
    # The flag order does not matter.
    assert config_from_args(Job, p.parse_args(["--count", "5", "--preset", "full"])).count == 5
    # A default preset applies without --preset.
    q = _parser()
    add_preset_argument(q, presets, default="full")
    assert config_from_args(Job, q.parse_args([])).count == 64
    with pytest.raises(TypeError):
        add_preset_argument(_parser(), presets, default="nope")


def test_base_and_overrides():
    p = _parser()
    args = p.parse_args(["--name", "mug"])
    cfg = config_from_args(Job, args, base=Job(count=9), inner=Inner(scale=2.0))
    assert cfg == Job(count=9, name="mug", inner=Inner(scale=2.0))


def test_rejected_values_name_the_flag():
    p = _parser(rename={"count": "per-round"})
    with pytest.raises(ConfigError) as exc:
        config_from_args(Job, p.parse_args(["--per-round", "0"]))
    assert str(exc.value).startswith("--per-round 0: Job.count = 0 is invalid: must be an integer >= 1")
    with pytest.raises(ConfigError) as exc:  # a plain ValueError of __post_init__ becomes a ConfigError
        config_from_args(Job, p.parse_args(["--step-m", "-1"]))
    assert str(exc.value).startswith("--step-m -1.0: ") and "step_m must be positive" in str(exc.value)


def test_resolved_config_round_trip(tmp_path):
    cfg = Job(count=4, size=(64, 48), views=(1,), iterations=7, out=Path("x/y"), inner=Inner(0.5))
    path = write_config(tmp_path / "run" / "config.json", cfg)
    data = json.loads(path.read_text())
    assert data["size"] == [64, 48] and data["out"] == "x/y" and data["inner"] == {"scale": 0.5}
    assert load_config(path, Job) == cfg
    assert config_from_dict(Job, config_to_dict(cfg)) == cfg
    assert not list(path.parent.glob("*.tmp"))  # the atomic write leaves no temporary file
    assert config_hash(cfg) == config_hash(load_config(path, Job)) != config_hash(Job())


@pytest.mark.parametrize(
    "text, error, fragment",
    [
        ('{"count": 0}', ConfigError, "Job.count = 0 is invalid"),
        ('{"count": "8"}', ConfigError, "must be an integer"),
        ('{"size": [1, 2, 3]}', ConfigError, "must have 2 entries"),
        ('{"density": "sparse"}', ConfigError, "must be one of"),
        ('{"bogus": 1}', ConfigError, "not a field; valid fields: count"),
        ('{"inner": {"scale": "big"}}', ConfigError, "inner: Inner.scale"),
        ("[1, 2]", FormatError, "must be a JSON object"),
        ('{"count": 8', FormatError, "not valid JSON"),
    ],
)
def test_bad_config_files_raise_the_projects_errors(tmp_path, text, error, fragment):
    f = tmp_path / "config.json"
    f.write_text(text)
    with pytest.raises(error) as exc:
        load_config(f, Job)
    assert fragment in str(exc.value) and str(f) in str(exc.value)


def test_missing_config_file_is_a_format_error(tmp_path):
    with pytest.raises(FormatError, match="no such config file"):
        load_config(tmp_path / "nope.json", Job)


def test_every_flag_of_an_owned_command_has_help_with_a_default():
    from cadgrasp.cli.main import build_parser

    root = build_parser()

    def walk(p: argparse.ArgumentParser, path: str):
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    yield from walk(sp, f"{path} {name}")
            else:
                yield path, a

    owned = ("cadgrasp eval", "cadgrasp hands", "cadgrasp assets")
    for path, a in walk(root, "cadgrasp"):
        if not path.startswith(owned) or a.dest in ("help",) or not a.option_strings:
            continue
        assert a.help, f"{path} {a.option_strings} has no help"
        if a.dest != "json" and not a.required:
            assert "default" in a.help, f"{path} {a.option_strings}: help does not show the default"
