"""No clean run trips a plausibility check: every scenario in lockstep, passive and NMPC,
with a margin of at least 2 on every check (the README's margins)."""

from __future__ import annotations

import pytest
from plausibility_margins import SCENARIOS, scenario_peaks

MARGIN = 2.0
CHECKS = {"wheel_accel", "wheel_spread", "motor_speed", "travel_rate", "imu_longitudinal",
          "imu_lateral", "imu_vertical", "gps_speed", "gps_position", "gps_time"}


@pytest.mark.parametrize("kind", ["passive", "nmpc"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_clean_run_has_no_implausible_frame(scenario: str, kind: str) -> None:
    peaks, implausible, frames = scenario_peaks(scenario, kind)
    assert frames > 1000 and implausible == 0, (implausible, peaks)
    # every check saw frames; the fastest-speed bound only stands in for the odometry
    # before the first wheel speeds are accepted
    assert CHECKS <= set(peaks) <= CHECKS | {"gps_speed_max"}, set(peaks)
    assert max(peaks.values()) <= 1.0 / MARGIN, peaks
