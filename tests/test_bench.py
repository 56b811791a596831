"""Tests of ``armrl bench``: the shape and consistency of its output, never its speed.

Benchmarks are not tests: nothing here asserts a rate.  ``armrl bench --quick --json``
must print every measurement with a positive rate, ratios that are the quotients of
the rates they name, targets that follow from the ratios, the memory per agent
against Table 1, and, when a peer is not installed, say so instead of failing.
"""

from __future__ import annotations

import contextlib
import io
import json
import math

import pytest

from armrl.cli import main
from armrl.sim import BACKENDS
from armrl.tools import bench, bench_envs, bench_rollout
from armrl.train.presets import EXPERIMENTS
from armrl.train.session import PROGRESS_STEPS


@pytest.fixture(scope="module")
def result() -> dict:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["bench", "--quick", "--json"]) == 0
    return json.loads(out.getvalue())


pytestmark = pytest.mark.slow


def test_keys_and_settings(result):
    assert set(result) == {
        "machine",
        "settings",
        "simulator",
        "training",
        "peers",
        "mesh",
        "ratios",
        "interface",
        "rollout",
        "targets",
        "memory",
    }
    assert result["machine"]["nproc"] >= 1 and result["machine"]["cpu"]
    for name in ("numpy", "numba", "pin"):
        assert result["machine"]["versions"][name] != "not installed"
    settings = result["settings"]
    assert settings["quick"] is True and settings["rounds"] == 1 and settings["seconds"] > 0
    assert settings["substeps"] >= 1 and settings["dt"] > 0


def test_every_measurement_has_a_positive_rate(result):
    sims = [(s["backend"], s["control"], s["batch"]) for s in result["simulator"]]
    assert sorted(sims) == sorted(
        (b, c, n) for b in BACKENDS for c in ("torque", "position") for n in bench.SIM_BATCHES
    )
    trains = [(t["experiment"], t["lanes"]) for t in result["training"]]
    assert sorted(trains) == sorted((e, n) for e in EXPERIMENTS for n in bench.TRAIN_LANES)
    # training is measured as `armrl train` runs it: a progress callback every k steps
    assert {t["callback_every"] for t in result["training"]} == {PROGRESS_STEPS}
    for row in result["simulator"] + result["training"]:
        assert math.isfinite(row["rate"]) and row["rate"] > 0, row
    assert set(result["peers"]) == {"reacher", "pybullet"}
    for name, peer in result["peers"].items():
        if "skipped" in peer:  # not installed here: said so, not measured
            assert "rate" not in peer and peer["skipped"], name
        else:
            assert peer["rate"] > 0, name
    pybullet = result["peers"]["pybullet"]
    if "rate" in pybullet:  # the convention: one arm control step = substeps stepSimulation
        substeps = result["settings"]["substeps"]
        assert pybullet["step_simulation_rate"] == pytest.approx(pybullet["rate"] * substeps)


def test_ratios_are_the_quotients_of_the_rates(result):
    rates = {
        f"simulator_{s['backend']}_{s['control']}_{s['batch']}": s["rate"]
        for s in result["simulator"]
    }
    rates |= {f"training_{t['experiment']}_{t['lanes']}": t["rate"] for t in result["training"]}
    for lanes in bench.TRAIN_LANES:
        rates[f"training_{lanes}"] = min(
            t["rate"] for t in result["training"] if t["lanes"] == lanes
        )
    assert set(result["ratios"]) == set(rates)
    for key, by_peer in result["ratios"].items():
        assert set(by_peer) == set(result["peers"])
        for name, ratio in by_peer.items():
            peer = result["peers"][name]
            if "skipped" in peer:
                assert ratio is None
            else:
                assert ratio == pytest.approx(rates[key] / peer["rate"], rel=1e-12)
    assert len(result["targets"]) == len(bench.TARGETS) + len(bench_envs.TARGETS)
    for target in result["targets"][: len(bench.TARGETS)]:
        ratio = result["ratios"][target["key"]][target["peer"]]
        assert target["ratio"] == ratio
        assert target["met"] == (None if ratio is None else ratio >= target["minimum"])


