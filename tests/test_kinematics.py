"""Kinematics against closed forms, an independent axis-angle construction and finite differences."""

import math

import numpy as np
import pytest

from pcc.geometry import ArmGeometry, GeometryError, canonical, from_kappa, tendon_lengths_kappa, tip_kappa, to_kappa
from pcc.rotations import quaternion_to_rotation, rotation_to_quaternion

PAPER = ArmGeometry.paper()
DEG = math.pi / 180.0

# Table I of the paper: (phi_deg, theta_deg) per segment, signed theta as printed.
TABLE_I = [
    ((-90, -90, -90), (0, 40, 5)),
    ((-90, -90, -90), (40, 10, -5)),
    ((-90, -90, -90), (40, 10, 35)),
    ((-90, -90, -90), (40, 10, -40)),
    ((-45, -45, -45), (40, 10, -5)),
    ((-45, -45, -45), (40, 10, 35)),
    ((-45, -45, 0), (40, 10, 35)),
    ((-45, -45, -90), (40, 10, 35)),
]


def _axis_angle(axis, angle):
    """Rodrigues' formula, written out here independently of the module under test."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    skew = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * skew + (1 - math.cos(angle)) * skew @ skew


def _independent_tip(q, lengths, quad_points=2001):
    """Tip frame by chaining axis-angle rotations and integrating dp/ds = R(s) e_z (Simpson's rule)."""
    rot = np.eye(3)
    pos = np.zeros(3)
    for (phi, theta), length in zip(q, lengths, strict=True):
        axis = (-math.sin(phi), math.cos(phi), 0.0)
        s = np.linspace(0.0, 1.0, quad_points)
        tangents = np.array([_axis_angle(axis, theta * f)[:, 2] for f in s])
        w = np.ones(quad_points)
        w[1:-1:2], w[2:-1:2] = 4.0, 2.0
        local = length * (w[:, None] * tangents).sum(axis=0) / (3.0 * (quad_points - 1))
        pos = pos + rot @ local
        rot = rot @ _axis_angle(axis, theta)
    return rot, pos


def _random_q(rng, n, theta_max=math.pi / 2):
    return np.stack([rng.uniform(-math.pi, math.pi, n), rng.uniform(0, theta_max, n)], axis=1)


def test_straight_arm():
    frames = PAPER.frames(np.zeros((3, 2)))
    for i in range(4):
        np.testing.assert_allclose(frames[i, :3, :3], np.eye(3), atol=0)
        np.testing.assert_allclose(frames[i, :3, 3], [0, 0, i / 3], atol=1e-15)
    np.testing.assert_allclose(PAPER.backbone(np.zeros((3, 2)), 2)[:, 2], np.arange(7) / 6, atol=1e-15)
    np.testing.assert_allclose(PAPER.tendon_lengths(np.zeros((3, 2))), np.repeat([[1 / 3], [2 / 3], [1]], 4, 1))


@pytest.mark.parametrize("phi", [0.0, 0.7, -2.5, math.pi])
@pytest.mark.parametrize("theta", [1e-9, 1e-5, 0.3, math.pi / 2, 3.0])
def test_single_planar_arc(phi, theta):
    geom = ArmGeometry.from_dict({"segment_lengths_m": [0.4], "tendon_radius_m": 0.02})
    tip = geom.tip([[phi, theta]])
    radius = 0.4 / theta
    # 1 - cos(theta) written as 2 sin^2(theta/2) so that the reference itself is exact at theta = 1e-9
    in_plane = np.array([radius * 2 * math.sin(theta / 2) ** 2, radius * math.sin(theta)])
    expected = [in_plane[0] * math.cos(phi), in_plane[0] * math.sin(phi), in_plane[1]]
    np.testing.assert_allclose(tip[:3, 3], expected, atol=1e-15)
    # tangent at the tip: bent by theta in the plane phi
    tangent = [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]
    np.testing.assert_allclose(tip[:3, 2], tangent, atol=1e-15)
    # every backbone point is on the circle of radius L/theta through the base in that plane
    pts = geom.backbone([[phi, theta]], 20)
    centre = radius * np.array([math.cos(phi), math.sin(phi), 0.0])
    np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), radius, rtol=1e-12)


