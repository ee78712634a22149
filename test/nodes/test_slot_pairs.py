"""The photodetector's real-time pairing of beam and aperture positions by slot (nodes.photodetector_feedback.SlotPairs).

Reference values are the positions typed into each case: a pair must hold the two positions published in its
own slot, and every decided slot is either a pair or counted as unpaired.
"""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")
from fso_ros.nodes.photodetector_feedback import MAX_PENDING_SLOTS, SlotPairs  # noqa: E402

BEAM, APERTURE = 0, 1


def test_a_slot_waits_for_both_positions_and_pairs_only_its_own() -> None:
    pairs = SlotPairs()
    pairs.add(BEAM, 10, 1.0)
    pairs.add(BEAM, 11, 1.1)
    assert pairs.decided == -1 and pairs.take() == []  # no aperture sample yet: nothing is decided
    pairs.add(APERTURE, 10, -2.0)
    assert pairs.decided == 10
    assert pairs.take() == [(10, 1.0, -2.0)]
    assert pairs.take() == []  # slot 11 waits for its aperture sample, never pairs with slot 10's
    pairs.add(APERTURE, 11, -2.1)
    assert pairs.take() == [(11, 1.1, -2.1)] and pairs.unpaired == 0


def test_a_slot_whose_position_can_no_longer_arrive_is_skipped_and_counted() -> None:
    pairs = SlotPairs()
    for slot in (5, 6, 8):  # the channel missed slot 7 and caught up without publishing it
        pairs.add(BEAM, slot, float(slot))
    for slot in (5, 6, 7, 8):
        pairs.add(APERTURE, slot, -float(slot))
    assert pairs.take() == [(5, 5.0, -5.0), (6, 6.0, -6.0), (8, 8.0, -8.0)]
    assert pairs.unpaired == 1
    pairs.add(BEAM, 7, 7.0)  # a position of a decided slot (cannot happen in order) is ignored
    pairs.add(APERTURE, 9, -9.0)
    pairs.add(BEAM, 9, 9.0)
    assert pairs.take() == [(9, 9.0, -9.0)]


def test_slots_before_both_sources_first_samples_are_not_counted() -> None:
    pairs = SlotPairs()
    pairs.add(BEAM, 3, 3.0)
    pairs.add(BEAM, 4, 4.0)
    pairs.add(APERTURE, 4, -4.0)  # the aperture's first sample is of slot 4
    assert pairs.take() == [(4, 4.0, -4.0)] and pairs.unpaired == 0


def test_a_silent_partner_bounds_the_waiting_positions() -> None:
    pairs = SlotPairs()
    pairs.add(APERTURE, 0, 0.0)
    pairs.add(BEAM, 0, 0.0)
    assert pairs.take() == [(0, 0.0, 0.0)]
    for slot in range(1, 3 * MAX_PENDING_SLOTS):  # the aperture has stopped publishing
        pairs.add(BEAM, slot, float(slot))
        assert pairs.take() == []
    assert len(pairs.positions[BEAM]) == MAX_PENDING_SLOTS
    pairs.add(APERTURE, 3 * MAX_PENDING_SLOTS - 1, -1.0)  # it comes back: the dropped slots count as unpaired
    assert pairs.take() == [(3 * MAX_PENDING_SLOTS - 1, float(3 * MAX_PENDING_SLOTS - 1), -1.0)]
    assert pairs.unpaired == 3 * MAX_PENDING_SLOTS - 2