def test_the_interface_ratios_are_the_quotients_of_its_rates(result):
    interface = result["interface"]
    rates = {k: v["rate"] for k, v in interface["rates"].items() if "rate" in v}
    cases = {"vector_env_256", "batchsim_256", "sync_arm_env_256", "arm_env", "arm_env_make"}
    assert cases <= set(rates)
    assert all(rate > 0 for rate in rates.values())
    rates["reacher"] = result["peers"]["reacher"].get("rate")
    for target in result["targets"][len(bench.TARGETS) :]:
        top, bottom = rates.get(target["key"]), rates.get(target["peer"])
        if top is None or bottom is None:
            assert target["ratio"] is None and target["met"] is None
        else:
            assert target["ratio"] == pytest.approx(top / bottom, rel=1e-12)
            assert target["met"] == (target["ratio"] >= target["minimum"])
    for key, ratio in interface["vector_env_over"].items():
        assert ratio == pytest.approx(rates["vector_env_256"] / rates[key], rel=1e-12)
    assert "Gymnasium interface" in bench.format_table(result)


def test_envpool_is_measured_or_skipped_and_the_all_core_ratio_follows(result):
    """EnvPool is optional: with it, its one-thread and all-core rates and the all-core
    ratio; without it, both rows say why and the ratio is None."""
    interface = result["interface"]
    rows, every = interface["rates"], interface["all_cores_over"]["envpool_reacher_256_all"]
    assert rows["vector_env_256_all"]["rate"] > 0 and interface["cores"] >= 1
    if "skipped" in rows["envpool_reacher_256"]:
        assert "skipped" in rows["envpool_reacher_256_all"] and every is None
        lines = bench.format_table(result).splitlines()
        assert any(line.split()[:2] == ["envpool_reacher_256", "skipped"] for line in lines)
    else:
        peer = rows["envpool_reacher_256_all"]["rate"]
        assert every == pytest.approx(rows["vector_env_256_all"]["rate"] / peer, rel=1e-12)
        assert "vector env / EnvPool Reacher-v5" in bench.format_table(result)


def test_mesh_fallback_rows(result):
    """The mesh arm on the Pinocchio backend, at every batch and control of the simulator
    rows, each with its ratios to the cylinder arm's rates of the same run."""
    mesh = result["mesh"]
    assert mesh["sides"] == bench.MESH_SIDES
    assert mesh["triangles_per_link"] == [4 * bench.MESH_SIDES] * 2  # the paper's two links
    rows = mesh["rows"]
    assert sorted((m["backend"], m["control"], m["batch"]) for m in rows) == sorted(
        ("pinocchio", c, n) for c in ("torque", "position") for n in bench.SIM_BATCHES
    )
    cylinder = {(s["backend"], s["control"], s["batch"]): s["rate"] for s in result["simulator"]}
    for m in rows:
        assert math.isfinite(m["rate"]) and m["rate"] > 0, m
        for backend in BACKENDS:
            want = m["rate"] / cylinder[(backend, m["control"], m["batch"])]
            assert m[f"ratio_to_{backend}_cylinders"] == pytest.approx(want, rel=1e-12)
    assert not any(key.startswith("mesh") for key in result["ratios"])  # not against peers


def test_memory_against_table1(result):
    rows = {m["experiment"]: m for m in result["memory"]}
    assert set(rows) == set(EXPERIMENTS)
    # docs/learning.md: 282,808 B per AHC agent and 1,242,264 B per Q agent (float32)
    assert rows["ahc-pos"]["bytes"] == rows["ahc-tor"]["bytes"] == 282_808
    assert rows["q-pos"]["bytes"] == rows["q-tor"]["bytes"] == 1_242_264
    assert rows["ahc-pos"]["table1_bytes"] == 672 * 1024
    assert rows["q-pos"]["table1_bytes"] == 2048 * 1024
    for m in rows.values():
        assert m["fraction_of_table1"] == pytest.approx(m["bytes"] / m["table1_bytes"])


def test_the_table_names_every_measurement(result):
    text = bench.format_table(result)
    for line in ("Simulator", "Mesh", "Training", "Peers", "MuJoCo rollout", "Targets", "Memory"):
        assert line in text
    for experiment in EXPERIMENTS:
        assert experiment in text
    for control in ("torque", "position"):
        assert control in text
    for target in result["targets"]:
        assert target["name"] in text


