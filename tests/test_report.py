"""make report: docs/results.md and its figures come from the JSON written beside them."""

import json
import re

import pytest

from jssa.report import make_report, render


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("docs")
    make_report(out, feasibility_samples=60, workers=1, lambdas=(6.0, 8.0), grid=((3.0, 6.0), (1.0, 6.0)))
    return out


def test_the_report_writes_its_figures(report):
    results = json.loads((report / "results.json").read_text())
    for rel in results["figures"].values():
        png = report / rel
        assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
        assert f"]({rel})" in (report / "results.md").read_text()


def test_the_numbers_in_results_md_are_those_of_the_json(report):
    results = json.loads((report / "results.json").read_text())
    md = (report / "results.md").read_text()
    assert md == render(results)
    for cell in results["table_i"]:
        assert f"({cell['min_distance']:.3f}; " in md
    by = {r["algorithm"]: r for r in results["comparison"]}
    assert f"SSA {by['ssa']['min_distance']:.3f} m, active {by['ssa']['active_duration_s']:.3f} s" in md
    assert f"JSSA {by['jssa']['min_distance']:.3f} m" in md
    line = results["feasibility"]["certified_line"]
    assert f"certifies lambda2 >= {line['intercept']:.2f} + {line['slope']:.3f} lambda1" in md
    assert 0 < line["slope"] and line["intercept"] + 3.0 * line["slope"] > 1.0  # the paper's (3, 1) is not certified
    share = results["feasibility"]["violation_share"]
    for row in share:
        for v in row:
            if v is not None:
                assert f"{100 * v:.1f}%" in md


def test_the_trend_sentences_count_what_the_table_shows(report):
    results = json.loads((report / "results.json").read_text())
    md = (report / "results.md").read_text()
    m = re.search(r"Larger lambda1 gives a larger minimum distance in (\d) of (\d) rows", md)
    assert m
    rows = {}
    for c in results["table_i"]:
        rows.setdefault(c["lambda2"], []).append((c["lambda1"], c["min_distance"]))
    holds = sum(all(b[1] > a[1] for a, b in zip(sorted(r), sorted(r)[1:])) for r in rows.values())
    assert int(m.group(1)) == holds and int(m.group(2)) == len(rows)
