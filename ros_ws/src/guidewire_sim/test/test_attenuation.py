"""CT attenuation (drr.attenuation_from_hu, DRRConfig) against published attenuation coefficients.

Published values: mass attenuation coefficients mu/rho at 60 keV (the DRR's effective energy, drr.py) from
J. H. Hubbell and S. M. Seltzer, "Tables of X-Ray Mass Attenuation Coefficients and Mass Energy-Absorption
Coefficients", NIST Standard Reference Database 126 (NISTIR 5632), Table 4 (the XCOM photon cross sections):

    material                      mu/rho at 60 keV (cm^2/g)   density (g/cm^3)
    Water, Liquid                 0.2059                      1.000
    Air, Dry (near sea level)     0.1875                      1.205e-3
    Bone, Cortical (ICRU-44)      0.3148                      1.920

The CT number of a material at that energy is, by definition, HU = 1000 (mu - mu_water) / (mu_water - mu_air).
"""
import numpy as np
import pytest

from guidewire_sim.core.imaging.drr import DRRConfig, attenuation_from_hu, ct_attenuation

# ---- published linear attenuation coefficients at 60 keV, 1/mm (mu/rho x rho / 10; NIST XCOM, see above)
MU_WATER = 0.2059 * 1.000 / 10.0
MU_AIR = 0.1875 * 1.205e-3 / 10.0
MU_BONE = 0.3148 * 1.920 / 10.0

# ---- tolerances
#: DRRConfig's mu_water is rounded to 0.0206 / mm (0.05 % off the table); float32 on top
REL_TOL = 2e-3
#: air is clipped to 0: its true attenuation is 0.11 % of water's
AIR_ATOL = 1.5 * MU_AIR


def hu_of(mu: float) -> float:
    return 1000.0 * (mu - MU_WATER) / (MU_WATER - MU_AIR)


@pytest.mark.numerical
def test_default_water_attenuation_is_the_published_one():
    assert DRRConfig().mu_water_per_mm == pytest.approx(MU_WATER, rel=REL_TOL)


@pytest.mark.numerical
@pytest.mark.parametrize('name,mu,atol', [('water', MU_WATER, 0.0), ('air', MU_AIR, AIR_ATOL),
                                          ('bone', MU_BONE, 0.0)])
def test_attenuation_of_water_air_and_cortical_bone_at_their_ct_numbers(name, mu, atol):
    hu = hu_of(mu)
    got = float(attenuation_from_hu(np.array([hu]), DRRConfig().mu_water_per_mm)[0])
    assert got == pytest.approx(mu, rel=REL_TOL, abs=atol), f'{name} at {hu:.0f} HU: {got:.5f} / mm'


@pytest.mark.numerical
def test_attenuation_is_linear_in_hu_and_never_negative():
    hu = np.array([-3024.0, -1000.0, -500.0, 0.0, 1000.0, 3000.0], np.float32)
    got = attenuation_from_hu(hu, 0.02)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, [0.0, 0.0, 0.01, 0.02, 0.04, 0.08], rtol=1e-6, atol=1e-9)


@pytest.mark.numerical
def test_the_ct_volume_is_converted_voxel_by_voxel():
    """The attenuation volume of the shipped CT (contrast mode: HU as they are) at its air, water-like and densest
    voxels."""
    from guidewire_sim.core.imaging.ct import load_ct
    ct = load_ct()
    vol = ct_attenuation(DRRConfig(contrast=True))
    mu = vol.mu[0, 0].permute(2, 1, 0).numpy()            # back to the CT's (I, J, K)
    assert mu.shape == ct.hu.shape
    hu = ct.hu.astype(float)
    air = hu <= -1000
    assert air.any() and np.abs(mu[air]).max() == 0.0
    water_like = np.abs(hu) <= 5
    assert water_like.sum() > 1000
    np.testing.assert_allclose(mu[water_like], MU_WATER * (1 + hu[water_like] / 1000), rtol=REL_TOL)
    densest = np.unravel_index(np.argmax(hu), hu.shape)
    assert mu[densest] == pytest.approx(MU_WATER * (1 + hu[densest] / 1000), rel=REL_TOL)
    assert mu[densest] > MU_BONE                           # the CT holds bone (or contrast) denser than cortical


@pytest.mark.unit
def test_non_contrast_mode_clamps_the_unlabelled_rim_of_the_vessels():
    """drr.py: in the non-contrast mode a one-voxel rim around the blood pools is clamped to at most native blood
    where it is unlabelled (the partial-volume voxels of the contrast), and nothing else outside them changes."""
    from scipy import ndimage

    from guidewire_sim.core.imaging.ct import load_ct
    from guidewire_sim.core.imaging.drr import VESSEL_STRUCTURES, non_contrast_hu
    ct = load_ct()
    hu = non_contrast_hu(ct, 40.0)
    vessels = np.isin(ct.labels, [ct.structures[n] for n in VESSEL_STRUCTURES if n in ct.structures])
    rim = ndimage.binary_dilation(vessels, iterations=1) & ~vessels & (ct.labels == 0)
    assert (ct.hu[rim] > 40).sum() > 1000                     # the contrast bleeds into the rim ...
    assert hu[rim].max() <= 40.0                              # ... and is clamped there
    np.testing.assert_array_equal(hu[rim], np.minimum(ct.hu[rim], 40.0))
    np.testing.assert_array_equal(hu[~vessels & ~rim], ct.hu[~vessels & ~rim])