def test_a_missing_peer_is_skipped_with_a_message(monkeypatch):
    class Missing:
        def __init__(self) -> None:
            raise ImportError("No module named 'gymnasium.envs.mujoco' (test)")

    monkeypatch.setattr(bench, "_ReacherCase", Missing)
    lines: list[str] = []
    out = bench.run_bench(quick=True, seconds=0.01, log=lines.append)
    assert "No module named" in out["peers"]["reacher"]["skipped"]
    assert any("reacher: skipped" in line for line in lines)
    assert all(r["reacher"] is None for r in out["ratios"].values())
    assert "reacher: skipped" in bench.format_table(out)
    assert "peer skipped" in bench.format_table(out)


def test_a_mesh_arm_that_cannot_be_made_is_skipped(monkeypatch):
    """A scene whose arm already names meshes has no mesh copy: said so, not measured."""

    def refuse(urdf, folder, sides):
        raise ValueError(f"{urdf}: names meshes; only a URDF without meshes is copied")

    monkeypatch.setattr(bench, "write_mesh_collision", refuse)
    lines: list[str] = []
    out = bench.run_bench(quick=True, seconds=0.01, log=lines.append)
    assert "names meshes" in out["mesh"]["skipped"] and "rows" not in out["mesh"]
    assert any(line.startswith("mesh: skipped") for line in lines)
    assert "Mesh collision arm: skipped" in bench.format_table(out)


def test_the_rollout_rows_pair_mujoco_and_armrl_on_the_same_batch_and_threads(result):
    rows = result["rollout"]["rows"]
    assert sorted((r["batch"], r["threads"]) for r in rows) == sorted(
        (b, bench_rollout.cores() if t == 0 else t)
        for b in bench_rollout.BATCHES
        for t in bench_rollout.THREADS
    )
    for r in rows:
        assert r["mujoco_rate"] > 0 and r["armrl_rate"] > 0
        assert math.isclose(r["ratio"], r["armrl_rate"] / r["mujoco_rate"])
        assert r["timestep"] == result["settings"]["dt"]
        assert r["substeps"] == result["settings"]["substeps"]
        threads = 1 if r["threads"] == 1 else 0
        assert r["armrl_label"] == f"threads{threads}_simulator_numba_torque_{r['batch']}"
    assert not any(key.startswith("threads") for key in bench._rates(result))


def test_the_rollout_steps_the_arm_as_the_crosscheck_engine_does():
    """The rollout's last state is that of stepping MuJoCo's model of the same URDF one
    substep at a time with the same torques: the bench rolls out the arm it claims to."""
    import mujoco
    import numpy as np

    from armrl.model.scene import load_scene
    from armrl.tools.crosscheck import MuJoCo

    scene = load_scene()
    case = bench_rollout.RolloutCase(scene, 32, 0, bench.TORQUE_RANGE)
    try:
        assert case() == 32 * (bench_rollout.CHUNK // 32)
        cfg = scene.config.sim
        path = f"{case.folder.name}/{scene.arm.path.name}"
        engine = MuJoCo(mujoco, path, scene.arm, cfg.dt, cfg.gravity)
        for lane in (0, 31):
            q0 = case.initial[lane, 1 : 1 + scene.arm.n_joints]
            engine.set_state(q0, np.zeros(scene.arm.n_joints))
            for k in range(case.nstep):
                engine.step(case.control[lane, k, engine.dof])
            q, dq = engine.state()
            n = scene.arm.n_joints
            np.testing.assert_allclose(case.state[lane, -1, 1 : 1 + n], q, atol=1e-12)
            np.testing.assert_allclose(case.state[lane, -1, 1 + n : 1 + 2 * n], dq, atol=1e-12)
    finally:
        case.close()


def test_without_mujoco_the_rollout_is_skipped(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_mujoco(name, *args, **kwargs):
        if name == "mujoco" or name.startswith("mujoco."):
            raise ImportError("No module named 'mujoco' (test)")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mujoco)
    lines: list[str] = []
    mj, ours, skipped = bench_rollout.cases(None, 5.0, lambda b, t: None, lines.append)
    assert mj == [] and ours == [] and "No module named" in skipped["skipped"]
    assert any(line.startswith("mujoco rollout: skipped") for line in lines)
    assert "skipped" in "\n".join(
        bench_rollout.format_lines(bench_rollout.result([], [], {}, skipped))
    )
