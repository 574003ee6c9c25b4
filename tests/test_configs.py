"""Configs own their command line (``core.config``, ``cli.configs``): a setting is one field, and the
command's option, its checks and the file's record of it all come from that field."""

import dataclasses
import typing
from pathlib import Path

import h5py
import pytest
import typer
from typer.testing import CliRunner

from myrmb_data.build import BuildConfig, build_dataset
from myrmb_data.build.execution import Execution
from myrmb_data.cli import app
from myrmb_data.cli.configs import from_config
from myrmb_data.core.config import SAME, choices_of, option, settings
from myrmb_data.core.errors import MyRMBError
from myrmb_data.iqa.base import MethodOptions
from myrmb_data.iqa.config import EvalConfig, IQAConfig
from myrmb_data.learning.config import DecisionConfig
from myrmb_data.store import read_attrs

# a build setting no module declares: one field, in this file alone
Toned = dataclasses.make_dataclass(
    "Toned",
    [("tone", str, option("warm", "the build's tone", choices=("warm", "cool")))],
    bases=(BuildConfig,),
    frozen=True,
)


def _toned_app(built: list) -> typer.Typer:
    toy = typer.Typer()

    @toy.command()
    @from_config(Toned)
    def build(out: Path = typer.Option(..., "--out"), cfg: Toned = None) -> None:
        build_dataset(out, cfg, log=lambda *_: None)
        built.append(cfg)

    @toy.command()
    def other() -> None:  # a second command, so that the first is called by name
        pass

    return toy


def test_a_new_setting_is_one_field(tmp_path, policy_cache, tiny_build):
    """One field added to the build's config is on the command line, with its help, default and
    choices, is checked, and is in the file's recorded configuration; the data is the same."""
    built: list = []
    toy, runner = _toned_app(built), CliRunner()
    shown = runner.invoke(toy, ["build", "--help"], env={"COLUMNS": "200"}).output
    line = next(x for x in shown.splitlines() if "--tone" in x)
    assert "warm|cool" in line and "the build's tone" in line and "[default: warm]" in line
    bad = runner.invoke(toy, ["build", "--out", str(tmp_path / "x.h5"), "--tone", "hot"])
    assert bad.exit_code == 2 and "'hot' is not one of 'warm', 'cool'" in bad.output
    with pytest.raises(MyRMBError, match="unknown tone 'hot'; valid: warm, cool"):
        Toned("synthetic", "tiny", tone="hot")

    out = tmp_path / "toned.h5"
    ran = runner.invoke(
        toy, ["build", "--out", str(out), "--preset", "tiny", "--tone", "cool", "--device", "cpu"]
    )
    assert ran.exit_code == 0, ran.output
    assert built[0].tone == "cool" and built[0].preset.name == "tiny"
    with h5py.File(out, "r") as f:
        recorded = read_attrs(f)["config"]
        digest = f.attrs["content_digest"]
    assert recorded["tone"] == "cool"
    assert {k: recorded[k] for k in ("source", "preset", "seed", "judges")} == {
        "source": "synthetic",
        "preset": "tiny",
        "seed": 0,
        "judges": 1,
    }
    assert digest == tiny_build[1]["content_digest"]  # a setting that changes nothing changes no byte


CONFIGS = {
    "eval-iqa": (EvalConfig, MethodOptions),
    "build-dataset": (BuildConfig, Execution),
    "train-iqa": (IQAConfig,),
    "train-policy": (DecisionConfig,),
}


@pytest.mark.parametrize("command", CONFIGS)
def test_each_setting_is_its_commands_option(command):
    """Every command-line setting of a command's configs is one of its options, with the field's
    flag, help, default (or the command line's own) and choices (the owner's)."""
    params = {p.name: p for p in typer.main.get_command(app).commands[command].params}
    for cls in CONFIGS[command]:
        for f, s in settings(cls):
            if not s.cli:  # set by the library (eval-iqa's own --checkpoint is one per task)
                assert f.name not in params or params[f.name].help != s.help
                continue
            p = params[f.name]
            assert p.opts == [s.flag or "--" + f.name.replace("_", "-")] and p.help == s.help
            want = f.default if s.cli_default is SAME else s.cli_default
            want = (not want) if s.negate else want
            assert p.default == (None if want is dataclasses.MISSING else want), f.name
            if s.choices is not None:
                assert typing.get_args(p.type_descriptor.annotation) == choices_of(s), f.name


def test_the_library_and_the_command_line_refuse_alike(run_cli, tiny_build):
    """A config checks its own choices and bounds, so the library refuses what the command line does,
    naming the setting as the reader calls it (a parameter, or the flag)."""
    path, _ = tiny_build
    with pytest.raises(MyRMBError, match="unknown view pool 'max'; valid: mean, min"):
        EvalConfig(method="psnr", view_pool="max")
    with pytest.raises(MyRMBError, match="n_boot must be 0..100000, got -1"):
        EvalConfig(method="psnr", n_boot=-1)
    with pytest.raises(MyRMBError, match="unknown LPIPS net 'vgg19'; valid: alex, vgg, squeeze"):
        MethodOptions(net="vgg19")
    with pytest.raises(MyRMBError, match="give exactly one of method and predictions"):
        EvalConfig()
    code, _, err = run_cli("eval-iqa", "--dataset", path, "--task", "high")
    assert code == 2 and "give exactly one of --method and --predictions" in err


def test_evaluate_takes_the_config_or_its_fields(tiny_build):
    import myrmb_data as mr

    path, _ = tiny_build
    cfg = EvalConfig(method="psnr", n_boot=0, split="all")
    by_object = mr.evaluate(path, "low", cfg)
    by_name = mr.evaluate(path, "low", method="psnr", n_boot=0, split=None)
    changed = mr.evaluate(path, "low", cfg, fit="logistic4")
    for r in (by_object, by_name):
        r.pop("seconds")
    assert by_object == by_name and by_object["split"] == "all"
    assert changed["fit"] == "logistic4" and changed["criteria"]["srcc"] == by_object["criteria"]["srcc"]


def test_a_command_cannot_declare_its_configs_setting_twice():
    def twice(seed: int = typer.Option(0, "--seed"), cfg: BuildConfig = None) -> None: ...

    with pytest.raises(TypeError, match="seed both the command's and BuildConfig's"):
        from_config(BuildConfig)(twice)
