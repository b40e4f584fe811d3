"""Tests of the fuzzy sign and the switching block (design.md section 10).

The reference is scikit-fuzzy's own Mamdani engine (skfuzzy.control) built
from the same sets and table; the filter is checked against the closed-form
response of w_c s / (s + w_c).
"""

import pickle
import warnings

import control as ct
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from flexforce.blocks import fuzzy
from flexforce.blocks.params import signals
from flexforce.blocks.fuzzy import (DEFAULT, INPUT_LABELS, OUTPUT_LABELS,
                                    FuzzyRules, SwitchingParams, fuzzy_sign,
                                    fuzzy_surface, skfuzzy_system, switching,
                                    switching_initial_state)

# design.md section 10, typed from its table (rows S, columns S').
DESIGN_TABLE = """
MN MN MN MN MN MN MN
MN MN MN MN SN SN SN
MN MN MN SN ZE ZE ZE
SN SN SN ZE SP SP SP
ZE ZE ZE SP MP MP MP
SP SP SP MP MP MP MP
MP MP MP MP MP MP MP
"""

GRID = np.linspace(-1.0, 1.0, 41)

# scikit-fuzzy 0.5 calls np.maximum with a positional out argument.
pytestmark = pytest.mark.filterwarnings(
    "ignore:Passing more than 2 positional:DeprecationWarning")


@pytest.fixture(scope="module")
def reference_system():
    """skfuzzy.control's default system, for scalar compute() calls
    (building one takes about a second)."""
    return skfuzzy_system()


def skfuzzy_reference(s_n, ds_n, rules=DEFAULT):
    """skfuzzy.control's output on arrays of inputs (its array mode)."""
    sim = skfuzzy_system(rules)
    sim.input["S_n"] = np.asarray(s_n, dtype=float).ravel()
    sim.input["dS_n"] = np.asarray(ds_n, dtype=float).ravel()
    sim.compute()
    return sim.output["sgn"].reshape(np.shape(s_n))


def skfuzzy_point(sim, s_n, ds_n):
    sim.input["S_n"] = s_n
    sim.input["dS_n"] = ds_n
    sim.compute()
    return sim.output["sgn"]


def test_default_is_design_section_10():
    table = tuple(tuple(row.split()) for row in DESIGN_TABLE.split("\n")
                  if row)
    assert DEFAULT.table == table
    assert tuple(DEFAULT.surface_sets) == INPUT_LABELS
    assert tuple(DEFAULT.derivative_sets) == INPUT_LABELS
    assert tuple(DEFAULT.output_sets) == OUTPUT_LABELS
    for k, label in zip(range(-3, 4), INPUT_LABELS):
        a, b, c = DEFAULT.surface_sets[label]
        assert b == pytest.approx(k / 3)
        assert a == pytest.approx(max(k / 3 - 1 / 3, -1))
        assert c == pytest.approx(min(k / 3 + 1 / 3, 1))
    for k, label in zip(range(-2, 3), OUTPUT_LABELS):
        assert DEFAULT.output_sets[label] == pytest.approx(
            (k / 2 - 0.5, k / 2, k / 2 + 0.5))
    universe = DEFAULT.universe("output")
    assert universe[0] == -1.5 and universe[-1] == 1.5


def test_kernel_equals_skfuzzy_on_grid(reference_system):
    s_n, ds_n = np.meshgrid(GRID, GRID, indexing="ij")
    reference = skfuzzy_reference(s_n, ds_n)
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n), reference,
                               rtol=0, atol=1e-9)
    # skfuzzy's scalar path (one compute() per point) agrees as well.
    for s, ds in [(0.07, -0.93), (0.5, 0.21), (-0.33, 0.6), (0.9, 0.9)]:
        assert fuzzy_surface(s, ds) == pytest.approx(
            skfuzzy_point(reference_system, s, ds), abs=1e-9)


