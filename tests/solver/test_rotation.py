"""Rotation matrices and their angles (solver.geometry.rotation)."""
import numpy as np
import pytest

from solver.geometry import rotation


@pytest.mark.parametrize("angles", [(0.3, -0.2, 1.1), (-1.0, 0.7, -2.5), (0.01, 1.45, 0.2)])
def test_switched_order_angles_invert_their_matrix(angles):
    phi, omega, kappa = angles
    R = rotation.rz(kappa) @ rotation.rx(omega) @ rotation.ry(phi)
    assert rotation.to_pok(R) == pytest.approx(angles, abs=1e-12)


def test_reporting_angles_switch_order_near_phi_90():
    R = rotation.from_opk(0.1, np.radians(85), 0.2)
    a = rotation.angles(R)
    assert a["order"] == "phi-omega-kappa"
    back = rotation.rz(np.radians(a["kappa"])) @ rotation.rx(np.radians(a["omega"])) @ rotation.ry(np.radians(a["phi"]))
    assert np.allclose(back, R, atol=1e-12)
    assert rotation.angles(rotation.from_opk(0.1, 0.2, 0.3))["order"] == "omega-phi-kappa"


def test_log_so3_inverts_rodrigues():
    g = np.random.default_rng(1)
    for w in g.normal(0, 1, (20, 3)):
        w *= min(1.0, 3.0 / np.linalg.norm(w))  # below pi
        assert rotation.log_so3(rotation.exp_so3(w)) == pytest.approx(w, abs=1e-9)
    assert np.all(rotation.log_so3(np.eye(3)) == 0)
