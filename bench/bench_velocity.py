"""The velocity estimate against the simulated plant's true rate, joint by joint.

The slave's own sensing and drive (the control law, the motor bank, the encoders'
edge-timed rate) run on the sim bench with a simulated clock, so the plant's true shaft
speed is known at every read. Each joint steps from rest to a fraction of its full speed
(its speed limit, or what its motor reaches at the nominal supply where that is less)
and holds it; the loop's ticks come late as on a busy machine (most within 0.5 ms, one
in twenty 2-20 ms late). For each joint and speed, the table gives:

* **zeros**: samples that read exactly 0 while the joint turns at its held speed;
* **rms**: the rms error over the held speed, in % of the true rate;
* **peak**: the largest sample over the true peak (the step's overshoot included);
* **lag**: how much later than the true rate the estimate reaches 90 % of the step. A
  start from rest is seen at the second edge (the first has no edge before it to be
  timed from), so below a few counts per 10 ms the lag is about that count period plus
  the read: the encoder's own limit, shown beside it (ms per count).

The simulated encoder's edges are evenly spaced, so those figures are the method's own
error; the last three columns repeat the edge-timed estimate on an encoder whose edges
are not (:data:`UNEVEN`), which is what the span of a whole quadrature cycle is for.
Beside it, the baseline of the same run: the one-tick finite difference of the counts
(what the slave reported before), from the same reads. Three rounds with different
lateness draws; each figure is the median of the rounds with the spread (min-max).

Usage: ``python -m bench.bench_velocity``.
"""

from __future__ import annotations

import dataclasses
import math
import random
import statistics
import sys
from collections.abc import Callable
from dataclasses import dataclass

from bench._timing import spread, table, verdict
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.control import tendon_slopes
from flexbridge.slave.counters import Counters
from flexbridge.slave.drive import Drive
from flexbridge.slave.estimate import joint_velocities
from flexbridge.slave.motors import MotorBank
from flexbridge.slave.sensing import Sensing
from flexbridge.slave.sim.bench import SimBench

JOINTS = ("bend", "head", "gripper", "rod")
FRACTIONS = (0.01, 0.02, 0.05, 0.10, 0.20, 0.50, 1.00)
ROUNDS = 3
SETTLE_S = 0.25
"""After the step, the true rate is within 1 % of the held speed (ramp and motor lag)."""


class Clock:
    """Simulated seconds."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def full_speed(joint: int, cfg: SlaveConfig) -> float:
    """The joint's full speed: its limit, or what its motor reaches where that is less."""
    lim = cfg.limits
    limit = (lim.bend_max_speed, lim.head_max_speed, lim.slider_max_speed, lim.rod_max_speed)
    role = ("flexion", "head", "gripper", "rod")[joint]
    m = getattr(cfg.motors, role)
    t = m.transmission
    top = m.free_speed_rps / t.gear_ratio * t.units_per_output_rev * 0.9  # mm/s or deg/s
    top_joint = (
        math.inf,  # bend: the tendon's slope varies with the bend; its limit is reachable
        math.radians(top),
        top / 1000.0,
        math.radians(top),
    )[joint]
    return min(limit[joint], top_joint)


@dataclass
class Run:
    """One step's samples: (t, true rate, estimate, one-tick difference) from the step."""

    samples: list[tuple[float, float, float, float]]
    target: float


UNEVEN = (0.0, 0.15, 0.0, -0.15)
"""An encoder whose B edges lie 0.15 count off even spacing (A and B 76.5 degrees apart, not
90): an assumption about a real Romi encoder, not a measurement of one."""


