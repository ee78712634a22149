"""fso_ros.topology: the one table of nodes and topics, checked against what the nodes and the launcher do."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from fso_ros import topology

NODES_DIR = Path(__file__).resolve().parent.parent / "fso_ros" / "nodes"


def _legacy_expected(mode: str, lossy: bool, recorder: bool) -> dict[str, tuple[int, int]]:
    """The launcher's hand-written table before the topology module (kept here as the reference)."""
    rec = 1 if recorder else 0
    lockstep = mode == "lockstep"
    planned = 4 + rec
    expected = {
        "fso/beam_position": (1, 1 + rec), "fso/aperture_position": (1, 1 + rec), "fso/pointing_error": (1, rec),
        "fso/irradiance": (1, rec), "fso/feedback/beam_position": (1, 1 + rec),
        "fso/feedback/aperture_position": (1, 1 + rec), "fso/control": (1, (2 if lockstep else 1) + rec),
        "fso/sync": (1 + planned, planned),
    }
    if lossy and lockstep:
        expected["fso/feedback/delivered"] = (1, 1 + rec)
    if not lockstep:
        expected["fso/feedback/sample_slot"] = (1, 1 + rec)
    return {"/" + k: v for k, v in expected.items()}


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("lossy", [False, True])
@pytest.mark.parametrize("recorder", [False, True])
def test_expected_endpoints_follow_from_the_node_table(mode: str, lossy: bool, recorder: bool) -> None:
    nodes = topology.LOOP_NODES + ((topology.RECORDER,) if recorder else ())
    assert topology.expected_endpoints(mode, lossy, nodes) == _legacy_expected(mode, lossy, recorder)


def test_tables_are_consistent() -> None:
    assert set(topology.TOPIC_SUFFIXES) == set(topology.TOPICS)
    assert all(topology.TOPIC_SUFFIXES[k] == "/" + t for k, t in topology.TOPICS.items())
    assert set(topology.NODE_TOPICS) == set(topology.NODE_NAMES)
    for node, (pubs, lock, rt) in topology.NODE_TOPICS.items():
        assert set(pubs) | set(lock) | set(rt) <= set(topology.TOPICS), node
    # every data topic has exactly one publisher among the loop nodes, and the recorder hears them all
    for key in topology.TOPICS:
        assert sum(key in topology.NODE_TOPICS[n][0] for n in topology.LOOP_NODES) == 1, key
    assert set(topology.node_subscriptions(topology.RECORDER, "realtime")) == set(topology.TOPICS)


def test_the_other_modules_use_the_table() -> None:
    from fso_ros import analysis, config, launch

    assert analysis.TOPIC_SUFFIXES is topology.TOPIC_SUFFIXES
    assert config.NODE_NAMES == topology.NODE_NAMES
    assert launch.NODE_EXECUTABLES == topology.LOOP_NODES and launch.RECORDER == topology.RECORDER
    assert launch.MONITOR_NODE == topology.MONITOR_NODE


def _calls(node_module: Path) -> tuple[str | None, set[str], set[str]]:
    """(node name, keys passed to self.publisher, keys passed to self.subscribe) read from the source."""
    tree = ast.parse(node_module.read_text(encoding="utf-8"))
    name = None
    pubs: set[str] = set()
    subs: set[str] = set()
    for call in ast.walk(tree):
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute) and call.args):
            continue
        arg = call.args[0]
        literal = arg.value if isinstance(arg, ast.Constant) and isinstance(arg.value, str) else None
        if call.func.attr == "__init__" and literal:
            name = literal  # super().__init__("node_name")
        elif call.func.attr == "publisher" and literal:
            pubs.add(literal)
        elif call.func.attr == "publisher" and isinstance(arg, ast.Name):
            # for key in (...): self.publisher(key)
            for loop in ast.walk(tree):
                if isinstance(loop, ast.For) and isinstance(loop.target, ast.Name) and loop.target.id == arg.id \
                        and isinstance(loop.iter, ast.Tuple):
                    pubs |= {e.value for e in loop.iter.elts if isinstance(e, ast.Constant)}
        elif call.func.attr == "subscribe" and literal:
            subs.add(literal)
    return name, pubs, subs


@pytest.mark.parametrize("node", topology.LOOP_NODES)
def test_each_node_publishes_and_subscribes_what_the_table_says(node: str) -> None:
    name, pubs, subs = _calls(NODES_DIR / f"{node}.py")
    assert name == node
    table_pubs, lock, rt = topology.NODE_TOPICS[node]
    assert pubs == set(table_pubs)
    assert subs == set(lock) | set(rt)
