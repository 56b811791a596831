"""The cross-check's verdict: the tolerances, the failures and the readable report."""

from __future__ import annotations

from dataclasses import dataclass

from armrl.tools.crosscheck.dynamics import NUDGE

CHAOS_ROUNDING = 1e-15  # rounding-level start difference assumed by the chaos hint


@dataclass(frozen=True)
class Tolerances:
    """The largest figures :func:`run_crosscheck` accepts.

    Attributes
    ----------
    acceleration
        Relative joint-acceleration error, ABA against PyBullet and MuJoCo
        (measured: at most 1e-13 on 2..5-link arms).
    trajectory
        Largest ``|q|`` (rad) and ``|dq|`` (rad/s) difference up to ``horizon``
        (measured over 1 s: 1e-14 on the packaged scene, at most 6e-11 on generated
        2..5-link arms at dt = 2 ms).
    horizon
        Seconds over which ``trajectory`` applies; later divergence is reported only.
        On chaotic trajectories rounding differences grow exponentially: light arms
        under the PD law at dt = 5 ms part by up to 0.5 within 1 s while their
        accelerations agree to 1e-14; the report then says so (``nudge_growth``).
    collisions
        Contact disagreements outside the band.
    distance
        Largest distance difference (m) between separated link-obstacle pairs.
        PyBullet rounds box edges and cylinder rims with its 1 mm collision margin, so
        its distances exceed the exact ones by up to ``2 (sqrt(2) - 1) mm = 8.28e-4 m``
        (measured: 8.28e-4 m, never below -2e-6 m).
    """

    acceleration: float = 1e-9
    trajectory: float = 1e-8
    horizon: float = 1.0
    collisions: int = 0
    distance: float = 1e-3


def _judged_row(rows: list[dict], t: float) -> dict:
    return next(r for r in rows if abs(r["t"] - t) < 1e-9)


def failures(report: dict, tolerances: Tolerances) -> list[str]:
    """Every figure of ``report`` above its tolerance, as readable sentences."""
    out = []
    dyn, col = report["dynamics"], report["collision"]
    for engine in ("pybullet", "mujoco"):
        value = dyn.get(f"acceleration_{engine}")
        if value is not None and not value <= tolerances.acceleration:
            out.append(
                f"acceleration error vs {engine} {value:.3g} > tolerance "
                f"{tolerances.acceleration:g}"
            )
        for mode in ("torque", "position"):
            rows = dyn[mode].get(engine)
            if rows is None:
                continue
            row = _judged_row(rows, dyn["judged_up_to"])
            worst = max(row["q"], row["dq"])
            if not worst <= tolerances.trajectory:
                nudge = _judged_row(dyn[mode]["nudge_growth"], row["t"])
                growth = max(nudge["q"], nudge["dq"])
                hint = ""
                if growth * CHAOS_ROUNDING > tolerances.trajectory:
                    hint = (
                        f" (chaotic: in armrl itself a start change of {NUDGE:g} rad grows "
                        f"{growth:.2g}-fold by then, so rounding alone can explain it; check "
                        "the accelerations, or shorten --horizon)"
                    )
                out.append(
                    f"{mode} trajectory divergence vs {engine} {worst:.3g} up to {row['t']:g} s "
                    f"> tolerance {tolerances.trajectory:g}{hint}"
                )
    for mode in ("torque", "position"):
        if dyn[mode]["ended_early"] == report["trajectories"]:
            out.append(f"{mode}: every trajectory ended early (blow-up): nothing compared")
    if col["disagreements"] > tolerances.collisions:
        out.append(
            f"{col['disagreements']} collision disagreements > tolerance {tolerances.collisions}"
        )
    if not col["max_distance_error"] <= tolerances.distance:
        out.append(
            f"distance error {col['max_distance_error']:.3g} m > tolerance {tolerances.distance:g}"
        )
    return out


