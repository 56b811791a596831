"""armrl compare's tables and its figure's curves, on curves made up to know their answers."""

from __future__ import annotations

import numpy as np

from armrl.tools.compare import first_reach, on_grid, seconds, speed_table


def seed(successes, env_steps, wall) -> dict[str, np.ndarray]:
    return {key: np.array(value, dtype=float) for key, value in
            (("successes", successes), ("env_steps", env_steps), ("wall", wall),
             ("mean_steps", np.ones(len(successes))))}  # fmt: skip


def test_speed_table_gives_each_seeds_first_row_past_each_threshold():
    a = seed([500, 860, 800, 995], [1000, 2000, 3000, 4000], [1.0, 2.0, 3.0, 4.0])
    b = seed([870, 900, 990, 999], [1500, 2500, 3500, 4500], [0.5, 1.0, 1.5, 2.0])
    c = seed([100, 200], [1000, 2000], [10.0, 20.0])
    assert first_reach(a, 850) == (2000.0, 2.0)  # the first, not the row after a dip
    assert first_reach(b, 990) == (3500.0, 1.5) and first_reach(c, 850) is None
    runs = [
        {"name": "both", "seeds": {0: a, 1: b}},
        {"name": "one", "seeds": {0: a, 1: c}},
        {"name": "none", "seeds": {0: c}},
    ]
    lines = speed_table(runs).splitlines()
    assert lines[0] == (
        "| run | seeds | env steps to 850 | wall time to 850 | env steps to 990 "
        "| wall time to 990 |"
    )
    assert lines[2] == "| both | 2 | 1,500–2,000 | 0.5–2 s | 3,500–4,000 | 1.5–4 s |"
    assert lines[3] == "| one | 2 | 2,000 (1 never) | 2 s | 4,000 (1 never) | 4 s |"
    assert lines[4] == "| none | 1 | never | never | never | never |"


def test_seconds_are_never_in_scientific_notation():
    assert [seconds(x) for x in (1e-5, 0.0914, 0.6478, 224.4, 999.4, 999.6, 4533.49, 12345.6)] == [
        "0.00001", "0.0914", "0.648", "224", "999", "1,000", "4,533", "12,346"
    ]  # fmt: skip


def test_seeds_of_different_lengths_meet_on_the_steps_they_all_cover():
    """A seed with more rows (a CMAC seed stopped at its budget of steps a cycle later) is
    not cut to the shorter seed's row count: the curves meet on the env steps both cover,
    interpolated between rows."""
    short = seed([0, 500, 1000], [100, 200, 300], [1, 2, 3])
    long = seed([0, 250, 500, 750, 1000], [50, 100, 150, 200, 250], [1, 2, 4, 8, 16])
    x, y = on_grid([short, long], "env_steps", "successes")
    np.testing.assert_allclose(x, [100, 137.5, 175, 212.5, 250])
    np.testing.assert_allclose(y[0], [0, 187.5, 375, 562.5, 750])
    np.testing.assert_allclose(y[1], [250, 437.5, 625, 812.5, 1000])
    x, _ = on_grid([short, long], "wall", "successes")  # a log axis: evenly spaced on it
    np.testing.assert_allclose(x, np.geomspace(1, 3, 5))
    x, y = on_grid([short], "env_steps", "successes")  # one seed: its own rows
    np.testing.assert_array_equal(x, short["env_steps"])
    np.testing.assert_array_equal(y, [short["successes"]])