def test_design_rotation_matrix_entries():
    phi, theta = 0.4, 0.9
    rot = PAPER.frames([[phi, theta], [0, 0], [0, 0]])[1, :3, :3]
    cp, sp, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    expected = [
        [cp**2 * (ct - 1) + 1, sp * cp * (ct - 1), cp * st],
        [sp * cp * (ct - 1), sp**2 * (ct - 1) + 1, sp * st],
        [-cp * st, -sp * st, ct],
    ]
    np.testing.assert_allclose(rot, expected, atol=1e-15)


@pytest.mark.parametrize("posture", range(len(TABLE_I)))
def test_table_i_postures_against_axis_angle(posture):
    phis, thetas = TABLE_I[posture]
    q = np.array([[p * DEG, t * DEG] for p, t in zip(phis, thetas, strict=True)])
    rot, pos = _independent_tip(q, PAPER.segment_lengths_m)
    tip = PAPER.tip(q)
    np.testing.assert_allclose(tip[:3, :3], rot, atol=1e-12)
    np.testing.assert_allclose(tip[:3, 3], pos, atol=1e-12)
    # the signed-theta form and its canonical form are the same posture
    np.testing.assert_allclose(PAPER.tip(canonical(q)), tip, atol=1e-14)


def test_canonical_and_kappa_conversions():
    np.testing.assert_allclose(canonical([[-math.pi / 2, -40 * DEG]]), [[math.pi / 2, 40 * DEG]])
    np.testing.assert_allclose(canonical([[-math.pi, 0.2], [3 * math.pi, 0.1]]), [[math.pi, 0.2], [math.pi, 0.1]])
    assert canonical([[0.3, 0.0]])[0, 1] == 0.0
    rng = np.random.default_rng(1)
    q = _random_q(rng, 50)
    q[:, 0] = math.pi - np.mod(math.pi - q[:, 0], 2 * math.pi)
    np.testing.assert_allclose(from_kappa(to_kappa(q)), q, atol=1e-14)
    np.testing.assert_allclose(from_kappa([[-0.3, -0.0]]), [[math.pi, 0.3]])
    np.testing.assert_allclose(from_kappa([[0.0, 0.0]]), [[0.0, 0.0]])


