import numpy as np
import pytest
from analysis_helpers import sim_and_analyze, simulated

from inspectfly_logs.analysis.segment import Pulse, SegmentParams, group_impacts, noise_sigma, segment


def _onsets(truth):
    return [p["t_onset"] for p in truth["pulses"]]


@pytest.mark.parametrize("material", ["wood", "cardboard"])
def test_pulses_match_truth_hard_and_soft(material):
    res, an = sim_and_analyze({"surface": {"material": material}, "flight": {"seed": 21}})
    truth = res.truth
    assert len(an.segmentation.pulses) == len(truth["pulses"]) == 1
    p, tp = an.segmentation.pulses[0], truth["pulses"][0]
    assert abs(p.t_onset - tp["t_onset"]) < 2e-3
    assert abs(p.t_separation - tp["t_separation"]) < 2e-3
    assert p.baseline_n == pytest.approx(0.2, abs=0.02)  # the sensor's bias, re-zeroed


def test_noise_bias_and_drift_are_removed():
    res, an = sim_and_analyze({"surface": {"material": "drywall"}, "flight": {"seed": 2},
                               "sensors": {"force_noise_n": 0.1, "force_bias_n": -0.5, "force_drift_n_per_s": 0.02}})
    seg = an.segmentation
    assert len(seg.pulses) == len(res.truth["pulses"])
    assert seg.noise_n == pytest.approx(0.1, rel=0.15)
    truth_bias = -0.5 + 0.02 * res.truth["pulses"][0]["t_onset"]
    assert seg.pulses[0].baseline_n == pytest.approx(truth_bias, abs=0.03)


def test_sign_reversed_force_is_detected_and_said():
    res, an = sim_and_analyze({"surface": {"material": "wood"}, "sensors": {"force_sign": -1.0}, "flight": {"seed": 5}})
    assert an.segmentation.sign == -1.0
    assert any("sign was reversed" in w for w in an.warnings)
    assert len(an.segmentation.pulses) == 1
    assert an.pulses[0].k_contact.value == pytest.approx(res.truth["surface"]["contact_stiffness_n_per_m"], rel=0.05)


def test_several_bounces_and_approaches():
    spec = {"surface": {"material": "wood"}, "flight": {"seed": 4},
            "controller": {"approaches": 2, "hits_per_approach": 2, "hover_between_s": 0.6}}
    res, an = sim_and_analyze(spec)
    assert len(an.segmentation.pulses) == len(res.truth["pulses"]) == 4
    for p, t in zip(an.segmentation.pulses, _onsets(res.truth)):
        assert abs(p.t_onset - t) < 2e-3


def test_bounce_gap_groups_pulses_into_one_impact():
    res, an = sim_and_analyze({"surface": {"material": "drywall"}, "flight": {"mode": "contact", "seed": 8}})
    seg = an.segmentation
    # A generous gap joins every pulse into one impact; a tiny one splits them all.
    assert len(group_impacts(seg.pulses, seg.t, 10.0)) == 1
    assert len(group_impacts(seg.pulses, seg.t, 1e-6)) == len(seg.pulses)


def test_a_touch_the_samples_leave_beyond_the_gap_is_an_impact_of_its_own():
    # 1 kHz: the first pulse's last sample in contact at 48 ms, the next's first at 99 ms.
    # Their interpolated crossings are 49.9 ms apart, but the touch may have come up to
    # 51 ms after the separation: not surely a bounce, so not hidden as one.
    t = np.arange(200) * 1e-3
    first = Pulse(30, 48, 0.0295, 0.0486, 0.0, 5.0, held=False)
    later = Pulse(99, 120, 0.0985, 0.1205, 0.0, 5.0, held=False)
    assert later.t_onset - first.t_separation < 0.05
    assert len(group_impacts([first, later], t, 0.05)) == 2
    # The samples show the gap within 50 ms whatever the crossings' errors: one impact.
    sure = Pulse(97, 120, 0.0965, 0.1205, 0.0, 5.0, held=False)
    assert [len(imp.pulses) for imp in group_impacts([first, sure], t, 0.05)] == [2]


def test_contact_mode_gives_a_held_pulse_and_a_contact():
    res, an = sim_and_analyze({"surface": {"material": "cardboard"}, "flight": {"mode": "contact", "seed": 3}})
    seg = an.segmentation
    assert any(p.held for p in seg.pulses)
    assert len(seg.contacts) == len(res.truth["contacts"]) == 1
    c, tc = seg.contacts[0], res.truth["contacts"][0]
    assert abs(c.t_start - tc["t_start"]) < 0.01 and abs(c.t_end - tc["t_end"]) < 0.01
    assert [p.phase for p in seg.phases].count("contact") >= 1
    assert seg.phase_source == "controller state"


