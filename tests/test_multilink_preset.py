"""armrl's multi-link preset (armrl.train.presets.MULTI_LINK, docs/learning.md "More links").

It is chosen for arms of three or more joints when ``preset = "auto"`` (the default),
never for the paper's two-link arm or under ``--table1``; it is recorded in the
configuration; the user's own keys win over it; runs written before it existed read as
the paper's; and its tilings follow the rule of distinct odd displacements.
"""

from __future__ import annotations

import dataclasses

import pytest

from armrl.errors import ConfigError
from armrl.train.presets import (
    EXPERIMENTS,
    config_from_table,
    multi_link_tilings,
    preset,
)
from armrl.train.runs import read_config, write_config


def test_tilings_are_the_fewest_powers_of_two_with_distinct_displacements():
    assert [multi_link_tilings(n) for n in range(2, 9)] == [8, 16, 16, 32, 32, 32, 32]
    for n in range(2, 9):
        t = multi_link_tilings(n)
        displacements = [(2 * k + 1) % t for k in range(2 * n)]
        assert len(set(displacements)) == 2 * n  # no two state variables shifted alike
        assert t == 8 or len({(2 * k + 1) % (t // 2) for k in range(2 * n)}) < 2 * n


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_the_paper_arm_keeps_the_paper_preset(experiment):
    config = preset(experiment)
    assert config.preset == "paper"
    assert config.agent.cmac.tilings == 8 and config.agent.gamma == 0.95


@pytest.mark.parametrize(("scene", "tilings"), [("three_link", 16), ("four_link", 16),
                                                ("five_link", 32)])  # fmt: skip
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_arms_of_three_or_more_joints_get_the_multi_link_preset(scene, tilings, experiment):
    config = preset(experiment, scene=scene)
    assert config.preset == "multi-link"
    assert config.agent.cmac.tilings == tilings
    assert config.agent.gamma == (0.98 if config.agent.kind == "ahc" else 0.95)
    paper = preset(experiment, scene=scene, preset="paper")
    assert paper.preset == "paper" and paper.agent.cmac.tilings == 8
    changed = {"gamma": paper.agent.gamma, "cmac": paper.agent.cmac}
    if experiment == "ahc-pos":  # twice the two-link preset's 0.0005
        assert config.agent.beta == 0.001 and paper.agent.beta == 0.0005
        changed["beta"] = paper.agent.beta
    assert dataclasses.replace(config.agent, **changed) == paper.agent  # the rest is the paper's


def test_table1_is_the_paper_preset_on_any_arm():
    assert preset("ahc-tor", scene="three_link", table1=True).preset == "paper"


def test_the_users_keys_win_and_the_choice_is_recorded(tmp_path):
    table = {"scene": "three_link", "agent": {"gamma": 0.9}}
    config = config_from_table(table, "ahc-tor")
    assert config.preset == "multi-link" and config.agent.gamma == 0.9
    assert config.agent.cmac.tilings == 16
    write_config(tmp_path, config)
    assert 'preset = "multi-link"' in (tmp_path / "config.toml").read_text()
    assert read_config(tmp_path) == config
    chosen = config_from_table({"scene": "three_link", "preset": "paper"}, "q-pos")
    assert chosen.preset == "paper" and chosen.agent.cmac.tilings == 8


def test_a_run_written_before_the_preset_reads_as_the_paper_one(tmp_path):
    """An old three-link run's config.toml has no preset key and every value explicit."""
    write_config(tmp_path, preset("ahc-tor", scene="three_link", preset="paper"))
    path = tmp_path / "config.toml"
    text = path.read_text().replace('preset = "paper"\n', "")
    assert "preset" not in text
    path.write_text(text)
    config = read_config(tmp_path)
    assert config.preset == "paper" and config.agent.cmac.tilings == 8
    assert config.agent.gamma == 0.95


def test_a_bad_preset_names_the_key():
    with pytest.raises(ConfigError, match="preset"):
        preset("q-pos", preset="many-links")
    with pytest.raises(ConfigError, match="preset"):
        config_from_table({"preset": "many-links"}, "q-pos")


def test_the_short_paths_preset_is_named_recorded_and_only_for_position(tmp_path):
    """armrl's short-paths preset (docs/baselines.md): gamma 0.9, and for AHC-POS 16
    tilings at beta 0.001; the paper's presets stay as they are."""
    ahc = preset("ahc-pos", preset="short-paths")
    assert (ahc.agent.gamma, ahc.agent.beta, ahc.agent.cmac.tilings) == (0.9, 0.001, 16)
    q = preset("q-pos", preset="short-paths")
    assert (q.agent.gamma, q.agent.cmac.tilings) == (0.9, 8)
    paper = preset("ahc-pos")
    assert (paper.preset, paper.agent.gamma, paper.agent.beta) == ("paper", 0.95, 0.0005)
    write_config(tmp_path, ahc)
    assert read_config(tmp_path) == ahc
    for experiment in ("ahc-tor", "q-tor"):
        with pytest.raises(ConfigError, match="preset: short-paths .* position"):
            preset(experiment, preset="short-paths")
