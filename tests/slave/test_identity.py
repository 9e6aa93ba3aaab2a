"""Who may command: the key's id, the liveliness token, the seq, the slots, a twin.

These hold with or without TLS (the insecure profile on loopback included): the payloads
arrive through the slave's own Zenoh callback entry point, as encoded bytes.
"""

from __future__ import annotations

from flexbridge.common.messages import ServoJv
from flexbridge.common.states import Command
from flexbridge.slave.inbox import MAX_MASTERS
from tests.slave.rig import Rig

OPEN = (0.0, 0.0, 0.001, 0.0)


def test_a_payload_that_claims_another_master_than_its_key_is_refused() -> None:
    rig = Rig()
    rig.enable()
    rig.alive("m2")
    before = rig.counter("commands_applied")
    rig.send(OPEN, master="m1", key_id="m2")  # m2's key, m1's name
    rig.send(OPEN, master="m2", key_id="m1")  # m1's key, m2's name
    bare = ServoJv(seq=10**6, stamp_mono=rig.clock.t, master="m1", velocity=OPEN, deadman=True)
    rig.slave.inbox.on_servo_jv(None, bare.encode())  # a key with no id in it
    assert rig.counter("rejected_identity") == 3
    rig.streaming = False
    rig.tick()
    assert rig.counter("commands_applied") == before
    assert rig.travel("gripper") == 0.0


def test_a_master_without_a_liveliness_token_holds_no_slot() -> None:
    rig = Rig()
    rig.connect()
    for i in range(MAX_MASTERS + 8):
        rig.send(master=f"ghost{i}")
    assert rig.counter("rejected_no_token") == MAX_MASTERS + 8
    assert rig.counter("rejected_too_many_masters") == 0
    assert rig.command(Command.ENABLE).accepted  # the real master was never crowded out


def test_the_slots_are_freed_when_the_tokens_go() -> None:
    rig = Rig()
    rig.connect()  # m1 holds one slot
    for i in range(MAX_MASTERS - 1):
        rig.alive(f"flood{i}")
        rig.send(master=f"flood{i}")
    rig.alive("late")
    rig.send(master="late")
    assert rig.counter("rejected_too_many_masters") == 1
    for i in range(MAX_MASTERS - 1):
        rig.alive(f"flood{i}", present=False)
    rig.send(master="late")
    assert rig.counter("rejected_too_many_masters") == 1  # a slot was free again
    assert rig.command(Command.ENABLE).accepted


def test_a_seq_far_ahead_of_the_masters_own_stamps_is_refused_and_locks_no_one_out() -> None:
    """The 2^63 trick: a forged seq once locked the real master out as 'stale'."""
    rig = Rig()
    rig.enable()
    rig.send(OPEN, seq=2**63)
    assert rig.counter("rejected_seq_jump") == 1
    rig.velocity = OPEN
    applied = rig.counter("commands_applied")
    rig.run(0.3)  # the real master goes on with its own seq
    assert rig.counter("rejected_stale_seq") == 0
    assert rig.counter("commands_applied") > applied + 20
    assert rig.travel("gripper") > 0.1
    assert rig.state == "TELEOP"


def test_a_real_gap_in_the_stream_is_not_a_jump() -> None:
    rig = Rig()
    rig.connect()
    rig.streaming = False
    rig.run(3.0)  # the link was down for 3 s; the master kept counting at 100 Hz
    rig.send(seq=rig.seq + 300)
    assert rig.counter("rejected_seq_jump") == 0


def test_a_twin_slave_faults_with_a_named_cause_and_stops_the_motors() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = OPEN
    rig.run(0.2)
    rig.slave.inbox.on_twin("flexbridge/lap1/alive/slave/0123abcd")
    rig.tick()
    assert rig.fault == "twin_slave"
    assert "0123abcd" in rig.slave.supervisor.machine.fault_detail
    assert rig.counter("twin_slaves") == 1
    rig.run(0.1)
    assert rig.speeds() == [0] * 6


def test_a_stale_command_from_a_master_that_left_is_not_applied() -> None:
    rig = Rig()
    rig.connect()
    rig.alive(present=False)
    msg = ServoJv(seq=10**6, stamp_mono=rig.clock.t, master="m1", velocity=OPEN, deadman=True)
    rig.slave.inbox.on_servo_jv("m1", msg.encode())
    assert rig.counter("rejected_no_token") == 1
    assert not rig.command(Command.ENABLE).accepted