def test_kernel_equals_skfuzzy_built_from_design_numbers():
    # The reference here is built from design.md section 10's numbers alone,
    # not from FuzzyRules (whose memberships() the kernel is packed from),
    # so a wrong set in the code cannot show up on both sides.
    import skfuzzy
    from skfuzzy import control as ctrl

    # design.md gives the universes ([-1, 1] for S_n and S'_n, [-1.5, 1.5]
    # for the output) but no sampling. These counts are FuzzyRules' defaults
    # in blocks/fuzzy.py (surface_universe = derivative_universe =
    # (-1, 1, 301), output_universe = (-1.5, 1.5, 121)): steps 1/150 and
    # 0.025 hold every breakpoint k/3 and c +/- 0.5.
    x_in = np.linspace(-1.0, 1.0, 301)
    x_out = np.linspace(-1.5, 1.5, 121)
    s_var = ctrl.Antecedent(x_in, "S_n")
    ds_var = ctrl.Antecedent(x_in, "dS_n")
    out_var = ctrl.Consequent(x_out, "sgn", defuzzify_method="centroid")
    in_labels = ["BN", "MN", "SN", "ZE", "SP", "MP", "BP"]
    out_labels = ["MN", "SN", "ZE", "SP", "MP"]
    # Input sets: triangles centred at k/3, half-width 1/3, shoulders at
    # +/-1 (BN = (-1, -1, -2/3), BP = (2/3, 1, 1)).
    for k, label in zip(range(-3, 4), in_labels):
        abc = [max(k / 3 - 1 / 3, -1.0), k / 3, min(k / 3 + 1 / 3, 1.0)]
        s_var[label] = skfuzzy.trimf(x_in, abc)
        ds_var[label] = skfuzzy.trimf(x_in, abc)
    # Output sets: full triangles centred at -1, -0.5, 0, 0.5, 1,
    # half-width 0.5.
    for centre, label in zip([-1.0, -0.5, 0.0, 0.5, 1.0], out_labels):
        out_var[label] = skfuzzy.trimf(
            x_out, [centre - 0.5, centre, centre + 0.5])
    # design.md's table, typed above (rows S_n, columns S'_n); it is also
    # design.md's formula clip(i + clip(j, -1, 1), -2, 2).
    table = [row.split() for row in DESIGN_TABLE.split("\n") if row]
    assert table == [
        [out_labels[2 + min(max(i + min(max(j, -1), 1), -2), 2)]
         for j in range(-3, 4)] for i in range(-3, 4)]
    rules = [ctrl.Rule(s_var[s_label] & ds_var[ds_label], out_var[o_label],
                       and_func=np.fmin, or_func=np.fmax)   # MIN-MAX
             for s_label, row in zip(in_labels, table)
             for ds_label, o_label in zip(in_labels, row)]
    system = ctrl.ControlSystem(rules)

    # A grid through the origin region, just either side of every set
    # boundary (+/-1/3, +/-2/3: where one set ends and the next peaks), the
    # crossings +/-1/6 and +/-1/2, and the layer's edge; plus both
    # diagonals off that grid. 361 + 42 points.
    axis = [0.0]
    for value in (0.03, 1 / 6, 1 / 3 - 4e-3, 1 / 3 + 4e-3, 0.5,
                  2 / 3 - 4e-3, 2 / 3 + 4e-3, 0.996, 1.0):
        axis += [value, -value]
    s_n, ds_n = (a.ravel() for a in np.meshgrid(axis, axis, indexing="ij"))
    line = np.linspace(-1.0, 1.0, 21)
    line = line + 0.013 * np.sin(np.pi * line)    # off the k/10 samples
    s_n = np.concatenate([s_n, line, line])
    ds_n = np.concatenate([ds_n, line, -line])

    # skfuzzy's array mode, one compute() for all points.
    sim = ctrl.ControlSystemSimulation(system)
    sim.input["S_n"] = s_n
    sim.input["dS_n"] = ds_n
    sim.compute()
    reference = sim.output["sgn"]
    assert reference.shape == s_n.shape
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n), reference,
                               rtol=0, atol=1e-9)
    assert abs(reference[0]) < 1e-12          # (0, 0), as design.md says
    # And skfuzzy's scalar path (one compute() a point) on a few of them.
    sim = ctrl.ControlSystemSimulation(system)
    for s, ds in [(0.03, -0.03), (-1 / 6, 0.5), (1 / 3 + 4e-3, 1 / 3 - 4e-3),
                  (-2 / 3 - 4e-3, 0.996), (0.996, -1.0), (-1.0, 0.03)]:
        sim.input["S_n"] = s
        sim.input["dS_n"] = ds
        sim.compute()
        assert fuzzy_surface(s, ds) == pytest.approx(sim.output["sgn"],
                                                     abs=1e-9)


def test_inputs_outside_universe_clip_like_skfuzzy(reference_system):
    for s, ds in [(1.7, -0.2), (-3.0, 2.5), (0.2, -9.0)]:
        assert fuzzy_surface(s, ds) == pytest.approx(
            skfuzzy_point(reference_system, s, ds), abs=1e-9)


def test_odd_symmetry_and_zero_at_origin():
    s_n, ds_n = np.meshgrid(GRID, GRID, indexing="ij")
    np.testing.assert_allclose(fuzzy_surface(-s_n, -ds_n),
                               -fuzzy_surface(s_n, ds_n), rtol=0, atol=1e-12)
    assert abs(fuzzy_surface(0.0, 0.0)) < 1e-12
    assert np.isnan(fuzzy_surface(np.nan, 0.0))


def test_exactly_unit_at_layer_edge_and_beyond():
    phi_s, phi_ds = 2e-3, 0.12
    rates = np.linspace(-0.5, 0.5, 11)
    for S in (phi_s, 1.5 * phi_s, 10.0):
        assert np.all(fuzzy_sign(S, rates, phi_s, phi_ds) == 1.0)
        assert np.all(fuzzy_sign(-S, rates, phi_s, phi_ds) == -1.0)


def test_broadcast_and_read_only_inputs_reach_the_kernels_as_writable_arrays():
    """One compilation of the batch loop whatever the caller's arrays are
    (numba compiles one per read-only flag), and no FutureWarning of
    numpy 1.26 for the flag of a broadcast view."""
    rates = np.linspace(-0.5, 0.5, 11)
    read_only = rates.copy()
    read_only.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        inside = [fuzzy_sign(1e-3, r, 2e-3, 0.12) for r in (rates, read_only)]
        surface = fuzzy_surface(0.5, np.broadcast_to(0.25, (3,)))
    expected = fuzzy_surface(0.5, np.clip(rates / 0.12, -1, 1))
    for value in inside:
        np.testing.assert_array_equal(value, expected)
    assert surface.shape == (3,)
    for kernel in (fuzzy._sign_batch, fuzzy._surface_batch):
        for signature in kernel.signatures:
            # The last argument is the packed rules, read-only by design.
            assert all(argument.mutable for argument in signature[:-1])


