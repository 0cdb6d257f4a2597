"""Contact model: surfaces, penetration along the tool axis, spring force, surface along a path."""

from __future__ import annotations

import dataclasses
import math
import re
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.contact import (
    SURFACES,
    ComplexSurface,
    CurvedComplexSurface,
    CurvedSurface,
    FlatSurface,
    HeightField,
    RampSurface,
    SineSurface,
    SurfaceAlongPath,
    TeachError,
    TeachErrorSurface,
    check_axes,
    check_positions,
    make_surface,
    penetration_along_axis,
    spring_force,
)

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)

TEACH_ERROR = TeachError(
    offset_m=0.002,
    tilt_rad=0.01,
    tilt_direction_rad=0.7,
    waviness_amplitude_m=0.0005,
    waviness_wavelength_m=0.05,
    waviness_direction_rad=-1.2,
    pivot_xy_m=(-0.76, 0.0),
)

# Every kind, with defaults, plus non-default placements and a teach-error surface, so that a
# sign slip in a direction or an origin shows up somewhere.
SURFACE_CASES: dict[str, HeightField] = {
    **{name: factory() for name, factory in SURFACES.items()},
    "sine-diagonal": SineSurface(0.1, 0.02, 0.2, direction_rad=2.4, phase_rad=0.3),
    "ramp-steep": RampSurface(0.05, slope=0.6, direction_rad=-0.5, origin_xy_m=(-0.7, 0.1)),
    "curved-untapered": CurvedSurface(taper_fraction=0.0),
    "teach-error": TeachErrorSurface(CurvedComplexSurface(), TEACH_ERROR),
}

# The region the paper's paths cover (and a margin past the ends of the modified sines).
X_RANGE = (-0.9, -0.6)
Y_RANGE = (-0.4, 0.4)


def case(name: str) -> HeightField:
    return SURFACE_CASES[name]


