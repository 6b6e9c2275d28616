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
