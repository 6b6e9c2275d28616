"""bench bake --scale's cases and growth table (no bpy: the bakes themselves run in evaluation/bench_scale.py)."""

from __future__ import annotations

import pytest

from evaluation import bench_scale


def test_cases_parse_and_bad_ones_are_refused():
    assert bench_scale.parse_case("3@4096") == {"case": "3@4096", "levels": 3, "size": 4096, "tiles": 1,
                                                "maps": bench_scale.MAPS}
    assert bench_scale.parse_case("2@2048x4")["tiles"] == 4
    assert bench_scale.parse_case("3@8192:normals")["maps"] == ("normals",)
    for bad in ("4@1024", "3@9000", "3@", "x@1024", "3@1024x3"):
        with pytest.raises(ValueError):
            bench_scale.parse_case(bad)


def test_growth_rows_divide_by_millions_and_skip_failures():
    rows = [{"case": "a", "triangles": 2_000_000, "texels": 4_000_000, "total": 10.0},
            {"case": "b", "error": "boom"}]
    assert bench_scale.growth_rows(rows) == [("a", 2_000_000, 4.0, 10.0, 5.0, 2.5)]


def test_repeated_cases_run_in_rounds_and_give_the_median_run(monkeypatch, capsys):
    """--repeats: every case once a round (A B A B A B, so a drifting machine moves both alike), the row
    the median run by whole-bake time with every run's total, the range printed; a case that fails is
    not run again and keeps its error.  Fails with the runs of a case taken back to back, or with the
    first or the fastest run taken instead of the median."""
    import json
    import subprocess

    totals = {"0@1024": iter([3.0, 1.0, 2.0]), "1@1024": iter([5.0, 9.0, 7.0])}
    calls = []

    def fake_run(cmd, **kwargs):
        case = cmd[cmd.index("--one") + 1]
        calls.append(case)
        if case == "2@2048":
            return subprocess.CompletedProcess(cmd, 1, "", "MemoryError: boom")
        total = next(totals[case])
        row = {**bench_scale.parse_case(case), "maps": ["curvature"], "triangles": 1000, "texels": 1 << 20,
               "seconds": {"curvature": total / 2}, "total": total, "longest_step": 0.1, "peak_mb": 1.0,
               "peak_exact": True}
        return subprocess.CompletedProcess(cmd, 0, json.dumps(row) + "\n", "")

    monkeypatch.setattr(bench_scale.subprocess, "run", fake_run)
    cases = [bench_scale.parse_case(c) for c in ("0@1024", "1@1024", "2@2048")]
    rows = bench_scale.run_cases(cases, repeats=3)
    assert calls == ["0@1024", "1@1024", "2@2048", "0@1024", "1@1024", "0@1024", "1@1024"]
    assert [r.get("total") for r in rows[:2]] == [2.0, 7.0]
    assert rows[0]["runs"] == [3.0, 1.0, 2.0] and rows[0]["seconds"] == {"curvature": 1.0}
    assert "boom" in rows[2]["error"]
    capsys.readouterr()
    bench_scale.print_tables(rows)
    printed = capsys.readouterr().out
    assert "| 2.00 (1.00–3.00) |" in printed and "3 runs a case" in printed, printed
