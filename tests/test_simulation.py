"""The one event-aware integrator (plant/simulation.py): contact, escape, constant rates."""

import numpy as np
import pytest
from helpers import TABLE1_MASS, table1

from fpcontrol.errors import SimulationError
from fpcontrol.plant.simulation import EventIntegrator, simulate


def _kick(it, vz):
    x = it.field_cooled_state()
    x[5] = vz
    return x


def test_contact_event_stops_at_the_contact_gap():
    it = table1()
    seg = EventIntegrator(it, contact_gap=9e-3).integrate(_kick(it, -0.3), (0.0, 0.2))
    assert seg.status == "contact" and 0.0 < seg.t_event < 0.2
    assert seg.t[-1] == seg.t_event
    xf = seg.x_final
    # the event is located by root finding to round-off in time; the gap moves at 0.3 m/s
    np.testing.assert_allclose(it.gaps(xf[:3], xf[6:10]).min(), 9e-3, rtol=0, atol=1e-12)
    # before the event the gap stayed above the contact gap
    assert np.all([it.gaps(x[:3], x[6:10]).min() > 9e-3 - 1e-12 for x in seg.x])


def test_escape_event_stops_at_the_escape_distance():
    it = table1()
    seg = EventIntegrator(it).integrate(_kick(it, 1.0), (0.0, 0.2))
    assert seg.status == "escaped"
    fc, _ = it.magnet_states(it.fc_position, it.fc_quaternion)
    p, _ = it.magnet_states(seg.x_final[:3], seg.x_final[6:10])
    # default escape distance: five field-cooling gaps (5 x 10 mm); root finding to round-off
    np.testing.assert_allclose(np.linalg.norm(p - fc, axis=-1).max(), 0.05, rtol=0, atol=1e-12)


def test_a_run_inside_the_well_completes_on_the_requested_samples():
    it = table1()
    t_eval = np.linspace(0.0, 0.05, 51)
    seg = EventIntegrator(it).integrate(_kick(it, -0.01), (0.0, 0.05), t_eval=t_eval)
    assert seg.status == "completed" and seg.t_event is None
    np.testing.assert_array_equal(seg.t, t_eval)
    traj = simulate(it, _kick(it, -0.01), 0.05, sample_time=1e-3)
    # simulate is this integration: the same steps, the same numbers
    np.testing.assert_array_equal(traj.x, seg.x)


def test_extra_rate_is_a_constant_force_over_the_mass():
    force = np.array([1e-3, -2e-3, 5e-3])  # N
    loaded = table1(external_force=force)
    rate = np.zeros(13)
    rate[3:6] = force / TABLE1_MASS
    x0 = _kick(loaded, 0.0)
    a = EventIntegrator(table1(), extra_rate=rate).integrate(x0, (0.0, 0.05)).x_final
    b = EventIntegrator(loaded).integrate(x0, (0.0, 0.05)).x_final
    # two sums of the same terms in different order, DOP853 at rtol 1e-10: well below 1e-8
    # of the displacement (~0.1 mm)
    np.testing.assert_allclose(a[0:3], b[0:3], rtol=0, atol=1e-8 * np.abs(b[0:3] - x0[0:3]).max())


def test_simulate_reports_an_escape():
    it = table1()
    esc = simulate(it, _kick(it, 1.0), 0.2)
    assert esc.status == "escaped" and not esc.ok and "left the potential well" in esc.message


@pytest.mark.parametrize("kw, message", [
    ({"contact_gap": -1e-3}, "contact_gap = -0.001 m must be finite and >= 0"),
    ({"escape_distance": 0.0}, "escape_distance = 0.0 m must be finite and > 0"),
    ({"extra_rate": np.zeros(12)}, "extra_rate must be 13 finite numbers"),
])
def test_bad_settings_are_one_clear_error(kw, message):
    with pytest.raises(SimulationError, match=message):
        EventIntegrator(table1(), **kw)
