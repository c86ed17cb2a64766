"""The calm-air cost of cancelling ξ̂ under white velocity noise (companion.offline.bench_zoo.noise_cost), which
the zoo bench reports beside os4's calm circle: the observer fed the measured velocity reads the noise's change
as a disturbance, so ladrc's position error from velocity noise exceeds pid's by the factor the linear analysis
predicts; an observer fed the position alone does not see that noise."""
import pytest

from companion.config import load_companion
from companion.control.config import ChannelConfig
from companion.offline.bench_zoo import noise_cost, noise_cost_linear

CHANNEL = load_companion(None).controller.position_xy


def test_without_noise_the_channel_holds_zero_exactly():
    assert noise_cost(CHANNEL, 0.0, 0.0, seconds=10.0, seeds=1) == 0.0
    assert noise_cost(CHANNEL, 0.0, 0.0, compensate=False, seconds=10.0, seeds=1) == 0.0


def test_the_linear_prediction_depends_on_the_pole_placements_shape_not_on_omega_c():
    assert noise_cost_linear(CHANNEL) == pytest.approx(1.19, abs=0.01)
    fast = ChannelConfig(omega_c_rad_s=4 * CHANNEL.omega_c_rad_s, zeta=CHANNEL.zeta, pole_ratio=CHANNEL.pole_ratio)
    assert noise_cost_linear(fast) == pytest.approx(noise_cost_linear(CHANNEL), rel=1e-3)
    damped = ChannelConfig(omega_c_rad_s=CHANNEL.omega_c_rad_s, zeta=2.0, pole_ratio=CHANNEL.pole_ratio)
    assert noise_cost_linear(damped) < noise_cost_linear(CHANNEL)  # a larger k_d: (s + k_d)/k_d nearer 1


@pytest.mark.parametrize("omega_o", [20.0, 60.0])
def test_velocity_noise_costs_ladrc_what_the_analysis_predicts_at_any_observer_bandwidth(omega_o):
    ch = ChannelConfig(omega_c_rad_s=CHANNEL.omega_c_rad_s, zeta=CHANNEL.zeta, pole_ratio=CHANNEL.pole_ratio,
                       omega_o_rad_s=omega_o)
    pid = noise_cost(ch, 0.01, 0.0, compensate=False, seconds=60.0, seeds=2)
    ladrc = noise_cost(ch, 0.01, 0.0, seconds=60.0, seeds=2)
    position_fed = noise_cost(ch, 0.01, 0.0, observer_output="position", seconds=60.0, seeds=2)
    assert 1.15 < ladrc / pid < 1.35, ladrc / pid  # 1.19 continuous-time, plus the observer's finite band
    assert position_fed / pid == pytest.approx(1.0, abs=0.01)
