"""A config per learner: AHC and Q(lambda) have their own settings, and a key of the other
learner is a ConfigError naming it, from ``--set``, from config files and in sweeps (so a
sweep over ``agent.temperature`` of an AHC experiment cannot run identical points)."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from armrl.cli import main
from armrl.config import to_table
from armrl.errors import ConfigError
from armrl.learn.ahc import AHCConfig
from armrl.learn.qlearning import QConfig
from armrl.tools.sweep import parse_sweep
from armrl.train.presets import EXPERIMENTS, config_from_table, preset, without_other_learner

AHC_ONLY = {"alpha", "sigma_start", "sigma_min", "sigma_max"}
Q_ONLY = {"actions", "temperature", "q_init"}


def test_each_learner_has_its_own_keys():
    ahc = {f.name for f in dataclasses.fields(AHCConfig)}
    q = {f.name for f in dataclasses.fields(QConfig)}
    assert ahc & q == {"kind", "gamma", "lam", "queue", "cmac", "beta"}
    assert ahc - q == AHC_ONLY and q - ahc == Q_ONLY
    for name in EXPERIMENTS:
        agent = preset(name).agent
        assert isinstance(agent, AHCConfig if name.startswith("ahc") else QConfig)
        assert set(to_table(preset(name))["agent"]) <= {f.name for f in dataclasses.fields(agent)}


@pytest.mark.parametrize(
    ("experiment", "key", "value", "owner"),
    [
        ("ahc-pos", "temperature", 0.05, "q"),
        ("ahc-tor", "actions", [0.0, 1.0], "q"),
        ("q-pos", "sigma_start", 0.2, "ahc"),
        ("q-tor", "alpha", 0.2, "ahc"),
    ],
)
def test_a_key_of_the_other_learner_is_named(experiment, key, value, owner):
    message = rf"^agent\.{key}: a setting of the '{owner}' learner; {experiment} uses"
    with pytest.raises(ConfigError, match=message):
        config_from_table({"agent": {key: value}}, experiment)


def test_a_union_config_is_told_apart_by_kind():
    config = config_from_table({"agent": {"temperature": 0.05}}, "q-pos")
    assert isinstance(config.agent, QConfig) and config.agent.temperature == 0.05
    with pytest.raises(ConfigError, match=r"^agent.kind: experiment ahc-pos uses 'ahc', got 'q'"):
        config_from_table({"agent": {"kind": "q"}}, "ahc-pos")


def test_set_and_config_files_refuse_the_other_learners_keys(tmp_path: Path, capsys):
    out = tmp_path / "run"
    assert main(["train", "ahc-pos", "--set", "agent.temperature=0.05", "--out", str(out)]) == 2
    assert "agent.temperature: a setting of the 'q' learner" in capsys.readouterr().err
    config = tmp_path / "my.toml"
    config.write_text("[agent]\nq_init = [0.0, 0.2]\n")
    assert main(["train", "ahc-tor", "--config", str(config), "--out", str(out)]) == 2
    assert "agent.q_init: a setting of the 'q' learner" in capsys.readouterr().err
    assert not out.exists()


def test_sweeps_refuse_the_other_learners_keys():
    table = {"experiment": "ahc-pos", "grid": {"agent.temperature": [0.01, 0.02]}}
    with pytest.raises(ConfigError, match=r"agent\.temperature: a setting of the 'q' learner"):
        parse_sweep(table)
    both = {"grid": {"experiment": ["ahc-pos", "q-pos"], "agent.temperature": [0.01, 0.02]}}
    with pytest.raises(ConfigError, match=r"ahc-pos uses 'ahc'"):
        parse_sweep(both)


def test_runs_written_with_both_learners_keys_still_load():
    """Run files of the first layout held every key of both learners in ``[agent]``: they
    load as run directories, ``--config`` files and sweep bases."""
    for name in EXPERIMENTS:
        table = to_table(preset(name))
        old = dict(table, agent={**table["agent"], "alpha": 0.1, "temperature": 0.01})
        old["agent"].update({"sigma_start": 0.1, "actions": [], "q_init": [0.0, 0.1]})
        old["agent"].update({k: v for k, v in table["agent"].items()})
        assert without_other_learner(old) == table
        assert config_from_table(old) == preset(name)
    committed = Path(__file__).resolve().parents[1] / "docs" / "reproduction" / "paper" / "runs"
    for name in EXPERIMENTS:
        path = committed / name / "config.toml"
        assert "temperature" in path.read_text() and "sigma_start" in path.read_text()
        assert config_from_table(tomllib.loads(path.read_text())).experiment == name
        assert parse_sweep({"config": str(path), "seeds": 1}, committed / "sweep.toml").points
