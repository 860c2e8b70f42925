import math

import pytest

from inspectfly_logs.analysis.classify import classify
from inspectfly_logs.analysis.estimate import SurfaceEstimate
from inspectfly_logs.analysis.uncertainty import Estimate
from inspectfly_logs.config.materials import load_library
from inspectfly_logs.errors import UsageError


def surface(e_s: float, k_e: float | None, lower: float | None = None, sigma_e=0.005, rel_k=0.05):
    k = Estimate(k_e, (k_e * (1 - 2 * rel_k), k_e * (1 + 2 * rel_k)), "test") if k_e else Estimate.absent("bound")
    return SurfaceEstimate(Estimate.absent("x"), Estimate.normal(e_s, sigma_e, "test"), Estimate.absent("x"), k,
                           lower, 1)


@pytest.mark.parametrize("name", list(load_library()))
def test_each_library_material_is_recognised(name):
    lib = load_library()
    m = lib[name]
    result = classify(surface(m.nominal_cor, m.nominal_stiffness), lib)
    assert result.material == name
    assert result.confidence > 0.9
    assert math.isclose(sum(result.probabilities.values()), 1.0)


def test_lower_bound_only_still_separates_hard_materials():
    lib = load_library()
    assert classify(surface(0.9, None, lower=1e6), lib).material == "concrete"
    assert classify(surface(0.7, None, lower=1e6), lib).material == "wood"


def test_far_from_every_material_is_unknown():
    lib = load_library()
    result = classify(surface(0.99, 50.0), lib)
    assert result.material == "unknown"
    assert result.confidence is None


def test_user_library_overrides_the_default(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[materials.steel]\nsurface_stiffness_n_per_m = [1e8, 1e10]\ncor_surface = [0.9, 0.99]\n'
                    '[materials.rubber]\nsurface_stiffness_n_per_m = [1e3, 1e4]\ncor_surface = [0.5, 0.8]\n')
    lib = load_library(path)
    assert set(lib) == {"steel", "rubber"}
    assert classify(surface(0.6, 5e3), lib).material == "rubber"


def test_bad_user_library_is_a_usage_error(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[materials.x]\nsurface_stiffness_n_per_m = [5, 1]\ncor_surface = [0.1, 0.2]\n')
    with pytest.raises(UsageError, match="low <= high"):
        load_library(path)


def test_an_estimate_that_tells_little_is_not_named_the_widest_material():
    # The likelihood is the estimate's density averaged over each box: the chance that
    # the truth lies in the box would name wood (the widest e_s range) for anything vague.
    lib = load_library()
    assert classify(surface(0.09, None, sigma_e=0.3), lib).material == "foam"
    assert classify(surface(0.88, None, lower=1.5e5, sigma_e=0.3), lib).material == "concrete"


def test_a_lower_bound_inside_a_box_counts_the_part_of_it_above():
    # K_e ≥ 6e6 leaves a tenth of wood's log range and all of concrete's: at an e_s
    # between their ranges, nearer wood's, concrete is then the likelier.
    lib = load_library()
    assert classify(surface(0.825, None, lower=1e5, sigma_e=0.02), lib).material == "wood"
    assert classify(surface(0.825, None, lower=6e6, sigma_e=0.02), lib).material == "concrete"