def test_surface_meets_sign_continuously():
    phi_s, phi_ds = 2e-3, 0.12
    rates = np.linspace(-0.5, 0.5, 11)
    # The saturated BN and BP rows fire MN or MP alone, a symmetric
    # triangle whose centroid is its centre.
    np.testing.assert_allclose(fuzzy_surface(1.0, rates / phi_ds), 1.0,
                               rtol=0, atol=1e-12)
    inside = fuzzy_sign(phi_s * (1 - 1e-9), rates, phi_s, phi_ds)
    np.testing.assert_allclose(inside, 1.0, rtol=0, atol=1e-7)
    inside = fuzzy_sign(-phi_s * (1 - 1e-9), rates, phi_s, phi_ds)
    np.testing.assert_allclose(inside, -1.0, rtol=0, atol=1e-7)


def test_fuzzy_sign_normalises_and_clips():
    S = np.array([-1.5e-3, -2e-4, 0.0, 7e-4, 1.9e-3])
    dS = np.array([0.3, -0.05, 0.01, -0.2, 0.02])
    expected = fuzzy_surface(S / 2e-3, np.clip(dS / 0.12, -1, 1))
    np.testing.assert_array_equal(fuzzy_sign(S, dS, 2e-3, 0.12), expected)
    # phi_s and phi_ds broadcast along the last axis, one per joint, over
    # a leading batch axis.
    phi_s, phi_ds = np.array([1e-3, 2e-3, 4e-3]), np.array([0.05, 0.12, 0.4])
    S, dS = S[:3] * [[1.0], [0.5]], dS[:3] * [[1.0], [-2.0]]
    per_joint = fuzzy_sign(S, dS, phi_s, phi_ds)
    assert per_joint.shape == (2, 3)
    for batch, joint in np.ndindex(2, 3):
        S_n, dS_n = S[batch, joint] / phi_s[joint], dS[batch, joint]
        expected = np.sign(S_n) if abs(S_n) >= 1 else fuzzy_surface(
            S_n, np.clip(dS_n / phi_ds[joint], -1.0, 1.0))
        assert per_joint[batch, joint] == expected


def test_rate_is_clipped_at_one_when_the_derivative_universe_is_wider():
    """design.md: S'_n = clip(S' / phi_dS, -1, 1), not clipped at the
    universe's edge: derivative sets stretched to [-2, 2] see S'_n = 1 for
    any rate beyond phi_dS."""
    stretched = {label: tuple(2.0 * np.array(triangle))
                 for label, triangle in DEFAULT.derivative_sets.items()}
    wide = FuzzyRules(derivative_sets=stretched,
                      derivative_universe=(-2.0, 2.0, 301))
    S, phi_s, phi_ds = 0.4e-3, 2e-3, 0.12
    rates = np.array([1.5, 2.0, -3.0]) * phi_ds
    at_edge = fuzzy_surface(S / phi_s, np.sign(rates), wide)
    np.testing.assert_array_equal(fuzzy_sign(S, rates, phi_s, phi_ds, wide),
                                  at_edge)
    # ... which the stretched sets tell apart from S'_n = 1.5 or 2.
    assert np.all(np.abs(fuzzy_surface(S / phi_s, rates[:2] / phi_ds, wide)
                         - at_edge[:2]) > 1e-3)


def test_near_origin_slope_matches_skfuzzy(reference_system):
    # design.md: near the origin f is about 2.24 per unit of S_n or S'_n.
    h = 5e-3
    sim = reference_system
    for direction in ((1.0, 0.0), (0.0, 1.0)):
        plus, minus = np.multiply(direction, h), np.multiply(direction, -h)
        reference = (skfuzzy_point(sim, *plus)
                     - skfuzzy_point(sim, *minus)) / (2 * h)
        slope = (fuzzy_surface(*plus) - fuzzy_surface(*minus)) / (2 * h)
        assert slope == pytest.approx(reference, abs=1e-6)
        assert reference == pytest.approx(2.24, abs=0.05)


def table_centres(rules):
    """Output at every pair of input-set peaks: the centre of the one set
    that the table names there (a lone clipped symmetric triangle)."""
    return np.array([[rules.output_sets[label][1] for label in row]
                     for row in rules.table])


def test_table_decides_the_output_at_set_peaks():
    peaks = np.arange(-3, 4) / 3
    s_n, ds_n = np.meshgrid(peaks, peaks, indexing="ij")
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n),
                               table_centres(DEFAULT), rtol=0, atol=1e-12)


def test_user_table_changes_result_as_the_table_says():
    table = [list(row) for row in DEFAULT.table]
    table[4] = ["ZE"] * 7                      # S_n is SP -> output ZE
    table[3][5] = "MN"
    rules = FuzzyRules(table=table)
    peaks = np.arange(-3, 4) / 3
    s_n, ds_n = np.meshgrid(peaks, peaks, indexing="ij")
    surface = fuzzy_surface(s_n, ds_n, rules)
    np.testing.assert_allclose(surface, table_centres(rules), rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(surface[4], 0.0, rtol=0, atol=1e-12)
    assert surface[3, 5] == pytest.approx(-1.0, abs=1e-12)
    # Between the peaks the edited table still matches skfuzzy built from it.
    s_n, ds_n = np.meshgrid(GRID[::4], GRID[::4], indexing="ij")
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n, rules),
                               skfuzzy_reference(s_n, ds_n, rules),
                               rtol=0, atol=1e-9)