def step_run(
    joint: int,
    fraction: float,
    late: Callable[[], float],
    edge_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
) -> Run:
    """Step ``joint`` from rest to ``fraction`` of its full speed; sample every read."""
    cfg = SlaveConfig()
    clock = Clock()
    bench = SimBench(cfg, clock=clock)
    for c in bench.plant.channels.values():
        c.model = dataclasses.replace(c.model, edge_error=edge_error)
        c.counts = c.model.count_at(c.encoder_revs * c.model.counts_per_rev)
    bank = MotorBank(bench, cfg)
    bank.configure()
    sensing = Sensing(cfg, bank, bench, clock)
    sensing.prime()
    drive = Drive(cfg, bank, Counters())
    target = fraction * full_speed(joint, cfg)
    velocity = tuple(target if j == joint else 0.0 for j in range(4))
    period = 1.0 / cfg.loop.rate_hz
    travel = (math.radians(80), math.radians(170), 0.004, math.radians(170))[joint]
    hold_s = min(4.0, max(1.0, 40 * _count_period(joint, target, cfg)), travel / target - SETTLE_S)
    channels = bench.plant.channels
    samples = []
    start = clock.t
    previous = None
    tick = start
    while clock.t - start < SETTLE_S + hold_s:
        tick += period
        clock.t = tick + late()
        sensing.sense(check=False)
        est = sensing.est
        assert est is not None
        truth_rps = {
            r: getattr(cfg.motors, r).transmission.direction * c.speed_rps
            for r, c in channels.items()
        }
        q1 = est.position[0]
        truth = joint_velocities(truth_rps, cfg.motors, q1, cfg.bending.geometry)[joint]
        estimate = joint_velocities(sensing.rps, cfg.motors, q1, cfg.bending.geometry)[joint]
        naive = 0.0
        read = sensing.read_t
        counts = dict(sensing.counts)
        if previous is not None:
            (p_counts, p_read) = previous
            dt = read.since(p_read)
            naive_rps = {
                r: m.transmission.direction
                * (counts[r] - p_counts[r])
                / m.transmission.counts_per_motor_rev
                / dt
                for r, m in bank.motors.items()
            }
            naive = joint_velocities(naive_rps, cfg.motors, q1, cfg.bending.geometry)[joint]
        previous = (counts, read)
        samples.append((clock.t - start, truth, estimate, naive))
        drive.step(clock.t, velocity, est, sensing.rps, 1.0)  # type: ignore[arg-type]
    return Run(samples, target)


def _count_period(joint: int, speed: float, cfg: SlaveConfig) -> float:
    """Seconds per encoder count at ``speed`` of ``joint`` (the bend through its slope at 0)."""
    role = ("flexion", "head", "gripper", "rod")[joint]
    t = getattr(cfg.motors, role).transmission
    per_count = t.units_per_output_rev / (t.counts_per_motor_rev * t.gear_ratio)
    slope, _ = tendon_slopes(0.0, cfg.bending.geometry)
    rate = (
        speed * slope,  # bend: mm of flexion tendon per rad of bend, near straight
        math.degrees(speed),
        speed * 1000.0,
        math.degrees(speed),
    )[joint]
    return float(per_count / rate)


@dataclass(frozen=True)
class Figures:
    """One method's figures over one run."""

    zeros: float
    rms_pct: float
    peak_x: float
    lag_ms: float


def figures(run: Run, column: int) -> Figures:
    """The figures of the estimate in ``column`` (2: edge-timed, 3: one-tick difference)."""
    held = [s for s in run.samples if s[0] >= SETTLE_S]
    truth_mean = statistics.fmean(abs(s[1]) for s in held)
    zeros = sum(1 for s in held if s[column] == 0.0) / len(held)
    rms = math.sqrt(statistics.fmean((s[column] - s[1]) ** 2 for s in held)) / truth_mean
    peak = max(abs(s[column]) for s in run.samples) / max(abs(s[1]) for s in run.samples)
    final = statistics.fmean(s[1] for s in held)

    # the true rate's crossing, interpolated between reads; the estimate's, as reported
    i = next(i for i, s in enumerate(run.samples) if s[1] / final >= 0.9)
    (t0, v0, *_), (t1, v1, *_) = run.samples[max(0, i - 1)], run.samples[i]
    truth_t90 = t1 if v1 == v0 else t0 + (0.9 * final - v0) / (v1 - v0) * (t1 - t0)
    est_t90 = next((s[0] for s in run.samples if s[column] / final >= 0.9), math.inf)
    return Figures(zeros, rms * 100.0, peak, (est_t90 - truth_t90) * 1000.0)


