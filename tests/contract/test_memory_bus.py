"""The in-memory lockstep bus: same codec as the wire, deterministic delay and loss, counted
rejections, queues and liveliness."""

from __future__ import annotations

import numpy as np
import pytest
from contract_helpers import FLEET, H, N, same

from contract import keys
from contract.bus import Fault, MemoryHub
from contract.messages import Command, CommandMode, Plan
from contract.wire import Decoder, Reason, encode


def _decoder() -> Decoder:
    return Decoder(FLEET, N, H)


def _plan(robot: int, k: int) -> Plan:
    rng = np.random.default_rng(k)
    return Plan(robot, k, rng.normal(size=(H + 1, 4)), rng.normal(size=(H, 2)))


def _cmd(robot: int, k: int) -> Command:
    return Command(robot, k, CommandMode.FORCE, np.array([k, -k], float), np.zeros(2))


def test_messages_arrive_decoded_from_bytes_with_per_key_sequence_numbers() -> None:
    hub = MemoryHub()
    a, b = hub.connect(_decoder()), hub.connect(_decoder())
    sub = b.subscribe(keys.plan(FLEET, "*"))
    sent = [_plan(0, 0), _plan(0, 1), _plan(1, 1)]
    a.publish(keys.plan(FLEET, "r1"), sent[0])
    a.publish(keys.plan(FLEET, "r1"), sent[1])
    a.publish(keys.plan(FLEET, "r2"), sent[2])
    got = sub.take()
    assert [r.key for r in got] == [keys.plan(FLEET, "r1")] * 2 + [keys.plan(FLEET, "r2")]
    assert [r.seq for r in got] == [0, 1, 0]
    assert all(same(r.msg, m) for r, m in zip(got, sent, strict=True))
    assert not got[0].msg.states.flags.writeable  # a view of received bytes, not the sender's array
    assert (a.stats.published, b.stats.accepted, b.stats.dropped) == (3, 3, 0)


def test_a_delayed_key_arrives_exactly_delay_steps_later_and_others_at_once() -> None:
    delay = 3
    hub = MemoryHub(ts_s=0.2, faults=[Fault(keys.cmd(FLEET, "r2"), delay_steps=delay)])
    a, b = hub.connect(_decoder()), hub.connect(_decoder())
    slow, fast = b.subscribe(keys.cmd(FLEET, "r2")), b.subscribe(keys.cmd(FLEET, "r1"))
    for k in range(8):
        hub.set_step(k)
        a.publish(keys.cmd(FLEET, "r1"), _cmd(0, k))
        a.publish(keys.cmd(FLEET, "r2"), _cmd(1, k))
        assert [r.msg.k for r in fast.take()] == [k]
        got = slow.take()
        assert [r.msg.k for r in got] == ([k - delay] if k >= delay else [])
        assert all(r.recv_time_s == pytest.approx(0.2 * k) for r in got)
        assert all(r.send_time_s == pytest.approx(0.2 * (k - delay)) for r in got)
    assert hub.in_flight() == delay


def test_losses_follow_the_seeded_draws_in_publish_order() -> None:
    seed, loss, count = 7, 0.3, 200
    expected = np.flatnonzero(np.random.default_rng(seed).random(count) >= loss)
    for _ in range(2):  # the same seed gives the same run
        hub = MemoryHub(seed=seed, faults=[Fault(keys.plan(FLEET, "*"), loss=loss)])
        a, b = hub.connect(_decoder()), hub.connect(_decoder())
        sub, cmds = b.subscribe(keys.plan(FLEET, "r1"), depth=count), b.subscribe(keys.cmd(FLEET, "r1"))
        for k in range(count):
            a.publish(keys.plan(FLEET, "r1"), _plan(0, k))
            a.publish(keys.cmd(FLEET, "r1"), _cmd(0, k))  # no fault here: draws no random number
            assert len(cmds.take()) == 1
        assert [r.msg.k for r in sub.take()] == expected.tolist()
        assert a.stats.lost == hub.lost == count - expected.size


def test_bad_messages_are_dropped_and_counted_by_reason_never_raised() -> None:
    hub = MemoryHub()
    a, b = hub.connect(_decoder()), hub.connect(_decoder())
    sub = b.subscribe(keys.plan(FLEET, "r1"))
    key = keys.plan(FLEET, "r1")
    a.publish_raw(key, b"not a message")
    a.publish_raw(key, encode(_plan(0, 0), fleet="other", seq=0, send_time_s=0.0))
    long_plan = Plan(0, 0, np.zeros((H + 2, 4)), np.zeros((H + 1, 2)))
    a.publish_raw(key, encode(long_plan, fleet=FLEET, seq=0, send_time_s=0.0))
    a.publish(key, _plan(0, 5))
    got = sub.take()
    assert [r.msg.k for r in got] == [5]
    assert b.stats.rejected == {Reason.TOO_SHORT: 1, Reason.WRONG_FLEET: 1, Reason.BAD_SIZE: 1}
    assert b.stats.dropped == 3 and b.stats.accepted == 1


def test_a_full_queue_drops_its_oldest_and_counts_it_while_latest_only_just_keeps_the_newest() -> None:
    hub = MemoryHub()
    a, b = hub.connect(_decoder()), hub.connect(_decoder())
    queue = b.subscribe(keys.cmd(FLEET, "r1"), depth=3)
    latest = b.subscribe(keys.cmd(FLEET, "r1"), latest_only=True)
    for k in range(5):
        a.publish(keys.cmd(FLEET, "r1"), _cmd(0, k))
    assert [r.msg.k for r in queue.take()] == [2, 3, 4]
    newest = latest.latest()
    assert newest is not None and newest.msg.k == 4
    assert b.stats.overflow == 2
    assert latest.latest() is None


def test_wait_never_blocks_in_lockstep() -> None:
    hub = MemoryHub()
    a, b = hub.connect(_decoder()), hub.connect(_decoder())
    sub = b.subscribe(keys.cmd(FLEET, "*"))
    assert b.wait([sub], deadline_s=1e12) is False  # nothing yet: late by definition
    a.publish(keys.cmd(FLEET, "r3"), _cmd(2, 0))
    assert b.wait([sub], deadline_s=0.0) is True


def test_liveliness_tokens_appear_and_vanish_including_when_a_participant_leaves() -> None:
    hub = MemoryHub()
    a, b, watcher = hub.connect(_decoder()), hub.connect(_decoder()), hub.connect(_decoder())
    ka, kb = keys.alive(FLEET, "agent", "r1"), keys.alive(FLEET, "agent", "r2")
    a.declare_token(ka)
    watch = watcher.watch_alive(keys.alive(FLEET, "agent", "*"))
    assert watch.pending() and watch.alive() == {ka}  # history: tokens present before the watch
    token_b = b.declare_token(kb)
    assert watcher.wait([watch], 0.0) and watch.alive() == {ka, kb}
    assert not watch.pending()
    token_b.undeclare()
    assert watch.alive() == {ka}
    a.close()  # a process that goes away takes its tokens with it
    assert watch.pending() and watch.alive() == frozenset()
    sim_watch = watcher.watch_alive(keys.alive(FLEET, "sim", "*"))
    b.declare_token(kb)
    assert not sim_watch.pending()


def test_faults_refuse_impossible_settings() -> None:
    with pytest.raises(ValueError, match="delay_steps"):
        Fault("palanquin/**", delay_steps=-1)
    with pytest.raises(ValueError, match="loss"):
        Fault("palanquin/**", loss=1.5)
