"""The multi-HV benchmark's tables (benchmarks/multi_hv.py), from rows built by hand."""

from __future__ import annotations

from benchmarks.multi_hv import markdown


def _row(n: int, seed: int, sweep: list[tuple[float, float, int, bool, int]] | None) -> dict:
    deadline = {
        "cost": 10.0 * (seed + 1),
        "collision": False,
        "fallbacks": 0,
        "deadline_cuts": 4,
        "cycles": 100,
        "median_ms": 2.0 + seed,
        "p95_ms": 9.0,
        "max_ms": 11.0,
    }
    inf = {"cycles": 5, "scenarios_max": 8, "solves_median": 3, "median_ms": 7.0, "max_ms": 9.0}
    row = {"n_humans": n, "seed": seed, "deadline": deadline, "inf": inf}
    if sweep is not None:
        row["sweep"] = [
            {
                "deadline_ms": d,
                "cost": c,
                "deadline_cuts": cuts,
                "collision": hit,
                "fallbacks": fb,
                "cycles": 100,
            }
            for d, c, cuts, hit, fb in sweep
        ]
    return row


def test_the_scaling_table_averages_seeds_and_the_sweep_lists_every_deadline() -> None:
    rows = [
        _row(3, 0, [(70.0, 18.34, 30, False, 0), (130.0, 27.36, 19, True, 2)]),
        _row(3, 1, [(70.0, 398.8, 40, False, 1), (130.0, 65.2, 20, False, 0)]),
    ]
    text = markdown(rows).splitlines()
    # one line per N: the mean cost of its seeds, cut cycles summed, medians' median
    assert "| 3 | 15.00 | 0 | 0 | 8 / 200 | 2.5 / 9 / 11 | 7 / 9, 3 |" in text
    header = next(line for line in text if line.startswith("| HVs | seed |"))
    assert "cost at 70 ms (cut cycles)" in header and "cost at 130 ms (cut cycles)" in header
    assert "| 3 | 0 | 18.3 (30) | 27.4 (19) | 1 | 2 |" in text
    assert "| 3 | 1 | 398.8 (40) | 65.2 (20) | 0 | 1 |" in text


def test_without_a_sweep_there_is_one_table() -> None:
    text = markdown([_row(2, 0, None)])
    assert "cost at" not in text and text.count("| HVs |") == 1
