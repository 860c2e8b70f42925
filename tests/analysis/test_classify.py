import math

import pytest

from inspectfly_logs.analysis.classify import classify
from inspectfly_logs.analysis.estimate import Estimate, SurfaceEstimate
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
