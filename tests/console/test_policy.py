"""What a policy sees: the slave's state as a flat observation, never a stale one."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable

import numpy as np
import pytest

from flexbridge.learning.dataset import ACTION_NAMES, CAMERA, STATE_NAMES
from flexbridge.learning.policy import (
    Observer,
    PolicyLinkError,
    Where,
    action_vector,
    observation_features,
)
from tests.processes import AS_DEPLOYED, Proc, flexbridge, wait_for


def test_the_observation_has_the_datasets_names_and_refuses_a_stale_state(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str
) -> None:
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED))
    slave.expect("INIT -> IDLE")
    observer = Observer(Where((loopback_endpoint,)), camera=True, force=True)
    observer.open(wait_s=10)
    try:
        obs = observer.observation()
        features = observation_features(camera=True, force=True)
        assert list(obs) == list(features) == [*STATE_NAMES, "jaw.force", CAMERA]
        assert all(isinstance(obs[k], float) for k in features if features[k] is float)
        assert obs[CAMERA].shape == (96, 96, 3) and obs[CAMERA].dtype == np.uint8
        assert observer.applied() == dict.fromkeys(ACTION_NAMES, 0.0)
        state = wait_for(observer.state, 5, "the operating state")
        assert state.fsm_state == "IDLE"
        slave.kill(signal.SIGSTOP)  # the slave stops reporting (a frozen process)
        try:
            time.sleep(0.8)
            with pytest.raises(PolicyLinkError, match="old"):
                observer.observation()
        finally:
            slave.kill(signal.SIGCONT)
    finally:
        observer.close()


def test_no_slave_is_a_clear_error(loopback_endpoint: str) -> None:
    observer = Observer(Where((loopback_endpoint,)))
    with pytest.raises(PolicyLinkError, match="is its slave running"):
        observer.open(wait_s=0.5)
    assert not observer.is_open


def test_an_action_is_checked_before_it_is_sent() -> None:
    ok = dict.fromkeys(ACTION_NAMES, 0.1)
    with pytest.raises(PolicyLinkError, match="q3_slider"):
        action_vector(ok)  # 0.1 m/s is beyond the slider's wire bound
    ok["q3_slider.vel"] = 0.001
    assert action_vector(ok) == (0.1, 0.1, 0.001, 0.1)
    for bad in ({}, {**ok, "q1_bend.vel": float("nan")}, {**ok, "q4_rod.vel": "fast"}):
        with pytest.raises(PolicyLinkError):
            action_vector(bad)
