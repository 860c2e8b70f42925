"""A contact's steady-part force and its error against the set-point (contact_metrics.py)."""

from dataclasses import replace

import numpy as np
import pytest
from analysis_helpers import sim_and_analyze, simulated

from inspectfly_logs.analysis.analyze import analyze_flight
from inspectfly_logs.config.materials import load_library


def test_a_contacts_force_error_covers_its_steady_part_only():
    """physics.md §3: the impact's transient is not a tracking error; over the whole
    contact the RMS was ten times the steady one."""
    res, an = sim_and_analyze({"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 3}})
    cm, tc = an.contacts[0], res.truth["contacts"][0]
    assert cm.t_steady is not None and cm.t_steady > cm.span.t_start
    assert cm.mean_force_n == pytest.approx(tc["mean_force_n"], rel=0.03)
    noisy_truth = np.hypot(tc["force_error_rms_n"], cm.noise_floor_n)  # the truth is noise-free
    assert cm.force_error_rms_n == pytest.approx(noisy_truth, rel=0.3)
    seg = an.segmentation
    whole = seg.corrected[(seg.t >= cm.span.t_start) & (seg.t <= cm.span.t_end)]
    assert np.sqrt(np.mean((whole - cm.desired_force_n) ** 2)) > 3 * cm.force_error_rms_n
    # Nor the retreat's unloading: it ends where the force leaves the band for the last
    # time (to the contact's end, the RMS was 1.6 times the steady one here, and twice
    # the truth's on the validation flights).
    assert cm.span.t_end - 0.05 < cm.t_unsteady < cm.span.t_end
    to_end = seg.corrected[(seg.t >= cm.t_steady) & (seg.t <= cm.span.t_end)]
    assert np.sqrt(np.mean((to_end - cm.desired_force_n) ** 2)) > 1.3 * cm.force_error_rms_n


def test_without_a_vehicle_file_the_contacts_error_is_about_the_f_d_the_controller_held():
    """The force loop holds the force it sees (the raw sample less the tare of the
    flight's first 0.1 s) at `F_d`; with the sensor's bias drifting, the true force sits
    off `F_d`, and that offset is a tracking error. About the contact's own median it
    was lost: here the RMS came out a third of the truth's (0.022 N for 0.067)."""
    spec = {"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 5},
            "sensors": {"force_drift_n_per_s": 0.015, "force_noise_n": 0.01}}
    res = simulated(spec)
    an = analyze_flight(res.flight, res.scenario.vehicle, load_library(), vehicle_from_file=False)
    cm, tc = an.contacts[0], res.truth["contacts"][0]
    assert "controller saw" in cm.desired_from
    assert cm.desired_force_n == pytest.approx(res.scenario.vehicle.controller.desired_force_n, abs=0.02)
    noisy_truth = np.hypot(tc["force_error_rms_n"], cm.noise_floor_n)  # the truth is noise-free
    assert cm.force_error_rms_n == pytest.approx(noisy_truth, rel=0.3)


def test_a_vehicle_file_without_its_controller_leaves_f_d_to_the_log():
    """A file of the vehicle alone (mass, tool spring) does not give `F_d`: the
    defaults' 2 N is not this controller's 3 N, and about 2 N its contact never became
    steady: no mean force, no error."""
    from inspectfly_logs.config.params import Vehicle, vehicle_from_dict

    res = simulated({"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 3},
                     "controller": {"desired_force_n": 3.0}})
    v = res.scenario.vehicle.vehicle
    vehicle = vehicle_from_dict({"vehicle": {"mass_kg": v.mass_kg, "tool_stiffness_n_per_m": v.tool_stiffness_n_per_m}},
                                source="vehicle.toml", base=Vehicle())
    an = analyze_flight(res.flight, vehicle, load_library(), vehicle_from_file=True)
    cm = an.contacts[0]
    assert "controller saw" in cm.desired_from
    assert cm.desired_force_n == pytest.approx(res.scenario.vehicle.controller.desired_force_n, abs=0.05)


def test_a_tare_that_would_hold_a_touch_is_not_used():
    """A log that begins in contact: its first 0.1 s is no tare; the contact's own median."""
    from inspectfly_logs.analysis.contact_metrics import controller_desired_force

    res, an = sim_and_analyze({"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 3}})
    seg = an.segmentation
    assert controller_desired_force(seg) is not None
    t_from = seg.pulses[0].t_onset - 0.05
    late = replace(seg, t=seg.t[seg.t >= t_from], force=seg.force[seg.t >= t_from])
    assert controller_desired_force(late) is None


def test_a_contact_that_never_steadies_has_no_mean_or_error():
    from inspectfly_logs.analysis.contact_metrics import contact_metrics

    res, an = sim_and_analyze({"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 3}})
    cm = contact_metrics(an.segmentation, an.contacts[0].span, (50.0, "a test"))  # a force it never reaches
    assert cm.mean_force_n is None and cm.force_error_rms_n is None and cm.time_to_steady_s is None