def test_user_sets_and_universes_match_skfuzzy():
    # Three sets per input, off-grid breakpoints, a coarse odd universe.
    rules = FuzzyRules(
        surface_sets={"N": (-1, -1, 0.1), "Z": (-0.7, 0.05, 0.8),
                      "P": (-0.1, 1, 1)},
        derivative_sets={"N": (-2, -2, 0), "Z": (-1.3, 0, 1.1),
                         "P": (0, 2, 2)},
        output_sets={"neg": (-1.2, -0.8, 0.1), "zero": (-0.4, 0.0, 0.3),
                     "pos": (-0.05, 0.9, 1.3)},
        table=[["neg", "neg", "zero"], ["neg", "zero", "pos"],
               ["zero", "pos", "pos"]],
        surface_universe=(-1, 1, 37), derivative_universe=(-2, 2, 51),
        output_universe=(-1.3, 1.4, 47))
    s_n = np.linspace(-1, 1, 15)
    s_n, ds_n = np.meshgrid(s_n, 2 * s_n + 0.013, indexing="ij")
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n, rules),
                               skfuzzy_reference(s_n, ds_n, rules),
                               rtol=0, atol=1e-9)


def level_inputs(sets, low, high):
    """Inputs at which one of `sets` has membership exactly 0.5 or 1, or
    is barely nonzero: clip levels on a set's vertex or a sample."""
    values = []
    for a, b, c in sets.values():
        for level in (1e-17, 1e-9, 0.5, 1.0):
            values += [a + level * (b - a), c - level * (c - b)]
    return np.unique(np.clip(values, low, high))


def test_overlapping_shoulder_output_sets_match_skfuzzy():
    # Three output sets overlap at 0.05..0.2 (up to four where R begins),
    # so the max passes between three clipped sets; L is a shoulder at the
    # universe's start, C one inside it, R peaks beyond its end, A's peak
    # lies between samples.
    rules = FuzzyRules(
        surface_sets={"N": (-1, -1, 0.3), "Z": (-0.8, 0.1, 0.9),
                      "P": (-0.2, 1, 1)},
        derivative_sets={"N": (-1, -1, 0.2), "Z": (-0.6, -0.05, 0.7),
                         "P": (-0.3, 1, 1)},
        output_sets={"L": (-1.5, -1.5, 0.2), "A": (-0.6, 0.013, 0.77),
                     "B": (-0.31, 0.2, 0.41), "C": (0.05, 0.05, 1.0),
                     "R": (0.3, 1.9, 2.2)},
        table=[["L", "A", "B"], ["A", "B", "C"], ["B", "C", "R"]],
        output_universe=(-1.5, 1.5, 83))
    rng = np.random.default_rng(3)
    s_n = np.concatenate([rng.uniform(-1, 1, 150),
                          level_inputs(rules.surface_sets, -1, 1)])
    ds_n = np.concatenate([rng.uniform(-1, 1, 150),
                           level_inputs(rules.derivative_sets, -1, 1)])
    s_n, ds_n = (a.ravel() for a in np.meshgrid(s_n, ds_n[::4],
                                                 indexing="ij"))
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n, rules),
                               skfuzzy_reference(s_n, ds_n, rules),
                               rtol=0, atol=1e-9)


def test_max_through_three_sets_between_vertices_matches_skfuzzy():
    # Wide sets: where C is clipped flat between A falling and B rising,
    # the max passes A -> C -> B with no vertex of any set in between.
    rules = FuzzyRules(
        surface_sets={"U": (-3, 0, 3), "V": (-1, -1, 1)},
        derivative_sets={"W": (-3, 0, 3), "X": (-1, 1, 1)},
        output_sets={"A": (-1.5, -1.5, 1.5), "B": (-1.5, 1.5, 1.5),
                     "C": (-1.5, 0.0, 1.5)},
        table=[["A", "B"], ["C", "C"]], output_universe=(-1.5, 1.5, 61))
    s_n, ds_n = np.meshgrid(np.linspace(-0.6, 0.0, 13),
                            np.linspace(0.5, 1.0, 11), indexing="ij")
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n, rules),
                               skfuzzy_reference(s_n, ds_n, rules),
                               rtol=0, atol=1e-9)


def test_many_narrow_output_sets_match_skfuzzy():
    # 28 output sets, their peaks off the samples, each overlapping its
    # neighbours.
    sets = {f"o{k}": (-1.5 + 0.1 * k, -1.45 + 0.1 * k + 0.013 * (k % 3),
                      -1.3 + 0.1 * k) for k in range(28)}
    names = list(sets)
    rules = FuzzyRules(output_sets=sets, table=[
        [names[(4 * i + 3 * j) % 28] for j in range(7)] for i in range(7)])
    rng = np.random.default_rng(4)
    s_n, ds_n = rng.uniform(-1, 1, (2, 300))
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n, rules),
                               skfuzzy_reference(s_n, ds_n, rules),
                               rtol=0, atol=1e-9)


def test_default_sampling_is_close_to_continuous_inference():
    fine = FuzzyRules(output_universe=(-1.5, 1.5, 3001))
    s_n, ds_n = np.meshgrid(GRID, GRID + 0.0123, indexing="ij")
    np.testing.assert_allclose(fuzzy_surface(s_n, ds_n),
                               fuzzy_surface(s_n, ds_n, fine),
                               rtol=0, atol=4e-4)