def test_phases_from_signals_without_state():
    res = simulated({"surface": {"material": "wood"}, "flight": {"seed": 9}})
    flight = res.flight
    del flight.signals["state"]
    seg = segment(flight, SegmentParams())
    names = [p.phase for p in seg.phases]
    assert names == ["free", "approach", "impact", "retreat", "free"] or names[:4] == ["free", "approach", "impact",
                                                                                      "retreat"]
    impact = next(p for p in seg.phases if p.phase == "impact")
    assert abs(impact.t_start - res.truth["pulses"][0]["t_onset"]) < 2e-3


def test_no_impact_flight():
    res = simulated({"surface": {"distance_m": 5.0}, "flight": {"max_duration_s": 3.0, "seed": 1}})
    seg = segment(res.flight, SegmentParams())
    assert seg.pulses == [] and seg.impacts == [] and seg.contacts == []


def test_noise_sigma_ignores_slow_drift():
    rng = np.random.default_rng(0)
    x = np.linspace(0, 50, 20000) + rng.normal(0, 0.03, 20000)
    assert noise_sigma(x) == pytest.approx(0.03, rel=0.05)


# -- long logs: a wandering bias, low-passed noise, long hovers (issue 11) ----------
def _outing():
    from inspectfly_logs.sim.outing import OutingSpec, simulate_outing

    return simulate_outing(OutingSpec(minutes=6.0, blocks=2, approaches=1, seed=3))  # old: 1030 pulses


def _with_bump(outing, t_mid, peak, width_s, state_code=None):
    """The outing's flight with a half-sine force bump added (and the state there set)."""
    from inspectfly_logs.flight import Flight, Signal

    s = dict(outing.flight.signals)
    f = s["force"]
    x = (f.t - t_mid) / width_s + 0.5
    bump = np.where((x > 0) & (x < 1), peak * np.sin(np.pi * np.clip(x, 0, 1)), 0.0)
    s["force"] = Signal(f.t_ns, f.values + bump, f.unit, f.selector)
    if state_code is not None:
        st = s["state"]
        codes = st.values.copy()
        codes[np.abs(st.t - t_mid) < 1.0] = state_code
        s["state"] = Signal(st.t_ns, codes, st.unit, st.selector)
    return Flight(outing.flight.source, s)


def test_long_hover_wandering_bias_is_not_impacts():
    outing = _outing()
    seg = segment(outing.flight, SegmentParams())
    truth = outing.truth["pulses"]
    assert len(seg.pulses) == len(truth) == 2
    for p, tp in zip(seg.pulses, truth):
        assert abs(p.t_onset - tp["t_onset"]) < 2e-3
    assert seg.contacts == []


def test_a_real_touch_during_hover_is_found():
    outing = _outing()
    t_touch = 20.0  # in the hover before the first block
    assert all(abs(tp["t_onset"] - t_touch) > 5 for tp in outing.truth["pulses"])
    seg = segment(_with_bump(outing, t_touch, 3.0, 0.015), SegmentParams())
    assert len(seg.pulses) == 3
    assert any(abs(p.t_onset - (t_touch - 0.0075)) < 2e-3 for p in seg.pulses)


def test_a_weak_pulse_the_hover_never_reacted_to_needs_a_stronger_case():
    outing = _outing()
    t_bump = 20.0
    seg = segment(_with_bump(outing, t_bump, 0.45, 0.02), SegmentParams())
    assert len(seg.pulses) == 2  # left out, and said
    assert any("left out" in w for w in seg.warnings)
    # The same pulse while the controller approaches is kept.
    seg = segment(_with_bump(outing, t_bump, 0.45, 0.02, state_code=1), SegmentParams())
    assert len(seg.pulses) == 3


def test_a_slow_bias_bump_is_not_a_pulse():
    outing = _outing()
    seg = segment(_with_bump(outing, 20.0, 0.8, 2.0), SegmentParams())
    assert len(seg.pulses) == 2


