"""The committed example bags (bags/) still analyse to the committed analysis output."""

from __future__ import annotations

import json

import pytest
from fso_testutil import REPO

from fso_ros.analysis import analyze_bag, compare
from fso_ros.bag import read_bag
from fso_ros.cliutil import jsonable as _jsonable


def _without_path(result: dict) -> dict:
    return {k: v for k, v in result.items() if k != "bag"}


@pytest.mark.parametrize("name", ["paper_open", "paper_closed"])
def test_fso_analyze_reproduces_the_committed_output(name: str) -> None:
    expected = json.loads((REPO / "bags" / f"{name}.analysis.json").read_text())
    result = json.loads(json.dumps(_jsonable(analyze_bag(REPO / "bags" / name))))
    assert _without_path(result) == _without_path(expected)


def test_comparison_is_reproduced_and_bags_are_complete() -> None:
    results = {n: analyze_bag(REPO / "bags" / n) for n in ("paper_open", "paper_closed")}
    expected = json.loads((REPO / "bags" / "comparison.json").read_text())
    assert json.loads(json.dumps(_jsonable(compare(results["paper_open"], results["paper_closed"])))) == expected
    for name in results:
        data = read_bag(REPO / "bags" / name)
        counts = {t: d.values.size for t, d in data.topics.items()}
        steps = counts["/fso/pointing_error"]
        assert steps == 3000
        for topic in ("/fso/beam_position", "/fso/aperture_position", "/fso/irradiance", "/fso/control",
                      "/fso/feedback/beam_position", "/fso/feedback/aperture_position"):
            assert counts[topic] == steps, topic
