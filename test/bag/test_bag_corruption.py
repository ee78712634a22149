"""Corrupted bags: read_bag returns the original data or raises BagError, nothing else."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import pytest
from bag_helpers import assert_matches
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fso_ros.bag import bag_info, read_bag
from fso_ros.errors import BagError

SETTINGS = settings(
    max_examples=50,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _check(bag: Path, expected) -> None:
    """read_bag/bag_info either fail with a one-line BagError or return the original data."""
    started = time.monotonic()
    try:
        data = read_bag(bag)
    except BagError as exc:
        assert "\n" not in str(exc)
    else:
        assert_matches(data.topics, expected)
        entries = data.metadata["topics_with_message_count"]
        counts = {t["topic_metadata"]["name"]: t["message_count"] for t in entries}
        assert counts == {name: len(t) for name, t in data.topics.items()}
    try:
        bag_info(bag)
    except BagError as exc:
        assert "\n" not in str(exc)
    assert time.monotonic() - started < 2.0


def _mutated_copy(source: Path, tmp: str) -> tuple[Path, Path]:
    bag = Path(tmp) / "b"
    shutil.copytree(source, bag)
    return bag, bag / "small_0.mcap"


@SETTINGS
@given(data=st.data())
def test_flipped_bytes(small_bag, data: st.DataObject) -> None:
    size = (small_bag.directory / "small_0.mcap").stat().st_size
    flips = data.draw(
        st.lists(st.tuples(st.integers(0, size - 1), st.integers(1, 255)), min_size=1, max_size=4)
    )
    with tempfile.TemporaryDirectory() as tmp:
        bag, path = _mutated_copy(small_bag.directory, tmp)
        raw = bytearray(path.read_bytes())
        for offset, mask in flips:
            raw[offset] ^= mask
        path.write_bytes(bytes(raw))
        _check(bag, small_bag.expected)


@SETTINGS
@given(data=st.data())
def test_overwritten_spans(small_bag, data: st.DataObject) -> None:
    size = (small_bag.directory / "small_0.mcap").stat().st_size
    # bias towards the summary and footer, where a bad offset could mislead a reader
    offset = data.draw(st.one_of(st.integers(0, size - 1), st.integers(max(0, size - 2_000), size - 1)))
    junk = data.draw(st.binary(min_size=1, max_size=64))
    with tempfile.TemporaryDirectory() as tmp:
        bag, path = _mutated_copy(small_bag.directory, tmp)
        raw = bytearray(path.read_bytes())
        raw[offset : offset + len(junk)] = junk[: size - offset]
        path.write_bytes(bytes(raw))
        _check(bag, small_bag.expected)


@SETTINGS
@given(data=st.data())
@example(data=None)
def test_truncated_or_extended(small_bag, data: st.DataObject | None) -> None:
    size = (small_bag.directory / "small_0.mcap").stat().st_size
    if data is None:  # explicit case: nothing but the magic
        cut, tail = 8, b""
    else:
        cut = data.draw(st.integers(0, size - 1))
        tail = data.draw(st.binary(max_size=64))
    with tempfile.TemporaryDirectory() as tmp:
        bag, path = _mutated_copy(small_bag.directory, tmp)
        path.write_bytes(path.read_bytes()[:cut] + tail)
        with pytest.raises(BagError):
            read_bag(bag)
        _check(bag, small_bag.expected)


@SETTINGS
@given(data=st.data())
def test_edited_metadata(small_bag, data: st.DataObject) -> None:
    text = (small_bag.directory / "metadata.yaml").read_text()
    lines = text.splitlines(keepends=True)
    kind = data.draw(st.sampled_from(["char", "line", "digit", "swap"]))
    if kind == "char":
        pos = data.draw(st.integers(0, len(text) - 1))
        char = data.draw(st.characters(codec="utf-8", exclude_categories=["Cs"]))
        edited = text[:pos] + char + text[pos + 1 :]
    elif kind == "line":
        idx = data.draw(st.integers(0, len(lines) - 1))
        edited = "".join(lines[:idx] + lines[idx + 1 :])
    elif kind == "digit":
        digits = [i for i, c in enumerate(text) if c.isdigit()]
        pos = data.draw(st.sampled_from(digits))
        new = data.draw(st.sampled_from("0123456789").filter(lambda d: d != text[pos]))
        edited = text[:pos] + new + text[pos + 1 :]
    else:
        i = data.draw(st.integers(0, len(lines) - 1))
        j = data.draw(st.integers(0, len(lines) - 1))
        swapped = list(lines)
        swapped[i], swapped[j] = swapped[j], swapped[i]
        edited = "".join(swapped)
    with tempfile.TemporaryDirectory() as tmp:
        bag, _path = _mutated_copy(small_bag.directory, tmp)
        (bag / "metadata.yaml").write_text(edited, encoding="utf-8")
        _check(bag, small_bag.expected)


def test_binary_garbage_metadata(small_bag, tmp_path: Path) -> None:
    bag = tmp_path / "b"
    shutil.copytree(small_bag.directory, bag)
    (bag / "metadata.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(BagError, match="UTF-8"):
        read_bag(bag)
