"""FitConfig by stage: each part checks itself, its defaults are its config group's yaml,
one optimizer yaml with one-line variants, and the old flat ``optimizer.*`` keys still
work through the alias table with a DeprecationWarning."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from lsindy_torch import FitConfig
from lsindy_torch.cli import renamed_overrides
from lsindy_torch.cli.train import CONF_DIR
from lsindy_torch.errors import ConfigError
from lsindy_torch.identification.config import RENAMED, renamed_key, stage_groups

PARTS = ("optimizer", "regression", "selection", "cv_rollout", "output_error", "ensemble",
         "uncertainty")


def _yaml(group: str, option: str = "default") -> dict:
    # as Hydra reads it (PyYAML alone reads 1.0e10 as a string)
    return OmegaConf.to_container(OmegaConf.load(Path(CONF_DIR) / group / f"{option}.yaml"))


# lsindy-train's default turns these on (conf/<group>/default.yaml); FitConfig() and the
# groups' `none` option are the regression alone
STACK = {"cv_rollout": {"enabled": True},
         "output_error": {"enabled": True, "swaps": True, "add": True, "add_lagrangian": True,
                          "prune": True}}


def _composed(group: str, option: str) -> dict:
    """The group option as Hydra composes it: a `defaults: [default, _self_]` file over
    the group's default."""
    values = _yaml(group, option)
    if values.pop("defaults", None) == ["default", "_self_"]:
        values = {**_yaml(group), **values}
    return values


@pytest.mark.parametrize("group", PARTS)
def test_each_part_defaults_are_its_group_yaml(group):
    """The dataclass and the yaml a user edits say the same: same keys, same values; where
    lsindy-train's default adds a stage, FitConfig() is the group's `none` option and the
    default differs from it in exactly the keys that turn the stage on."""
    if group in STACK:
        assert dataclasses.asdict(getattr(FitConfig(), group)) == _composed(group, "none")
        default, none = _yaml(group), _composed(group, "none")
        assert {k: v for k, v in default.items() if none[k] != v} == STACK[group]
        return
    values = _yaml(group, "apgd" if group == "optimizer" else "default")
    assert dataclasses.asdict(getattr(FitConfig(), group)) == values


def test_the_errors_in_variables_default_and_none():
    from lsindy_torch.identification.eiv import EIVConfig
    assert dataclasses.asdict(EIVConfig()) == _composed("eiv", "none")
    assert _yaml("eiv")["draws"] == 10


def test_one_optimizer_file_and_one_line_variants():
    conf = Path(CONF_DIR) / "optimizer"
    for path in sorted(conf.glob("*.yaml")):
        if path.stem == "apgd":
            continue
        assert _yaml("optimizer", path.stem) == {"defaults": ["apgd", "_self_"],
                                                 "name": path.stem}


def test_optimizer_group_holds_only_the_solver():
    assert set(_yaml("optimizer", "apgd")) & set(RENAMED) == set()


@pytest.mark.parametrize("part, values, field", [
    ("optimizer", {"name": "adam"}, "optimizer.name"),
    ("optimizer", {"penalty": "fixed"}, "optimizer.lam"),
    ("optimizer", {"max_iter": 0}, "optimizer.max_iter"),
    ("regression", {"formulation": "mixed"}, "regression.formulation"),
    ("regression", {"weak_power": 1}, "regression.weak_power"),
    ("regression", {"chunk_size": 2.5}, "regression.chunk_size"),
    ("selection", {"t_min": -1.0}, "selection.t_min"),
    ("selection", {"admissible": "yes"}, "selection.admissible"),
    ("cv_rollout", {"folds": 1}, "cv_rollout.folds"),
    ("output_error", {"prune": True}, "output_error.prune"),
    ("ensemble", {"models": 1}, "ensemble.models"),
    ("uncertainty", {"bootstrap": -1}, "uncertainty.bootstrap"),
    ("selection", {"nope": 1}, "selection.nope"),
    ("regression", {"seed": 1}, "regression.seed"),
])
def test_a_bad_value_is_refused_where_it_is_made_naming_its_key(part, values, field):
    with pytest.raises(ConfigError) as err:
        FitConfig(**{part: values})
    assert err.value.field == field and str(err.value).startswith(field + " ")