def format_report(report: dict) -> str:
    """The report as a readable table (the figures of ``--json``, rounded)."""
    dyn, col, tol = report["dynamics"], report["collision"], report["tolerances"]
    if report["mujoco"] is None:
        mujoco = "not installed (pip install mujoco): skipped"
    elif "mujoco_error" in dyn:
        mujoco = f"{report['mujoco']}, cannot load the URDF ({dyn['mujoco_error']}): skipped"
    else:
        mujoco = report["mujoco"]
    lines = [
        f"armrl crosscheck: {report['urdf']}"
        + (f" (scene {report['scene']})" if report["scene"] else ""),
        f"  {report['joints']} joints; {report['trajectories']} trajectories x "
        f"{report['seconds']:g} s; dt {report['dt']:g} s x {report['substeps']} substeps; "
        f"seed {report['seed']}; MuJoCo {mujoco}",
        "",
    ]

    def mark(value, limit) -> str:
        return "" if value <= limit else "  FAIL"

    engines = ["pybullet"] + (["mujoco"] if "acceleration_mujoco" in dyn else [])
    lines.append(f"{'joint accelerations, relative error':<44}{'value':>10}{'tolerance':>11}")
    states = dyn["states"]
    for engine in engines:
        value = dyn[f"acceleration_{engine}"]
        lines.append(
            f"  {f'ABA vs {engine} ({states} states)':<42}{value:10.2e}"
            f"{tol['acceleration']:11.0e}{mark(value, tol['acceleration'])}"
        )
    lines.append("")
    times = [r["t"] for r in dyn["torque"]["pybullet"]]
    head = "".join(f"{f'q<={t:g}s':>10}{f'dq<={t:g}s':>10}" for t in times)
    lines.append(f"{'max divergence':<24}{head}{'tolerance':>11}")
    for mode in ("torque", "position"):
        entry = dyn[mode]
        for engine in engines:
            cells = "".join(f"{r['q']:10.2e}{r['dq']:10.2e}" for r in entry[engine])
            row = _judged_row(entry[engine], dyn["judged_up_to"])
            lines.append(
                f"  {mode + ' vs ' + engine:<22}{cells}{tol['trajectory']:11.0e}"
                f"{mark(max(row['q'], row['dq']), tol['trajectory'])}"
            )
        nudge = _judged_row(entry["nudge_growth"], dyn["judged_up_to"])
        lines.append(
            f"    ({mode}: speeds up to {entry['max_speed']:.1f} rad/s, angles moved up to "
            f"{entry['max_angle_change']:.2f} rad, {entry['ended_early']} lane(s) ended early; "
            f"a {NUDGE:g} rad start change grows {max(nudge['q'], nudge['dq']):.2g}-fold "
            f"by {nudge['t']:g} s)"
        )
    lines.append(f"    (tolerance applies up to {dyn['judged_up_to']:g} s)")
    lines.append("")
    low, high = col["signed_error_range"]
    lines += [
        f"{'collisions vs pybullet':<44}{'value':>10}{'tolerance':>11}",
        f"  {'contact disagreements outside the band':<42}{col['disagreements']:10d}"
        f"{tol['collisions']:11d}{mark(col['disagreements'], tol['collisions'])}",
        f"  {'max distance error, separated pairs (m)':<42}{col['max_distance_error']:10.2e}"
        f"{tol['distance']:11.0e}{mark(col['max_distance_error'], tol['distance'])}",
        f"  {'max depth error, penetrating pairs (m)':<42}{col['max_depth_error']:10.2e}",
        f"    ({col['configurations']} configurations, {col['in_contact']} in contact, "
        f"{col['skipped']} within {col['band']:g} m of contact, skipped;",
        f"     {col['pairs']} link-obstacle pairs, {len(col['obstacles'])} "
        f"{'generated ' if col['generated_obstacles'] else ''}obstacles;",
        f"     PyBullet - armrl distance in [{low:.2e}, {high:.2e}] m; FCL any_collision and "
        f"distances disagree {col['fcl_any_vs_distances']}x)",
        "",
    ]
    if report["failures"]:
        lines += ["FAILED:"] + [f"  {f}" for f in report["failures"]]
    else:
        lines.append("ok: every figure within its tolerance")
    return "\n".join(lines)