@pytest.mark.parametrize("changes, words", [
    (dict(table=[["ZE"] * 7] * 6), ["FuzzyRules.table", "7 rows", "(6, 7)"]),
    (dict(table=[["ZE"] * 7] * 6 + [["ZE"] * 6]),
     ["FuzzyRules.table", "7 output labels"]),
    (dict(table=[["ZE"] * 7] * 3 + [["ZE"] * 3 + ["XX"] + ["ZE"] * 3]
          + [["ZE"] * 7] * 3),
     ["FuzzyRules.table[3][3]", "'XX'", "'MN', 'SN', 'ZE', 'SP', 'MP'"]),
    (dict(output_sets={"ZE": (0.5, 0.0, 1.0)}),
     ["FuzzyRules.output_sets['ZE']", "a <= b <= c", "(0.5, 0.0, 1.0)"]),
    (dict(output_sets={"ZE": (3.0, 4.0, 5.0)}),
     ["FuzzyRules.output_sets['ZE']", "zero at every sample"]),
    (dict(surface_sets=[("BN", (-1, -1, 0))]),
     ["FuzzyRules.surface_sets", "dict"]),
    (dict(output_universe=(1.5, -1.5, 121)),
     ["FuzzyRules.output_universe", "low < high", "(1.5, -1.5, 121)"]),
    (dict(surface_universe=(-1, 1, 2.5)),
     ["FuzzyRules.surface_universe", "integer count"]),
])
def test_bad_rules_are_rejected(changes, words):
    with pytest.raises(ValueError) as error:
        FuzzyRules(**changes)
    for word in words:
        assert word in str(error.value)


@pytest.mark.parametrize("changes, words", [
    (dict(stc_sign="tanh"), ["stc_sign", "'sign', 'sat', 'fuzzy'", "'tanh'"]),
    (dict(stc_phi=0.0), ["stc_phi", "> 0", "0.0"]),
    (dict(fuzzy_phi_s=-2e-3), ["fuzzy_phi_s", "> 0"]),
    (dict(fuzzy_phi_ds=[0.1, 0.0, 0.1]), ["fuzzy_phi_ds", "> 0"]),
    (dict(fuzzy_derivative_bandwidth=[1e3, 1e3]),
     ["fuzzy_derivative_bandwidth", "3 numbers"]),
    (dict(fuzzy_rules="default"), ["fuzzy_rules", "FuzzyRules"]),
])
def test_bad_switching_params_are_rejected(changes, words):
    with pytest.raises(ValueError) as error:
        SwitchingParams(**changes)
    for word in words:
        assert word in str(error.value)


def test_fuzzy_sign_rejects_widths_that_switching_params_rejects():
    with pytest.raises(ValueError,
                       match="phi_s: must be finite and > 0, got 0"):
        fuzzy_sign(0.1, 0.0, 0.0, 0.12)
    with pytest.raises(ValueError, match="phi_ds: must be finite and > 0"):
        fuzzy_sign(0.1, 0.0, 2e-3, [0.1, -0.1])
    # An infinite phi_S would give S_n = 0 for every S: the sign of
    # nothing. SwitchingParams refuses it too.
    with pytest.raises(ValueError, match=r"phi_s: .* got \[0.002, inf\]"):
        fuzzy_sign(1e-3, 0.0, [2e-3, np.inf], 0.12)
    with pytest.raises(ValueError, match="phi_ds: .* got nan"):
        fuzzy_sign(1e-3, 0.0, 2e-3, np.nan)
    with pytest.raises(ValueError, match="phi_ds: .* got 'wide'"):
        fuzzy_sign(1e-3, 0.0, 2e-3, "wide")
    with pytest.raises(ValueError, match="rules: must be a FuzzyRules"):
        fuzzy_surface(0.1, 0.0, rules=DEFAULT.table)


def test_switching_params_pack():
    params = SwitchingParams(stc_sign="sat", stc_phi=[1e-3, 2e-3, 3e-3])
    packed = params.pack()
    layout = SwitchingParams.layout
    assert packed[layout.slice("stc_sign")][0] == 1.0
    np.testing.assert_array_equal(packed[layout.slice("stc_phi")],
                                  [1e-3, 2e-3, 3e-3])
    np.testing.assert_array_equal(packed[layout.size:], DEFAULT.as_array())
    assert set(params.flat()) == {
        "stc_sign", "stc_phi", "fuzzy_phi_s", "fuzzy_phi_ds",
        "fuzzy_derivative_bandwidth", "fuzzy_rules"}


def test_switching_modes_through_params():
    block = switching()
    assert block.input_labels == ["S[0]", "S[1]", "S[2]"]
    assert block.output_labels == ["sgn[0]", "sgn[1]", "sgn[2]",
                                   "dS[0]", "dS[1]", "dS[2]"]
    S = np.array([-1.5e-3, 4e-4, 3e-3])
    xi = S - np.array([2e-5, -1e-4, 0.0])        # dS = w_c (S - xi)
    dS = 1000.0 * (S - xi)
    y = block.output(0.0, xi, S)
    np.testing.assert_allclose(y[3:], dS, rtol=1e-12)
    np.testing.assert_array_equal(y[:3], fuzzy_sign(S, dS, 2e-3, 0.12))
    y = block.output(0.0, xi, S, params={"stc_sign": "sat", "stc_phi": 1e-3})
    np.testing.assert_array_equal(y[:3], np.clip(S / 1e-3, -1, 1))
    y = block.output(0.0, xi, S, params={"stc_sign": "sign"})
    np.testing.assert_array_equal(y[:3], np.sign(S))
    edges = np.array([0.0, np.nan, -2.0])      # np.sign keeps 0 and NaN
    y = block.output(0.0, edges, edges, params={"stc_sign": "sign"})
    np.testing.assert_array_equal(y[:3], np.sign(edges))
    np.testing.assert_allclose(block.dynamics(0.0, xi, S), dS, rtol=1e-12)