def tilted_axes(normals: np.ndarray, tilt: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    """Axes into the surface: ``-normal`` tilted by ``tilt`` rad towards ``azimuth``."""
    n = normals
    helper = np.where(np.abs(n[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    side = np.cos(azimuth)[:, None] * e1 + np.sin(azimuth)[:, None] * e2
    return -np.cos(tilt)[:, None] * n + np.sin(tilt)[:, None] * side


def random_tips(
    surface: HeightField, m: int, seed: int, depth: float = 0.005, max_tilt: float = 0.4
) -> tuple[np.ndarray, np.ndarray]:
    """Tips within ``depth`` of the surface (either side) and axes tilted up to ``max_tilt``."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(*X_RANGE, m)
    y = rng.uniform(*Y_RANGE, m)
    p = np.stack([x, y, surface.height(x, y) + rng.uniform(-depth, depth, m)], axis=1)
    a = tilted_axes(surface.normal(x, y), rng.uniform(0, max_tilt, m), rng.uniform(0, 7, m))
    return p, a


def brute_force_penetration(
    surface: HeightField, p: np.ndarray, a: np.ndarray, half_range: float = 0.02
) -> float:
    """The crossing nearest the tip, from a dense scan of ``g(t)`` along the axis."""
    t = np.linspace(-half_range, half_range, 200_001)
    q = p[None, :] + t[:, None] * a[None, :]
    g = surface.height(q[:, 0], q[:, 1]) - q[:, 2]
    cross = np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]
    assert cross.size > 0, "no crossing in the scanned range"
    k = cross[np.argmin(np.abs(t[cross]))]
    # Linear between the bracketing samples: error of order (1e-7 m)² × curvature.
    t_root = t[k] - g[k] * (t[k + 1] - t[k]) / (g[k + 1] - g[k])
    return float(-t_root)


# --------------------------------------------------------------------------------------------
# Surfaces
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SURFACE_CASES))
def test_gradient_matches_finite_differences(name: str) -> None:
    surface = case(name)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(*X_RANGE, 500), rng.uniform(*Y_RANGE, 500)
    h = 1e-6
    fd = np.stack(
        [
            (surface.height(x + h, y) - surface.height(x - h, y)) / (2 * h),
            (surface.height(x, y + h) - surface.height(x, y - h)) / (2 * h),
        ],
        axis=-1,
    )
    np.testing.assert_allclose(surface.gradient(x, y), fd, atol=2e-8)


@pytest.mark.parametrize("name", sorted(SURFACE_CASES))
def test_normal_is_unit_outward_and_perpendicular_to_the_surface(name: str) -> None:
    surface = case(name)
    rng = np.random.default_rng(2)
    x, y = rng.uniform(*X_RANGE, 500), rng.uniform(*Y_RANGE, 500)
    n = surface.normal(x, y)
    g = surface.gradient(x, y)
    assert n.shape == (500, 3)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-15)
    assert np.all(n[:, 2] > 0.0)
    # Perpendicular to both tangents of the height field ...
    ones, zeros = np.ones(500), np.zeros(500)
    for tangent in (np.stack([ones, zeros, g[:, 0]], 1), np.stack([zeros, ones, g[:, 1]], 1)):
        np.testing.assert_allclose(np.einsum("ij,ij->i", n, tangent), 0.0, atol=1e-15)
    # ... and to the chords of the surface itself, to first order.
    h = 1e-6
    for dx, dy in ((h, 0.0), (0.0, h), (h, -h)):
        chord = np.stack(
            [ones * dx, ones * dy, surface.height(x + dx, y + dy) - surface.height(x, y)], 1
        )
        cos = np.einsum("ij,ij->i", n, chord) / np.linalg.norm(chord, axis=1)
        assert np.max(np.abs(cos)) < 1e-4


def test_shapes_broadcast() -> None:
    surface = CurvedSurface()
    assert surface.height(-0.76, [0.0, 0.1, 0.2]).shape == (3,)
    assert surface.gradient(np.zeros((2, 4)), 0.1).shape == (2, 4, 2)
    assert surface.normal([-0.76], [0.0]).shape == (1, 3)
    assert FlatSurface(0.3).height([1.0, 2.0], 0.0).tolist() == [0.3, 0.3]


def test_modified_sines_follow_their_definitions() -> None:
    curved = CurvedSurface()
    # Along the path (from the origin towards -y) the middle of the arch is z0 + A sin(πσ).
    sigma = np.linspace(0.06, 0.94, 50)
    x = np.full(50, curved.origin_xy_m[0])
    y = curved.origin_xy_m[1] - sigma * curved.length_m
    np.testing.assert_allclose(
        curved.height(x, y), curved.z0_m + curved.amplitude_m * np.sin(np.pi * sigma), atol=1e-15
    )
    # Flat beyond the fillets; constant across the path direction.
    for s in (-0.2, -0.051, 1.051, 1.5):
        assert curved.height(x[0], curved.origin_xy_m[1] - s * curved.length_m) == curved.z0_m
    assert curved.height(-0.5, 0.0) == pytest.approx(curved.height(-0.9, 0.0), abs=1e-15)
    # The fillets are no steeper than the arch.
    yy = np.linspace(0.4, -0.4, 20001)
    slope = np.abs(curved.gradient(np.full_like(yy, -0.76), yy)[:, 1])
    assert slope.max() <= np.pi * curved.amplitude_m / curved.length_m + 1e-12
    # Complex: the two sines; curved-complex: the arch plus the ripple.
    cx = ComplexSurface()
    xi = np.linspace(0, 0.6, 7)
    expected = cx.z0_m + sum(
        a * np.sin(2 * np.pi * xi / w)
        for a, w in zip(cx.amplitudes_m, cx.wavelengths_m, strict=True)
    )
    np.testing.assert_allclose(cx.height(cx.origin_xy_m[0], cx.origin_xy_m[1] - xi), expected)
    cc = CurvedComplexSurface()
    xi = np.linspace(0.04, 0.56, 9)
    arch = CurvedSurface(cc.z0_m, cc.amplitude_m)
    ripple = cc.ripple_amplitude_m * np.sin(2 * np.pi * xi / cc.ripple_wavelength_m)
    np.testing.assert_allclose(
        cc.height(-0.76, 0.3 - xi), arch.height(-0.76, 0.3 - xi) + ripple, atol=1e-15
    )


def test_registry_defaults_are_valid_and_sized_like_the_paper() -> None:
    assert set(SURFACES) == {"flat", "sine", "ramp", "curved", "complex", "curved-complex"}
    for name, factory in SURFACES.items():
        assert factory().validate() == [], name
        assert make_surface(name) == factory()
    for name in ("curved", "complex", "curved-complex"):
        surface = make_surface(name)
        y = np.linspace(0.3, -0.3, 601)
        z = surface.height(np.full_like(y, -0.76), y)
        assert 0.03 <= z.max() - z.min() <= 0.16, name
    assert make_surface("curved", amplitude_m=0.05) == CurvedSurface(amplitude_m=0.05)


# --------------------------------------------------------------------------------------------
# Validation messages name the field
# --------------------------------------------------------------------------------------------


def bad_value(value: object) -> object:
    if isinstance(value, tuple):
        return (math.nan, 0.0)
    return math.nan


@pytest.mark.parametrize(
    "obj",
    [factory() for factory in SURFACES.values()] + [TeachError()],
    ids=[*SURFACES, "teach-error"],
)
def test_every_field_is_validated_by_name(obj: object) -> None:
    assert dataclasses.is_dataclass(obj) and not isinstance(obj, type)
    for f in dataclasses.fields(obj):
        broken = dataclasses.replace(obj, **{f.name: bad_value(getattr(obj, f.name))})
        messages = broken.validate()
        assert messages, f.name
        assert all(m.startswith(f.name) for m in messages), (f.name, messages)


@pytest.mark.parametrize(
    ("surface", "field"),
    [
        (SineSurface(wavelength_m=0.0), "wavelength_m"),
        (CurvedSurface(length_m=-1.0), "length_m"),
        (CurvedSurface(taper_fraction=0.3), "taper_fraction"),
        (CurvedComplexSurface(ripple_wavelength_m=0.0), "ripple_wavelength_m"),
        (ComplexSurface(wavelengths_m=(0.6, 0.0)), "wavelengths_m[1]"),
        (ComplexSurface(amplitudes_m=(0.1,)), "amplitudes_m"),  # type: ignore[arg-type]
        (SineSurface(origin_xy_m=(0.0,)), "origin_xy_m"),  # type: ignore[arg-type]
        (RampSurface(slope="steep"), "slope"),  # type: ignore[arg-type]
        (FlatSurface(z0_m=math.inf), "z0_m"),
    ],
)
def test_surface_messages_start_with_the_field(surface: HeightField, field: str) -> None:
    messages = surface.validate()
    assert len(messages) == 1 and messages[0].startswith(field + ":"), messages
    with pytest.raises(ValueError, match=r"^" + re.escape(f"surface.{field}:")):
        SurfaceAlongPath.from_surface(surface, [0.0], [[0, 0, 0]], [0, 0, -1])


def test_teach_error_messages() -> None:
    assert TeachError(tilt_rad=math.pi / 2).validate()[0].startswith("tilt_rad:")
    assert TeachError(waviness_wavelength_m=0.0).validate()[0].startswith("waviness_wavelength_m")
    bad = TeachErrorSurface(SineSurface(wavelength_m=0.0), TeachError(offset_m=math.nan))
    assert bad.validate() == [
        "nominal.wavelength_m: must be positive (got 0)",
        "error.offset_m: must be finite (got nan)",
    ]


def test_make_surface_errors() -> None:
    with pytest.raises(ValueError, match=r"^name: unknown surface 'wavy'"):
        make_surface("wavy")
    with pytest.raises(ValueError, match=r"^params:"):
        make_surface("flat", amplitude_m=0.1)
    with pytest.raises(ValueError, match=r"^amplitude_m: must be finite"):
        make_surface("curved", amplitude_m=math.nan)


def test_check_helpers_name_shape_and_value() -> None:
    assert check_positions([1.0, 2.0, 3.0]).shape == (1, 3)
    np.testing.assert_allclose(check_axes([[0.0, 0.0, -2.0]]), [[0.0, 0.0, -1.0]])
    with pytest.raises(
        ValueError, match=r"^p_base_m must have shape \(m, 3\) or \(3,\), got \(2, 2\)"
    ):
        check_positions(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"^p_base_m\[1\] is not finite"):
        check_positions([[0, 0, 0], [0, math.nan, 0]])
    with pytest.raises(ValueError, match=r"^axis_base\[1\] must be non-zero"):
        check_axes([[0, 0, 1], [0, 0, 0]])
    with pytest.raises(ValueError, match=r"^axis_base: 2 axes for 3 positions"):
        penetration_along_axis(FlatSurface(), np.zeros((3, 3)), [[0, 0, -1], [0, 0, -1]])


# --------------------------------------------------------------------------------------------
# Penetration
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SURFACE_CASES))
def test_penetration_matches_brute_force_search(name: str) -> None:
    surface = case(name)
    p, a = random_tips(surface, 12, seed=3)
    pen = penetration_along_axis(surface, p, a)
    expected = [brute_force_penetration(surface, p[k], a[k]) for k in range(12)]
    np.testing.assert_allclose(pen, expected, atol=1e-10)


@SETTINGS
@given(
    name=st.sampled_from(sorted(SURFACE_CASES)),
    x=st.floats(*X_RANGE),
    y=st.floats(*Y_RANGE),
    dz=st.floats(-0.01, 0.01),
    tilt=st.floats(0.0, 0.5),
    azimuth=st.floats(0.0, 2 * math.pi),
)
def test_penetration_solves_the_crossing(
    name: str, x: float, y: float, dz: float, tilt: float, azimuth: float
) -> None:
    surface = case(name)
    p = np.array([[x, y, surface.height(x, y) + dz]])
    a = tilted_axes(surface.normal([x], [y]), np.array([tilt]), np.array([azimuth]))
    pen = penetration_along_axis(surface, p, a)
    q = p - pen[:, None] * a
    assert abs(surface.height(q[:, 0], q[:, 1])[0] - q[0, 2]) < 1e-13
    # Inside the material (below the surface) means positive, and the reverse.
    assert pen[0] * dz <= 0.0
    # Moving the tip along its own axis changes the penetration one to one.
    moved = penetration_along_axis(surface, p + 0.003 * a, a)
    assert moved[0] == pytest.approx(pen[0] + 0.003, abs=1e-12)


def test_penetration_on_planes_is_exact() -> None:
    # Flat: (z0 - p_z) / cos α for an axis α away from -z.
    alpha = np.linspace(0.0, 1.2, 13)
    a = np.stack([np.sin(alpha), np.zeros(13), -np.cos(alpha)], axis=1)
    p = np.array([0.1, -0.2, 0.198])
    pen = penetration_along_axis(FlatSurface(0.2), p, a)
    np.testing.assert_allclose(pen, 0.002 / np.cos(alpha), rtol=1e-13)
    # Ramp: the plane crossing n·(q - q0) = 0 along the axis.
    ramp = RampSurface(0.1, slope=0.3, direction_rad=0.4)
    n = ramp.normal(0.0, 0.0)
    tip = np.array([0.05, 0.02, 0.09])
    t = -np.dot(n, tip - [0.0, 0.0, 0.1]) / (a @ n)
    np.testing.assert_allclose(penetration_along_axis(ramp, tip, a), -t, rtol=1e-12)


def test_penetration_rejects_bad_axes() -> None:
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.01]])
    with pytest.raises(ValueError, match=r"^axis_base\[1\] points out of the material"):
        penetration_along_axis(FlatSurface(), p, [[0, 0, -1], [0, 0.1, 1]])
    with pytest.raises(ValueError, match=r"^axis_base\[0\] is \(nearly\) parallel"):
        penetration_along_axis(FlatSurface(), p, [[1, 0, 0], [0, 0, -1]])
    with pytest.raises(ValueError, match=r"^max_iterations"):
        penetration_along_axis(FlatSurface(), p, [0, 0, -1], max_iterations=0)


def test_penetration_reports_no_convergence() -> None:
    # A single Newton step cannot settle on a curved surface.
    surface = SineSurface()
    with pytest.raises(ValueError, match=r"^p_base_m\[0\]: penetration did not converge"):
        penetration_along_axis(surface, [0.01, 0.0, 0.0], [0.3, 0.0, -1.0], max_iterations=1)


# --------------------------------------------------------------------------------------------
# Teach error
# --------------------------------------------------------------------------------------------


def test_offset_shifts_penetration_by_offset_over_cos_angle() -> None:
    nominal = FlatSurface(0.2)
    true = TeachErrorSurface(nominal, TeachError(offset_m=0.003))
    alpha = np.linspace(0.0, 1.0, 11)
    azimuth = np.linspace(0.0, 6.0, 11)
    a = np.stack(
        [np.sin(alpha) * np.cos(azimuth), np.sin(alpha) * np.sin(azimuth), -np.cos(alpha)], 1
    )
    p = np.array([-0.7, 0.1, 0.2005])
    shift = penetration_along_axis(true, p, a) - penetration_along_axis(nominal, p, a)
    np.testing.assert_allclose(shift, 0.003 / np.cos(alpha), rtol=1e-10)


def test_offset_on_a_slope_shifts_by_offset_times_nz_over_cos() -> None:
    # On an incline the vertical offset is δ·n_z across the surface, seen along the axis.
    nominal = RampSurface(0.1, slope=0.5, direction_rad=1.0)
    true = TeachErrorSurface(nominal, TeachError(offset_m=-0.002))
    p, a = random_tips(nominal, 20, seed=4)
    n = nominal.normal(0.0, 0.0)
    shift = penetration_along_axis(true, p, a) - penetration_along_axis(nominal, p, a)
    np.testing.assert_allclose(shift, -0.002 * n[2] / np.abs(a @ n), rtol=1e-10)


def test_tilt_rotates_a_flat_surface_about_the_pivot() -> None:
    error = TeachError(tilt_rad=0.05, tilt_direction_rad=math.pi / 2, pivot_xy_m=(-0.76, 0.0))
    true = TeachErrorSurface(FlatSurface(0.2), error)
    assert true.height(-0.76, 0.0) == pytest.approx(0.2, abs=1e-15)
    assert true.height(-0.5, 0.1) == pytest.approx(0.2 + 0.1 * math.tan(0.05), abs=1e-15)
    n = true.normal(0.3, 0.4)
    assert math.acos(n[2]) == pytest.approx(0.05, abs=1e-14)
    assert n[1] < 0.0 and abs(n[0]) < 1e-15  # rises towards +y, so the normal leans to -y


def test_waviness() -> None:
    error = TeachError(waviness_amplitude_m=0.001, waviness_wavelength_m=0.04)
    x = np.linspace(0.0, 0.04, 5)
    np.testing.assert_allclose(error.height_error(x, 0.0), [0, 0.001, 0, -0.001, 0], atol=1e-15)


# --------------------------------------------------------------------------------------------
# Spring force
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(
    pen=st.floats(-0.01, 0.01),
    rate=st.floats(-1.0, 1.0),
    ke=st.floats(1.0, 1e6),
    de=st.floats(0.0, 1e4),
)
def test_spring_force_is_never_negative_and_zero_out_of_contact(
    pen: float, rate: float, ke: float, de: float
) -> None:
    f = spring_force(pen, rate, ke, de)
    assert type(f) is float
    assert f >= 0.0
    if pen <= 0.0:
        assert f == 0.0
    else:
        assert f == max(ke * pen + de * rate, 0.0)
    arr = spring_force(np.array([pen, pen]), np.array([rate, rate]), ke, de)
    assert isinstance(arr, np.ndarray)
    assert arr.tolist() == [f, f]


def test_spring_force_values() -> None:
    assert spring_force(0.002, 0.0, 10_000.0) == 20.0
    assert spring_force(0.002, 0.01, 10_000.0, 500.0) == pytest.approx(25.0)
    assert spring_force(0.0, 1.0, 10_000.0, 500.0) == 0.0
    # The damper does not pull on a tool leaving fast.
    assert spring_force(0.001, -1.0, 10_000.0, 500.0) == 0.0
    pen = np.array([-0.001, 0.0, 0.001, 0.002])
    np.testing.assert_array_equal(spring_force(pen, 0.0, 1000.0), [0.0, 0.0, 1.0, 2.0])


# --------------------------------------------------------------------------------------------
# Surface along a path
# --------------------------------------------------------------------------------------------


def planned_path(
    surface: HeightField, m: int = 301, stand_off: float = 0.001
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pass along the paper's paths, ``stand_off`` clear of the surface along its normal, with
    the tool axis 0.05–0.15 rad off the inward normal."""
    t = np.linspace(0.0, 6.0, m)
    y = np.linspace(0.28, -0.28, m)
    x = -0.76 + 0.02 * np.sin(3 * t)
    n = surface.normal(x, y)
    p = np.stack([x, y, surface.height(x, y)], 1) + stand_off * n
    a = tilted_axes(n, 0.1 + 0.05 * np.sin(t), t)
    return t, p, a


@pytest.mark.parametrize("name", ["curved", "complex", "curved-complex", "teach-error"])
def test_surface_along_path_equals_direct_evaluation_at_samples(name: str) -> None:
    surface = case(name)
    t, p, a = planned_path(surface)
    path = SurfaceAlongPath.from_surface(surface, t, p, a)
    direct = -penetration_along_axis(surface, p, a)
    # (from_surface normalises the axes once more, which may move the last bit)
    np.testing.assert_allclose(path.depth_m, direct, rtol=1e-15, atol=0.0)
    np.testing.assert_array_equal(path.surface_offset_at(t), path.depth_m)
    assert [path.surface_offset_at(float(tk)) for tk in t] == path.depth_m.tolist()
    # Clear of the surface by 1 mm along the normal: the surface is about 1 mm ahead.
    assert np.all((path.depth_m > 0.0009) & (path.depth_m < 0.0012))
    # A tool at reference + offset·axis: its true penetration is offset - depth.
    for offset in (-0.002, 0.0, 0.0015):
        pen = penetration_along_axis(surface, p + offset * a, a)
        np.testing.assert_allclose(path.penetration_at(t, offset), pen, atol=1e-12)
        assert path.penetration_at(float(t[7]), offset) == pytest.approx(pen[7], abs=1e-12)


def test_surface_offset_is_linear_between_samples_and_held_outside() -> None:
    path = SurfaceAlongPath(np.array([0.0, 1.0, 3.0]), np.array([0.001, 0.003, -0.001]))
    queries = np.array([-1.0, 0.0, 0.25, 1.0, 2.0, 2.5, 3.0, 4.0])
    expected = [0.001, 0.001, 0.0015, 0.003, 0.001, 0.0, -0.001, -0.001]
    np.testing.assert_allclose(path.surface_offset_at(queries), expected, atol=1e-18)
    scalar = [path.surface_offset_at(float(q)) for q in queries]
    np.testing.assert_allclose(scalar, expected, atol=1e-18)
    assert all(type(v) is float for v in scalar)
    assert SurfaceAlongPath(np.array([2.0]), np.array([0.004])).surface_offset_at(9.0) == 0.004


@pytest.mark.parametrize(
    ("t", "depth", "message"),
    [
        ([0.0, 1.0, 1.0], [0, 0, 0], r"^t_s must be strictly increasing, t_s\[2\]"),
        ([[0.0, 1.0]], [0, 0], r"^t_s must have shape \(m,\)"),
        ([0.0, 1.0], [0.0], r"^depth_m must have the shape of t_s"),
        ([0.0, 1.0], [0.0, math.nan], r"^depth_m\[1\] is not finite"),
    ],
)
def test_surface_along_path_checks(t: list[float], depth: list[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SurfaceAlongPath(np.asarray(t), np.asarray(depth))


def test_from_surface_checks_lengths() -> None:
    with pytest.raises(ValueError, match=r"^p_base_m: 2 positions for 3 times"):
        SurfaceAlongPath.from_surface(FlatSurface(), [0, 1, 2], np.zeros((2, 3)), [0, 0, -1])
    with pytest.raises(ValueError, match=r"^axis_base: 1 axes for 3 times"):
        SurfaceAlongPath.from_surface(FlatSurface(), [0, 1, 2], np.zeros((3, 3)), [0, 0, -1])


# --------------------------------------------------------------------------------------------
# Mesh
# --------------------------------------------------------------------------------------------


def height_field_mesh(
    surface: HeightField, spacing: float, x_range: tuple[float, float], y_range: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices on the surface over a grid, two triangles per cell."""
    xs = np.arange(x_range[0], x_range[1] + spacing / 2, spacing)
    ys = np.arange(y_range[0], y_range[1] + spacing / 2, spacing)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    vertices = np.stack([X.ravel(), Y.ravel(), surface.height(X.ravel(), Y.ravel())], 1)
    nx, ny = xs.size, ys.size
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    v00 = (i * ny + j).ravel()
    v10, v01, v11 = v00 + ny, v00 + 1, v00 + ny + 1
    faces = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return vertices, faces


@pytest.mark.parametrize("name", ["sine", "curved-complex"])
def test_mesh_matches_analytic_within_discretisation(name: str) -> None:
    surface = case(name)
    t, p, a = planned_path(surface, m=81)
    spacing = 0.002
    vertices, faces = height_field_mesh(surface, spacing, (-0.82, -0.70), (-0.32, 0.32))
    mesh_path = SurfaceAlongPath.from_mesh(vertices, faces, t, p, a)
    exact = SurfaceAlongPath.from_surface(surface, t, p, a)
    # Linear interpolation over a right triangle of legs s misses by at most s²·max|h''| (its
    # diameter is s√2); along an axis tilted from the normal that grows by 1/cos of the tilt
    # (< 0.16 rad here). These surfaces vary along one direction, where |h''| ≤ |h_xx| + |h_yy|.
    xs = np.linspace(-0.82, -0.70, 121)
    ys = np.linspace(-0.32, 0.32, 6401)
    X, Y = np.meshgrid(xs, ys)
    h = 1e-5
    z = surface.height(X, Y)
    h_xx = (surface.height(X + h, Y) - 2 * z + surface.height(X - h, Y)) / (h * h)
    h_yy = (surface.height(X, Y + h) - 2 * z + surface.height(X, Y - h)) / (h * h)
    curvature = (np.abs(h_xx) + np.abs(h_yy)).max()
    bound = spacing**2 * curvature / math.cos(0.16)
    error = np.abs(mesh_path.depth_m - exact.depth_m)
    assert error.max() < bound
    assert bound < 1e-4  # the comparison means something: well below the 1 mm stand-off


def test_mesh_box_top_is_exact() -> None:
    import trimesh

    box = trimesh.creation.box(extents=(0.4, 0.8, 0.1))
    box.apply_translation([-0.76, 0.0, 0.15])  # top face at z = 0.2
    flat = FlatSurface(0.2)
    rng = np.random.default_rng(5)
    m = 50
    p = np.stack(
        [rng.uniform(-0.9, -0.6, m), rng.uniform(-0.3, 0.3, m), rng.uniform(0.19, 0.21, m)], 1
    )
    a = tilted_axes(np.tile([0.0, 0.0, 1.0], (m, 1)), rng.uniform(0, 0.5, m), rng.uniform(0, 7, m))
    t = np.arange(m, dtype=float)
    mesh_path = SurfaceAlongPath.from_mesh(box.vertices, box.faces, t, p, a, back_off_m=0.05)
    exact = SurfaceAlongPath.from_surface(flat, t, p, a)
    np.testing.assert_allclose(mesh_path.depth_m, exact.depth_m, atol=1e-12)


def test_mesh_icosphere_against_the_sphere() -> None:
    import trimesh

    radius = 0.1
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    # Tips above the top of the sphere, axes straight down: the cap is z = √(R² - x² - y²).
    rng = np.random.default_rng(6)
    m = 40
    xy = rng.uniform(-0.03, 0.03, (m, 2))
    p = np.column_stack([xy, np.full(m, radius + 0.002)])
    a = np.tile([0.0, 0.0, -1.0], (m, 1))
    path = SurfaceAlongPath.from_mesh(
        sphere.vertices, sphere.faces, np.arange(m, dtype=float), p, a
    )
    exact = p[:, 2] - np.sqrt(radius**2 - (xy**2).sum(1))
    # A face inscribed in the sphere sags by at most r² / (2R), r = edge / √3 its circumradius:
    # edge² / (6R) radially, a little more seen vertically away from the pole.
    edge = float(sphere.edges_unique_length.max())
    assert np.abs(path.depth_m - exact).max() < edge**2 / (4 * radius)
    assert np.all(path.depth_m >= exact - 1e-12)  # the mesh lies inside the sphere


def test_mesh_miss_is_reported() -> None:
    vertices, faces = height_field_mesh(FlatSurface(), 0.1, (0.0, 0.2), (0.0, 0.2))
    p = np.array([[0.1, 0.1, 0.01], [1.0, 1.0, 0.01]])
    with pytest.raises(ValueError, match=r"^p_base_m\[1\]: the ray along axis_base\[1\] misses"):
        SurfaceAlongPath.from_mesh(vertices, faces, [0.0, 1.0], p, [0, 0, -1] * np.ones((2, 1)))


def test_mesh_checks_its_arrays() -> None:
    v = np.zeros((3, 3))
    with pytest.raises(ValueError, match=r"^mesh_faces must have shape \(F, 3\)"):
        SurfaceAlongPath.from_mesh(v, [[0, 1]], [0.0], [0, 0, 0], [0, 0, -1])
    with pytest.raises(ValueError, match=r"^mesh_faces must hold integer"):
        SurfaceAlongPath.from_mesh(v, [[0.0, 1.0, 2.0]], [0.0], [0, 0, 0], [0, 0, -1])
    with pytest.raises(ValueError, match=r"^mesh_faces must index mesh_vertices"):
        SurfaceAlongPath.from_mesh(v, [[0, 1, 3]], [0.0], [0, 0, 0], [0, 0, -1])
    with pytest.raises(ValueError, match=r"^back_off_m: must be positive"):
        SurfaceAlongPath.from_mesh(v, [[0, 1, 2]], [0.0], [0, 0, 0], [0, 0, -1], back_off_m=0.0)


def test_mesh_without_trimesh_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "trimesh", None)
    vertices, faces = height_field_mesh(FlatSurface(), 0.1, (0.0, 0.2), (0.0, 0.2))
    with pytest.raises(ImportError, match="pip install trimesh"):
        SurfaceAlongPath.from_mesh(vertices, faces, [0.0], [0.1, 0.1, 0.01], [0, 0, -1])