def test_a_drop_the_controller_holds_through_is_a_loss_of_contact_not_an_impact():
    # The sweep's flight 29: soft foam, contact mode; the held force dips to the noise for
    # 70 ms while the logged state stays `contact`.
    spec = {"surface": {"material": "foam", "surface_stiffness_n_per_m": 541.25, "cor_surface": 0.2413},
            "flight": {"mode": "contact", "seed": 800748225},
            "vehicle": {"mass_kg": 2.4584, "tool_stiffness_n_per_m": 128396.0, "actuator_lag_s": 0.008836},
            "controller": {"approach_velocity_mps": 0.19278, "force_on_n": 1.1909, "force_off_n": 0.35904,
                           "desired_force_n": 1.39136, "hover_time_s": 1.2925, "hover_between_s": 0.92029,
                           "approaches": 2, "contact_time_s": 1.5},
            "sensors": {"force_rate_hz": 639.42, "force_noise_n": 0.05445, "force_bias_n": 0.0845,
                        "force_drift_n_per_s": 0.014125, "force_lowpass_hz": 0.0, "velocity_rate_hz": 173.16,
                        "velocity_noise_mps": 0.0065144, "velocity_lag_s": 0.011642, "position_rate_hz": 83.317,
                        "position_noise_m": 0.0026724}}
    res = simulated(spec)
    seg = segment(res.flight, SegmentParams())
    onsets = [imp.pulses[0].t_onset for imp in seg.impacts]
    truth = [imp["t_onset"] for imp in res.truth["impacts"]]
    assert len(onsets) == len(truth)
    assert all(abs(a - b) < 5e-3 for a, b in zip(onsets, truth))
    assert any(len(imp.pulses) > 1 for imp in seg.impacts)  # the dip's re-rise joined its contact


@pytest.mark.parametrize("n", [1, 2, 3, 10])
def test_a_force_of_a_few_samples_is_segmented(n):
    """Fewer samples than the quiet mask's widening (11) once made the masks' lengths differ."""
    from inspectfly_logs.flight import Flight, LogFormat, Signal, SourceInfo

    t = np.arange(n, dtype=np.int64) * 1_000_000
    values = np.zeros(n)
    values[n // 2] = 3.0
    flight = Flight(SourceInfo("(tiny)", LogFormat.SIM, None, n * 1e-3), {"force": Signal(t, values, "N", "f")})
    seg = segment(flight, SegmentParams())
    assert seg.baseline.shape == values.shape


def test_a_touch_after_a_bounce_the_state_calls_contact_is_an_impact_when_the_tool_left():
    """The sweep's flight 115 with its impact window drawn: a bounce on concrete ends
    just as the window does, the controller reads `contact` and pushes through the free
    flight for its loss time, and the tool touches again 51 ms after leaving: a new
    impact (the contract's 50 ms gap), though the state says `contact` all through. The
    force in that drop sits at its baseline (−2.6 standard errors); in a held contact's
    dip (flight 29's, above) it stays up."""
    res = simulated(SPEC_115)
    c = res.scenario.vehicle.controller
    seg = segment(res.flight, SegmentParams(impact_window_s=c.impact_window_s, force_off_n=c.force_off_n,
                                            loss_time_s=c.loss_time_s))
    truth = [[imp["t_onset"]] + [b["t_onset"] for b in imp["bounces"]] for imp in res.truth["impacts"]]
    found = [[p.t_onset for p in imp.pulses] for imp in seg.impacts]
    assert [len(x) for x in found] == [len(x) for x in truth] == [1, 2, 1]
    assert all(abs(a - b) < 2e-3 for f, t in zip(found, truth) for a, b in zip(f, t))


SPEC_115 = {'surface': {'material': 'concrete',
             'surface_stiffness_n_per_m': 151932047.70666194,
             'cor_surface': 0.8572625606019936},
 'flight': {'mode': 'contact', 'seed': 865880963},
 'vehicle': {'mass_kg': 3.0280602253508357,
             'tool_stiffness_n_per_m': 34679.62690286338,
             'actuator_lag_s': 0.010308451791867186},
 'controller': {'approach_velocity_mps': 0.31742997153022146,
                'force_on_n': 0.8526985348786204,
                'force_off_n': 0.364078662627136,
                'desired_force_n': 3.9806228257140748,
                'hover_time_s': 0.9824027715759658,
                'hover_between_s': 1.6053957076746086,
                'approaches': 1,
                'contact_time_s': 1.5,
                'impact_window_s': 0.033527490529958195},
 'sensors': {'force_rate_hz': 1202.1077195663877,
             'force_noise_n': 0.07924819382532947,
             'force_bias_n': -0.4045476132125625,
             'force_drift_n_per_s': -0.0077219741580195535,
             'force_lowpass_hz': 0.0,
             'velocity_rate_hz': 60.59360502850964,
             'velocity_noise_mps': 0.0061746572375360066,
             'velocity_lag_s': 0.009229646365316743,
             'position_rate_hz': 68.88671321142078,
             'position_noise_m': 0.001700867320992949,
             'force_sign': 1.0,
             'force_quantum_n': 0.03523748329157359,
             'force_drop_fraction': 0.0020881054058869315,
             'force_bias_walk_n': 0.014753766728085618},
 'disturbance': {'sigma_n': 0.04381393045672041, 'tau_s': 1.0535122157196914}}