def test_each_joint_switches_with_its_own_widths():
    """One value per joint for every width and bandwidth, and the sat width
    apart from the fuzzy one: each joint must read its own entries."""
    stc_phi = np.array([1e-3, 2e-3, 4e-3])
    phi_s = np.array([3e-3, 1.5e-3, 5e-3])
    phi_ds = np.array([0.05, 0.12, 0.3])
    bandwidth = np.array([800.0, 1000.0, 1500.0])
    block = switching(stc_phi=stc_phi, fuzzy_phi_s=phi_s,
                      fuzzy_phi_ds=phi_ds,
                      fuzzy_derivative_bandwidth=bandwidth)
    S = np.array([1.2e-3, -0.9e-3, 2.5e-3])       # inside each fuzzy layer
    xi = S - np.array([2e-5, 6e-5, -1e-4])
    dS = bandwidth * (S - xi)
    y = block.output(0.0, xi, S)
    np.testing.assert_allclose(y[3:], dS, rtol=1e-12)
    for i in range(3):
        # design.md section 10, by hand: S_n = S / phi_S inside the layer.
        expected = fuzzy_surface(S[i] / phi_s[i],
                                 np.clip(dS[i] / phi_ds[i], -1.0, 1.0))
        assert y[i] == pytest.approx(float(expected), abs=1e-15)
    y = block.output(0.0, xi, S, params={"stc_sign": "sat"})
    np.testing.assert_allclose(y[:3], np.clip(S / stc_phi, -1.0, 1.0),
                               rtol=1e-15)
    np.testing.assert_allclose(block.dynamics(0.0, xi, S), dS, rtol=1e-12)


def simulate_filter(time, S, bandwidth):
    block = switching(fuzzy_derivative_bandwidth=bandwidth)
    response = ct.input_output_response(
        block, time, S, X0=switching_initial_state(S[:, 0]),
        solve_ivp_method="LSODA",
        solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-13))
    return response.outputs[3:]


def test_linearised_filter_is_w_s_over_s_plus_w():
    """python-control's linearisation of the block, reduced to S[i] ->
    dS[i], against its own tf(w_c s / (s + w_c)); inside the sat layer
    the block is linear, sgn = S / stc_phi."""
    bandwidth = np.array([1000.0, 500.0, 2000.0])
    stc_phi = np.array([2e-3, 1e-3, 4e-3])
    block = switching(stc_sign="sat", stc_phi=stc_phi,
                      fuzzy_derivative_bandwidth=bandwidth)
    S0 = np.array([4e-4, -3e-4, 1e-4])
    linear = ct.linearize(block, S0, S0)
    frequencies = 1j * np.logspace(0, 5, 11)
    for i in range(3):
        # (minreal of a StateSpace needs slycot; of a tf it does not.)
        estimate = ct.minreal(ct.ss2tf(linear[3 + i, i]), verbose=False)
        expected = ct.tf([bandwidth[i], 0.0], [1.0, bandwidth[i]])
        assert len(estimate.den[0][0]) == 2            # first order
        np.testing.assert_allclose(ct.poles(estimate), [-bandwidth[i]],
                                   rtol=1e-6)
        np.testing.assert_allclose(estimate(frequencies),
                                   expected(frequencies), rtol=1e-6)
    np.testing.assert_allclose(linear.D[:3], np.diag(1.0 / stc_phi),
                               rtol=1e-6)
    assert np.all(linear.C[:3] == 0.0)
    # Each joint's estimate depends on its own S only.
    off_diagonal = ~np.eye(3, dtype=bool)
    for matrix in (linear.A, linear.B, linear.C[3:], linear.D[3:]):
        assert np.all(matrix[off_diagonal] == 0.0)


def test_sampled_filter_is_python_controls_euler_discretisation():
    """Sampled by the compiled engine (a digital controller, see
    realism_blocks), the filter is the forward-Euler discretisation
    (control.sample_system(method="euler")) of w_c s / (s + w_c): pole
    1 - w_c T_s, here 0.4 (smooth), 0 (the backward difference) and -0.5
    (alternating, still stable)."""
    from flexforce.analysis.engine import compile_diagram
    from flexforce.blocks.reference import circle

    period, dt = 1e-3, 1e-4
    bandwidth = np.array([600.0, 1000.0, 1500.0])
    block = switching(stc_sign="sat", fuzzy_derivative_bandwidth=bandwidth)
    # The circle's moving coordinates (the default circle lies in y-z).
    feeds = ["p_d[1]", "p_d[2]", "dp_d[1]"]
    diagram = ct.interconnect(
        [circle(), block],
        connections=[[f"sign.S[{i}]", f"reference.{feed}"]
                     for i, feed in enumerate(feeds)],
        outlist=[f"sign.dS[{i}]" for i in range(3)]
        + [f"reference.{feed}" for feed in feeds],
        outputs=signals("dS") + signals("S"), check_unused=False)
    S0 = diagram.output(0.0, np.zeros(diagram.nstates), [])[3:]
    result = compile_diagram(diagram, announce=False).simulate(
        0.1, dt=dt, x0=switching_initial_state(S0),
        sample_periods={"sign": period})
    every = round(period / dt)
    samples = result.outputs[0][::every]
    for i in range(3):
        continuous = ct.ss(-bandwidth[i], bandwidth[i], -bandwidth[i],
                           bandwidth[i])
        discrete = ct.sample_system(continuous, period, method="euler")
        expected = ct.forced_response(
            discrete, T=result.time[::every], U=samples[:, 3 + i],
            X0=S0[i]).outputs
        scale = np.abs(expected).max()
        assert scale > 1e-5
        np.testing.assert_allclose(samples[:, i], expected, rtol=0,
                                   atol=1e-9 * scale)
        # Held between the samples.
        held = result.outputs[0][:-1, i].reshape(-1, every)
        assert np.all(held == held[:, :1])