def lateness(seed: int) -> Callable[[], float]:
    """A busy machine's tick lateness: most within 0.5 ms, one in twenty 2-20 ms."""
    rng = random.Random(seed)

    def draw() -> float:
        return rng.uniform(0.002, 0.020) if rng.random() < 0.05 else rng.uniform(0.0, 0.0005)

    return draw


Measured = tuple[Figures, Figures, Figures]
"""Edge-timed, one-tick difference, edge-timed on the uneven encoder."""


def measure(rounds: int = ROUNDS) -> dict[tuple[str, float], list[Measured]]:
    """Every joint and speed, ``rounds`` times, interleaved round by round."""
    out: dict[tuple[str, float], list[Measured]] = {}
    for r in range(rounds):
        for j, name in enumerate(JOINTS):
            for f in FRACTIONS:
                seed = 1000 * r + 10 * j + round(f * 100)
                run = step_run(j, f, lateness(seed))
                uneven = step_run(j, f, lateness(seed), UNEVEN)
                out.setdefault((name, f), []).append(
                    (figures(run, 2), figures(run, 3), figures(uneven, 2))
                )
    return out


def run() -> str:
    """The table for ``make bench``."""
    results = measure()
    cfg = SlaveConfig()
    rows = []
    for (name, f), figs in results.items():
        new = [a for a, _, _ in figs]
        old = [b for _, b, _ in figs]
        uneven = [c for _, _, c in figs]
        period = _count_period(JOINTS.index(name), f * full_speed(JOINTS.index(name), cfg), cfg)
        rows.append(
            [
                name,
                f"{f:.0%}",
                f"{period * 1000:.1f}",
                spread([x.zeros * 100 for x in new], ".0f"),
                spread([x.zeros * 100 for x in old], ".0f"),
                spread([x.rms_pct for x in new], ".1f"),
                spread([x.rms_pct for x in old], ".0f"),
                spread([x.peak_x for x in new], ".2f"),
                spread([x.peak_x for x in old], ".2f"),
                spread([x.lag_ms for x in new], ".1f"),
                spread([x.zeros * 100 for x in uneven], ".0f"),
                spread([x.rms_pct for x in uneven], ".1f"),
                spread([x.peak_x for x in uneven], ".2f"),
            ]
        )
    every = [(name, f, x) for (name, f), figs in results.items() for x, _, _ in figs]
    zeros = [x.zeros for *_, x in every]
    verdict("no zero sample while a joint moves", max(zeros) == 0, f"worst {max(zeros):.0%}")
    above = [x.rms_pct for _, f, x in every if f > 0.05]
    verdict(
        "rms <= 3 % of the rate above 5 % of full speed",
        max(above) <= 3.0,
        f"worst {max(above):.1f} %",
    )
    peaks = [x.peak_x for *_, x in every]
    verdict("no sample over 1.2x the true peak", max(peaks) <= 1.2, f"worst {max(peaks):.2f}x")
    lags = [(x.lag_ms, name, f) for name, f, x in every]
    worst = max(lags)
    verdict(
        "lag to 90 % of a step <= 20 ms",
        worst[0] <= 20.0,
        f"worst {worst[0]:.0f} ms ({worst[1]} at {worst[2]:.0%}: one count takes longer)",
    )
    headers = [
        "joint",
        "speed",
        "ms per count",
        "zeros %",
        "zeros % (1-tick)",
        "rms % of rate",
        "rms % (1-tick)",
        "peak / true",
        "peak (1-tick)",
        "lag to 90 % (ms)",
        "zeros % (uneven)",
        "rms % (uneven)",
        "peak (uneven)",
    ]
    return (
        "### Velocity estimate against the plant's true rate\n\n"
        "Edge-timed rate (the slave's) beside the one-tick count difference (the baseline), "
        f"same reads; ticks late as on a busy machine; median of {ROUNDS} rounds (min-max).\n\n"
        + table(headers, rows)
    )


if __name__ == "__main__":
    print(run())
    sys.exit(0)
