"""Calibration of HVAC-1Zone-v0 against the recorded EnergyPlus year."""

import json

import numpy as np
import pytest

from envs import hvac
from envs import hvac_calibrate as hc


@pytest.fixture(scope="module")
def trace():
    return hc.load_trace()


def test_recorded_trace_layout(trace):
    data = np.load(hc.TRACE)
    assert [str(v) for v in data["variables"]] == list(hvac.feature_names(1))
    assert data["random_obs"].shape == (35040, 17)
    assert trace["t_air"].shape == (35040,)
    assert hc.real_returns().shape == (10,)


def test_calibrated_building_meets_one_step_target(trace):
    stored = json.loads(hvac.CALIBRATED_1ZONE.read_text())["report"]
    _, held = hc.split_weeks(trace["t_out"].shape[0])
    err = hc.errors(hvac.building_1zone(), trace, held, 32.1)
    assert err["one_step_rmse"] < 0.5
    assert err["one_step_rmse"] == pytest.approx(stored["held_out"]["one_step_rmse"], rel=1e-3)
    assert err["one_step_rmse"] < stored["uncalibrated_held_out"]["one_step_rmse"]


def test_fit_lowers_the_loss(trace):
    train, _ = hc.split_weeks(trace["t_out"].shape[0])
    _, curve = hc.fit(trace, train, steps=4)
    assert curve[-1] < curve[0]