def test_filtered_derivative_of_a_ramp():
    bandwidth = np.array([1000.0, 500.0, 2000.0])
    slope = np.array([0.4, -1.3, 2.0])
    offset = np.array([0.0, 2e-3, -1e-3])
    time = np.linspace(0.0, 0.02, 401)
    S = offset[:, None] + slope[:, None] * time
    dS = simulate_filter(time, S, bandwidth)
    # xi(0) = S(0): dS = a (1 - exp(-w_c t)), which reaches the slope with
    # the time constant 1 / w_c.
    expected = slope[:, None] * (1 - np.exp(-bandwidth[:, None] * time))
    np.testing.assert_allclose(dS, expected, rtol=0, atol=1e-6)
    assert np.all(dS[:, 0] == 0.0)


def test_filtered_derivative_of_a_sine():
    bandwidth, omega, amplitude = 1000.0, 2 * np.pi * 50, 1e-3
    time = np.linspace(0.0, 0.03, 1201)
    S = np.tile(amplitude * np.sin(omega * time), (3, 1))
    dS = simulate_filter(time, S, bandwidth)
    # xi' = w_c (A sin wt - xi), xi(0) = 0, solved in closed form.
    scale = amplitude * bandwidth / (bandwidth ** 2 + omega ** 2)
    xi = scale * (bandwidth * np.sin(omega * time)
                  - omega * np.cos(omega * time)
                  + omega * np.exp(-bandwidth * time))
    expected = bandwidth * (S[0] - xi)
    peak = amplitude * omega
    for joint in range(3):
        np.testing.assert_allclose(dS[joint], expected, rtol=0,
                                   atol=2e-4 * peak)
    # In steady state the estimate lags S' by atan(w / w_c).
    steady = time > 0.01
    lag = np.arctan(omega / bandwidth)
    gain = bandwidth / np.hypot(bandwidth, omega)
    np.testing.assert_allclose(
        dS[0, steady], peak * gain * np.cos(omega * time[steady] - lag),
        rtol=0, atol=2e-4 * peak)


def test_rules_equal_when_they_pack_alike():
    assert FuzzyRules() == DEFAULT and hash(FuzzyRules()) == hash(DEFAULT)
    reversed_sets = dict(reversed(list(DEFAULT.surface_sets.items())))
    assert FuzzyRules(surface_sets=reversed_sets) != DEFAULT


def test_rules_are_read_only_and_pickle():
    with pytest.raises(TypeError, match="read-only"):
        DEFAULT.output_sets["ZE"] = (-1.0, 0.0, 1.0)
    params = SwitchingParams(stc_sign="sat")
    copy = pickle.loads(pickle.dumps(params))
    np.testing.assert_array_equal(copy.pack(), params.pack())
    assert copy.fuzzy_rules == DEFAULT


def _universes(min_count, max_count):
    """(low, high, count) with a span of 0.5 to 4 around zero."""
    return st.tuples(st.floats(-2.0, -0.25), st.floats(0.25, 2.0),
                     st.integers(min_count, max_count))


@st.composite
def _triangle(draw, universe):
    """A triangle (a, b, c) on `universe`: vertices on samples or off them,
    shoulders and a == b or b == c, up to half a span past either end,
    or narrower than a sample step."""
    low, high, count = universe
    grid = np.linspace(low, high, count)
    span, step = high - low, (high - low) / (count - 1)
    point = st.one_of(st.sampled_from(list(grid)),
                      st.floats(low - 0.5 * span, high + 0.5 * span))
    kind = draw(st.sampled_from(["free", "left shoulder", "right shoulder",
                                 "narrow"]))
    if kind == "narrow":
        k = draw(st.integers(0, count - 1))
        a = grid[k] - draw(st.floats(0.01, 1.5)) * step
        c = grid[k] + draw(st.floats(0.01, 1.5)) * step
        b = draw(st.one_of(st.just(grid[k]), st.floats(a, c)))
        return a, b, c
    a, b, c = sorted(draw(point) for _ in range(3))
    if kind == "left shoulder":
        b = a
    elif kind == "right shoulder":
        b = c
    return a, b, c