def test_quaternion_rotation_round_trip():
    rng = np.random.default_rng(2)
    quats = rng.normal(size=(200, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[quats[:, 0] < 0] *= -1
    rots = quaternion_to_rotation(quats)
    np.testing.assert_allclose(rots @ np.swapaxes(rots, 1, 2), np.broadcast_to(np.eye(3), rots.shape), atol=1e-14)
    np.testing.assert_allclose(rotation_to_quaternion(rots), quats, atol=1e-14)
    rz90 = quaternion_to_rotation([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])
    np.testing.assert_allclose(rz90, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    # rotations by pi (w = 0) take the other branches of Shepperd's method
    for axis in np.eye(3):
        quat = np.concatenate([[0.0], axis])
        np.testing.assert_allclose(np.abs(rotation_to_quaternion(quaternion_to_rotation(quat))), quat, atol=1e-15)


def _configs_for_fd(rng, n):
    """Random q plus the hard cases: theta within 1e-8 of 0, phi near +-pi, theta exactly 0."""
    cases = [_random_q(rng, n) for _ in range(5)]
    near_zero = _random_q(rng, n)
    near_zero[:, 1] = rng.uniform(0, 1e-8, n)
    cases.append(near_zero)
    near_pi = _random_q(rng, n)
    near_pi[:, 0] = np.array([math.pi - 1e-9, -math.pi + 1e-9, math.pi] * n)[:n]
    cases.append(near_pi)
    cases.append(np.zeros((n, 2)))
    return cases


def _fd(fun, x, h):
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        dx = np.zeros(x.size)
        dx[i] = h
        hi, lo = fun(x + dx.reshape(x.shape)), fun(x - dx.reshape(x.shape))
        cols.append((hi - lo).reshape(-1) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize(
    "geom",
    [
        PAPER,
        ArmGeometry.from_dict(
            {
                "segment_lengths_m": [0.2, 0.3, 0.25, 0.4],
                "tendons_per_segment": 3,
                "tendon_radius_m": 0.03,
                "proximal_routing_radius_m": 0.012,
            }
        ),
    ],
    ids=["paper", "coupled4"],
)
def test_jacobians_against_finite_differences(geom):
    rng = np.random.default_rng(3)
    h = 1e-6
    for q in _configs_for_fd(rng, geom.n_segments):
        k = to_kappa(q)
        jk = geom.position_jacobian(q, coords="kappa")
        np.testing.assert_allclose(jk, _fd(lambda kk: geom.tip_kappa(kk)[:3, 3], k, h), atol=1e-8)
        jq = geom.position_jacobian(q, coords="phitheta")
        np.testing.assert_allclose(jq, _fd(lambda qq: geom.tip(qq)[:3, 3], q, h), atol=1e-8)
        jl = geom.tendon_jacobian(q)
        assert jl.shape == (geom.n_tendons, 2 * geom.n_segments)
        np.testing.assert_allclose(jl, _fd(geom.tendon_lengths, q, h), atol=1e-9)
        np.testing.assert_allclose(geom.tendon_jacobian_kappa(), _fd(geom.tendon_lengths_kappa, k, h), atol=1e-9)


def test_straight_arm_kappa_jacobian_closed_form():
    jac = PAPER.position_jacobian(np.zeros((3, 2)), coords="kappa")
    # bending segment i by dk_x moves the tip by (L_i/2 + distal length) dk_x in x
    expected_x = [1 / 6 + 2 / 3, 1 / 6 + 1 / 3, 1 / 6]
    np.testing.assert_allclose(jac[0, 0::2], expected_x, atol=1e-15)
    np.testing.assert_allclose(jac[1, 1::2], expected_x, atol=1e-15)
    np.testing.assert_allclose(jac[2], 0.0, atol=1e-15)


def test_tendon_lengths_paper_equation_and_coupling():
    rng = np.random.default_rng(4)
    q = _random_q(rng, 3)
    sigma = (2 * np.arange(1, 5) - 1) * math.pi / 4
    expected = np.cumsum([1 / 3] * 3)[:, None] - 0.025 * q[:, 1:2] * np.cos(sigma[None, :] - q[:, 0:1])
    np.testing.assert_allclose(PAPER.tendon_lengths(q), expected, atol=1e-15)
    coupled = ArmGeometry.from_dict(
        {"segment_lengths_m": [1 / 3] * 3, "tendon_radius_m": 0.025, "proximal_routing_radius_m": 0.01}
    )
    coupling = np.zeros((3, 4))
    for i in range(3):
        for k in range(i):
            coupling[i] -= 0.01 * q[k, 1] * np.cos(sigma - q[k, 0])
    np.testing.assert_allclose(coupled.tendon_lengths(q), expected + coupling, atol=1e-15)
    np.testing.assert_allclose(tendon_lengths_kappa(coupled, to_kappa(q)), expected + coupling, atol=1e-15)
    np.testing.assert_allclose(tip_kappa(PAPER, to_kappa(q)), PAPER.tip(q), atol=1e-15)
    # internal routing: segment 1's tendons do not see segment 2
    assert np.all(PAPER.tendon_jacobian(q)[0:4, 2:] == 0)


def test_paper_geometry_and_config_errors(tmp_path):
    geom = ArmGeometry.paper()
    assert geom.n_segments == 3 and geom.n_tendons == 12 and geom.total_length_m == pytest.approx(1.0)
    np.testing.assert_allclose(geom.tendon_angles_rad, [math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4, 7 * math.pi / 4])
    path = tmp_path / "arm.toml"
    path.write_text("[arm]\nn_segments = 3\nsegment_length_m = 0.3333333333333333\ntendon_radius_m = 0.025\n")
    loaded = ArmGeometry.from_toml(path, table="arm")
    assert loaded.n_segments == 3 and loaded.tendon_radius_m == 0.025
    assert hash(loaded) == hash(ArmGeometry.from_toml(path, table="arm"))
    with pytest.raises(GeometryError, match="tendon_radius_mm"):
        ArmGeometry.from_dict({"segment_lengths_m": [0.3], "tendon_radius_mm": 25})
    with pytest.raises(GeometryError, match="n_segments"):
        ArmGeometry.from_dict({"n_segments": 2, "segment_lengths_m": [0.3], "tendon_radius_m": 0.02})
    with pytest.raises(GeometryError, match="segment_lengths_m"):
        ArmGeometry.from_dict({"segment_lengths_m": [0.3, -0.1], "tendon_radius_m": 0.02})
    with pytest.raises(GeometryError, match="tendon_radius_m"):
        ArmGeometry.from_dict({"segment_lengths_m": [0.3]})
    with pytest.raises(ValueError, match=r"\(3, 2\)"):
        geom.frames(np.zeros((2, 2)))


def test_numpy_and_compiled_paths_agree():
    from pcc.geometry import chain

    rng = np.random.default_rng(5)
    for q in _configs_for_fd(rng, 3):
        k = to_kappa(q)
        rot, trans = PAPER._local(k)
        rot_0, pos_0 = chain(rot, trans)
        frames = PAPER.frames(q)
        np.testing.assert_allclose(frames[:, :3, :3], rot_0, atol=1e-15)
        np.testing.assert_allclose(frames[:, :3, 3], pos_0, atol=1e-15)
        tip_np, jac_np = PAPER._tip_position_and_jacobian_kappa_numpy(k)
        tip_s, jac_s = PAPER.tip_position_and_jacobian_kappa(k)
        np.testing.assert_allclose(tip_s, tip_np, atol=1e-15)
        np.testing.assert_allclose(jac_s, jac_np, atol=1e-15)


def test_24_segment_arm_uses_the_vectorised_path_correctly():
    geom = ArmGeometry.from_dict({"n_segments": 24, "segment_length_m": 1 / 24, "tendon_radius_m": 0.02})
    rng = np.random.default_rng(6)
    q = _random_q(rng, 24, theta_max=0.3)
    q[3, 1] = 1e-9
    rot, pos = _independent_tip(q, geom.segment_lengths_m, quad_points=201)
    np.testing.assert_allclose(geom.tip(q)[:3, :3], rot, atol=1e-12)
    np.testing.assert_allclose(geom.tip(q)[:3, 3], pos, atol=1e-10)
    jk = geom.position_jacobian(q, coords="kappa")
    np.testing.assert_allclose(jk, _fd(lambda kk: geom.tip_kappa(kk)[:3, 3], to_kappa(q), 1e-6), atol=1e-8)


@pytest.mark.parametrize("points", [1, 2, 4])
def test_weight_forces_are_the_gradient_of_the_potential(points):
    # -dV/dk by central differences of the potential of the same lumped weights, placed by frames_along
    # (a different code path from the virtual-work sums), on random bent arms, a tilted gravity and a payload.
    geometry = ArmGeometry.paper()
    rng = np.random.default_rng(11)
    fractions = (np.arange(points) + 0.5) / points
    for _ in range(4):
        k = rng.normal(scale=0.7, size=(3, 2))
        gravity = rng.normal(size=3)
        gravity /= np.linalg.norm(gravity)
        weights = rng.uniform(0.5, 3.0, size=3)

        def potential(kk, weights=weights, gravity=gravity):
            q = from_kappa(kk)
            places = geometry.frames_along(q, fractions)[:, :, :3, 3]
            tip = geometry.tip(q)[:3, 3]
            return -float(np.sum((weights[:, None] / points) * (places @ gravity))) - 1.5 * float(tip @ gravity)

        numeric = np.empty((3, 2))
        for idx in np.ndindex(3, 2):
            kp, km = k.copy(), k.copy()
            kp[idx] += 1e-6
            km[idx] -= 1e-6
            numeric[idx] = -(potential(kp) - potential(km)) / 2e-6
        analytic = geometry.weight_forces_kappa(k, gravity, weights, points, payload_N=1.5)
        np.testing.assert_allclose(analytic, numeric, atol=1e-7)
    # the docstring's example: straight, gravity along x, 1 N per segment on 4 points
    np.testing.assert_allclose(geometry.weight_forces_kappa(np.zeros((3, 2)), (1.0, 0.0, 0.0), (1.0, 1.0, 1.0))[:, 0],
                               [1.0546875, 0.3880208, 0.0546875], atol=1e-6)
