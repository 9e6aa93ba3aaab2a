"""The simulated plant: duty -> speed -> encoder counts -> travel, with hard stops."""

from __future__ import annotations

import math

import pytest

from flexbridge.common.kinematics.transmission import Transmission
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.driver import BoardSetup, Motoron
from flexbridge.slave.sim.bus import SimI2CBus
from flexbridge.slave.sim.motoron import MotoronEmulator
from flexbridge.slave.sim.plant import Channel, MotorModel, Plant


class Rig:
    def __init__(self, travel: tuple[float, float] = (0.0, 10.0)) -> None:
        self.t = 0.0
        self.board = MotoronEmulator(0x10, lambda: self.t)
        self.driver = Motoron(SimI2CBus([self.board]), 0x10)
        self.driver.configure(BoardSetup(command_timeout_ms=1000, accel=0, decel=0))
        # gripper-like: 12 counts x 120:1, 1 mm per output turn
        self.model = MotorModel(max_speed_rps=120.0, time_constant_s=0.02)
        self.channel = Channel(
            "gripper",
            self.board,
            1,
            Transmission(units_per_output_rev=1.0),
            *travel,
            model=self.model,
        )
        self.plant = Plant([self.channel])

    def run(self, seconds: float, dt: float = 0.001) -> None:
        for _ in range(round(seconds / dt)):
            self.t += dt
            self.plant.step(dt)


def test_speed_follows_duty_with_the_time_constant() -> None:
    rig = Rig()
    rig.driver.set_speed(1, 400)  # half duty -> 60 rev/s at steady state
    rig.run(0.02)  # one time constant
    assert rig.channel.speed_rps == pytest.approx(60 * (1 - math.exp(-1)), rel=0.02)
    rig.run(0.2)
    assert rig.channel.speed_rps == pytest.approx(60.0, rel=1e-3)


def test_counts_and_travel_integrate_the_speed() -> None:
    rig = Rig()
    rig.driver.set_speed(1, 800)
    rig.run(0.5)
    revs = rig.channel.revs
    assert rig.plant.counts("gripper") == math.floor(revs * 12)
    # 120 rev/s motor through 120:1 and 1 mm/turn: about 1 mm/s once up to speed
    assert rig.channel.travel == pytest.approx(0.5 - 0.02, abs=0.01)


def test_hard_stop_holds_the_joint_and_draws_stall_current() -> None:
    rig = Rig(travel=(0.0, 0.2))
    rig.driver.set_speed(1, 800)
    rig.run(0.5)  # reaches the stop after about 0.22 s
    assert rig.channel.travel == pytest.approx(0.2)
    assert rig.channel.speed_rps == 0.0
    assert rig.channel.current_a == pytest.approx(
        rig.model.stall_current_a + rig.model.no_load_current_a
    )
    assert rig.driver.current_sense_amps(1) == pytest.approx(1.7, abs=p.CURRENT_MA_PER_COUNT / 1000)
    rig.driver.set_speed(1, -800)
    rig.run(0.5)
    assert rig.channel.travel == pytest.approx(0.0)  # the other stop


def test_free_running_current_is_the_no_load_current() -> None:
    rig = Rig()
    rig.driver.set_speed(1, 800)
    rig.run(0.3)
    assert rig.channel.current_a == pytest.approx(rig.model.no_load_current_a, abs=0.01)


def test_stuck_encoder_stops_counting_while_the_joint_moves() -> None:
    rig = Rig()
    rig.driver.set_speed(1, 800)
    rig.run(0.1)
    rig.channel.stuck = True
    frozen = rig.plant.counts("gripper")
    rig.run(0.1)
    assert rig.plant.counts("gripper") == frozen
    assert rig.channel.travel > frozen / 1440


def test_board_timeout_stops_the_plant() -> None:
    rig = Rig()
    rig.driver.set_speed(1, 800)
    rig.run(1.2)  # no command for longer than the board's 1000 ms timeout
    assert rig.board.current_speed(1) == 0
    rig.run(0.2)
    assert rig.channel.speed_rps == pytest.approx(0.0, abs=0.1)


def test_low_vin_slows_the_motor() -> None:
    rig = Rig()
    rig.board.vin_volts = 6.0
    rig.driver.set_speed(1, 800)
    rig.run(0.3)
    assert rig.channel.speed_rps == pytest.approx(60.0, rel=1e-2)