def test_parts_are_frozen_and_replace_checks_again():
    config = FitConfig(output_error={"enabled": True})
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.output_error.enabled = False
    with pytest.raises(ConfigError, match=r"^output_error\.horizon "):
        dataclasses.replace(config.output_error, horizon=0.0)
    off = dataclasses.replace(config, output_error=dataclasses.replace(config.output_error,
                                                                       enabled=False))
    assert not off.output_error.enabled and config.output_error.enabled


def test_from_mapping_reads_the_groups_and_the_top_level():
    config = FitConfig.from_mapping({"optimizer": {"name": "fista"}, "selection":
                                     {"t_test": "iid"}, "seed": 3, "dtype": "float32"})
    assert config.optimizer.name == "fista" and config.selection.t_test == "iid"
    assert (config.seed, config.dtype) == (3, "float32")
    assert config.regression == FitConfig().regression


@pytest.mark.parametrize("old", sorted(RENAMED))
def test_every_old_optimizer_key_still_works_with_a_warning(old):
    group, key = RENAMED[old].split(".")
    default = getattr(getattr(FitConfig(), group), key)
    value = _changed(default, group, key)
    extra = {"enabled": True} if group == "output_error" and key != "enabled" else {}
    if group == "ensemble" and key == "support":
        extra = {"models": 2}
    with pytest.warns(DeprecationWarning, match=rf"optimizer\.{old} is deprecated.*use "
                                               rf"{group}\.{key}"):
        config = FitConfig.from_mapping({"optimizer": {"name": "apgd", old: value},
                                         group: extra})
    assert getattr(getattr(config, group), key) == value
    assert renamed_key(f"optimizer.{old}") == f"{group}.{key}"


def _changed(default, group, key):
    """A valid value other than the default."""
    if isinstance(default, bool):
        return not default
    if key == "t_test":
        return "iid"
    if key == "formulation":
        return "strong"
    if default is None:
        return 2.0
    if group == "ensemble" and key == "models":
        return 4
    if key in ("gain", "agree", "threshold"):
        return default / 2
    return type(default)(default + 1) if isinstance(default, int) else default * 2


def test_stored_old_configs_are_read_without_a_warning(recwarn):
    groups = stage_groups({"optimizer": {"name": "apgd", "output_error": True}}, warn=False)
    assert groups["output_error"] == {"enabled": True} and groups["optimizer"] == {
        "name": "apgd"}
    assert not [w for w in recwarn if issubclass(w.category, DeprecationWarning)]


def test_command_line_overrides_are_renamed():
    with pytest.warns(DeprecationWarning, match="is deprecated") as seen:
        out = renamed_overrides(["optimizer.cv_folds=3", "+optimizer.output_error=true",
                                 "optimizer=fista", "optimizer.max_iter=10", "seed=1"])
    assert [str(w.message).split()[0] for w in seen] == ["optimizer.cv_folds",
                                                          "optimizer.output_error"]
    assert out == ["cv_rollout.folds=3", "output_error.enabled=true", "optimizer=fista",
                   "optimizer.max_iter=10", "seed=1"]


def test_console_script_takes_an_old_key_and_says_so():
    exe = Path(sys.executable).parent / "lsindy-train"
    out = subprocess.run([str(exe), "optimizer.output_error=true", "optimizer.t_test=iid",
                          "--cfg", "job"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    job = yaml.safe_load(out.stdout)
    assert job["output_error"]["enabled"] is True and job["selection"]["t_test"] == "iid"
    assert "output_error" not in job["optimizer"]
    assert ("warning: optimizer.output_error is deprecated and will be removed in the next "
            "release: use output_error.enabled") in out.stderr