@st.composite
def _sets(draw, universe, prefix, min_sets, max_sets):
    """min_sets to max_sets valid triangles, each nonzero at some sample
    (what FuzzyRules accepts), labelled prefix0, prefix1, ..."""
    import skfuzzy
    grid = np.linspace(*universe)
    n_sets = draw(st.integers(min_sets, max_sets))
    sets = {}
    for k in range(n_sets):
        a, b, c = draw(_triangle(universe).filter(
            lambda abc: abc[0] < abc[2]
            and np.any(skfuzzy.trimf(grid, abc) > 0)))
        sets[f"{prefix}{k}"] = (a, b, c)
    return sets


@st.composite
def _random_rules(draw):
    universes = [draw(_universes(5, 61)), draw(_universes(5, 61)),
                 draw(_universes(11, 201))]
    surface = draw(_sets(universes[0], "s", 2, 5))
    derivative = draw(_sets(universes[1], "d", 2, 5))
    output = draw(_sets(universes[2], "o", 2, 6))
    labels = list(output)
    table = [[draw(st.sampled_from(labels)) for _ in derivative]
             for _ in surface]
    return FuzzyRules(surface_sets=surface, derivative_sets=derivative,
                      output_sets=output, table=table,
                      surface_universe=universes[0],
                      derivative_universe=universes[1],
                      output_universe=universes[2])


def _input_values(draw, sets, universe, n_points):
    """Inputs anywhere in (and a little past) the universe, on its samples,
    on set vertices, and where a set is exactly 0.5 or barely nonzero."""
    low, high, count = universe
    grid = np.linspace(low, high, count)
    special = [v for a, b, c in sets.values()
               for v in (a, b, c, a + 0.5 * (b - a), c - 0.5 * (c - b),
                         a + 1e-12 * (b - a))]
    value = st.one_of(st.floats(low - 0.1, high + 0.1),
                      st.sampled_from(list(grid)), st.sampled_from(special))
    return [draw(value) for _ in range(n_points)]


@settings(max_examples=30)
@given(rules=_random_rules(), data=st.data())
def test_random_rules_match_skfuzzy(rules, data):
    s_n = _input_values(data.draw, rules.surface_sets,
                        rules.surface_universe, 4)
    ds_n = _input_values(data.draw, rules.derivative_sets,
                         rules.derivative_universe, 4)
    import skfuzzy
    sim = skfuzzy_system(rules)
    # Uncached: on a repeated input scikit-fuzzy restores its last output,
    # stale where no rule fires there.
    sim.cache = False
    low, high, _ = rules.output_universe
    surface = rules.memberships("surface").values()
    derivative = rules.memberships("derivative").values()
    for s, ds in zip(s_n, ds_n):
        sim.input["S_n"], sim.input["dS_n"] = s, ds
        sim.compute()
        # Where no rule fires scikit-fuzzy (lenient by default) gives no
        # output; the kernel gives 0.
        reference = sim.output.get("sgn", 0.0)
        # scikit-fuzzy rounds the crossing of a clip level and then samples
        # the set there, which puts an error of about eps into the height
        # of that set's clipped plateau; on an aggregate of height l that
        # moves the centroid by ~eps span / l (test_tiny_clip_level_...).
        s_in = np.clip(s, *rules.surface_universe[:2])
        ds_in = np.clip(ds, *rules.derivative_universe[:2])
        largest = max(min(skfuzzy.interp_membership(
            rules.universe("surface"), mf_s, s_in), skfuzzy.interp_membership(
            rules.universe("derivative"), mf_ds, ds_in))
            for mf_s in surface for mf_ds in derivative)
        atol = 1e-9 + 2 * np.finfo(float).eps * (high - low) / max(
            largest, np.finfo(float).tiny)
        assert fuzzy_surface(s, ds, rules) == pytest.approx(reference,
                                                            abs=atol)


def test_tiny_clip_level_gives_the_flat_plateaus_centroid():
    # Found by test_random_rules_match_skfuzzy, minimised. At s_n = -1 +
    # 1e-13 the one rule fires at l = 2.0e-13; the clipped shoulder L is a
    # plateau of height l on [-1, x_c], x_c = -0.92 - 0.08 l where L falls
    # through l, then a triangle of width 0.08 l: the centroid is -0.96 to
    # within 1e-14. scikit-fuzzy is 1.1e-5 off here: it rounds x_c and then
    # reads L's interpolant there, 1.7e-3 below l, which slants its
    # plateau (the allowance of test_random_rules_match_skfuzzy).
    rules = FuzzyRules(surface_sets={"N": (-1.0, -0.5, -0.5)},
                       derivative_sets={"N": (-1.0, -1.0, 0.5)},
                       output_sets={"L": (-1.0, -1.0, -0.92)},
                       table=[["L"]], surface_universe=(-1.0, 1.0, 5),
                       derivative_universe=(-1.0, 2.0, 5),
                       output_universe=(-1.0, 1.0, 26))
    s_n = -1 + 1e-13
    assert fuzzy_surface(s_n, 0.0, rules) == pytest.approx(-0.96, abs=1e-12)


def test_arguments_that_do_not_broadcast_are_named_with_their_shapes():
    with pytest.raises(ValueError, match=r"^S, dS, phi_s, phi_ds: must "
                                         r"broadcast together, got shapes S "
                                         r"\(2,\), dS \(3,\), phi_s \(\), "
                                         r"phi_ds \(\)$"):
        fuzzy_sign(np.zeros(2), np.zeros(3), 1e-3, 0.1)
    with pytest.raises(ValueError, match=r"^s_n, ds_n: must broadcast"):
        fuzzy_surface(np.zeros((2, 3)), np.zeros(2))
