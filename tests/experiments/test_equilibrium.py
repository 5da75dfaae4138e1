"""The zipper merge at the feedback equilibrium (both agents play one risk-sensitive game, noise
sampled): determinism, the strategy reproducing its own path without noise, the mirror symmetry of
the scene, the worst-case theta bound, and the experiment's analysis on the tiny grid."""

import itertools
import math
from dataclasses import astuple, replace

import numpy as np
import pytest

from riskgame.experiments.equilibrium import (
    ZipperMerge,
    merge_game,
    sample_run,
    separation_share,
    simulate_merge,
    solve_equilibrium,
    worst_case_bound,
)
from riskgame.planner.risk_scale import RiskScale, direction, scene_bound, seeking_reach
from riskgame.solvers.lq_game import BreakdownError
from riskgame.solvers.riccati import riccati_pass

CONTESTED = ZipperMerge(offset_m=1.5)  # the two reach the merge point nearly together


def test_same_seed_same_runs_other_seed_other_noise():
    a = simulate_merge(1.0, -1.0, 3, CONTESTED, samples=2)
    b = simulate_merge(1.0, -1.0, 3, CONTESTED, samples=2)
    c = simulate_merge(1.0, -1.0, 4, CONTESTED, samples=2)
    assert [astuple(o) for o in a] == [astuple(o) for o in b]
    assert a[0].min_box_distance_m != c[0].min_box_distance_m
    assert a[0].min_box_distance_m != a[1].min_box_distance_m  # two draws of one run differ
    assert a[0].expected_min_box_distance_m == c[0].expected_min_box_distance_m  # the equilibrium is noise-free
    assert a[0].steps == CONTESTED.steps and a[0].converged


def test_without_noise_the_feedback_strategy_follows_its_own_nominal_path():
    """Noise off: both agents following the feedback strategy drive exactly the equilibrium's
    nominal path (the deviation the gains act on stays 0), so observed = expected."""
    quiet = replace(CONTESTED, accel_std=0.0, lat_accel_std=0.0)
    game = merge_game(quiet)
    eq, _ = solve_equilibrium(game, (3.0, -3.0))
    X, U = sample_run((eq, eq), game, quiet, np.random.default_rng(0))
    np.testing.assert_allclose(X, eq.X, atol=1e-9)
    np.testing.assert_allclose(U, eq.U, atol=1e-9)
    out = simulate_merge(3.0, -3.0, 0, quiet)[0]
    assert out.min_box_distance_m == pytest.approx(out.expected_min_box_distance_m, abs=1e-9)
    assert out.agent1_yields == out.expected_agent1_yields


@pytest.mark.parametrize("thetas", [(5.0, -3.0), (-1.0, 3.0)])
def test_mirroring_the_scene_swaps_the_agents(thetas):
    """y -> -y with the thetas swapped and the offset negated is the same merge with the agents'
    roles exchanged: the same minimum distance, the other agent passes first, the shares swap."""
    setup = ZipperMerge(offset_m=2.0, accel_std=0.0, lat_accel_std=0.0)
    mirror = replace(setup, offset_m=-2.0)
    a = simulate_merge(thetas[0], thetas[1], 0, setup)[0]
    b = simulate_merge(thetas[1], thetas[0], 0, mirror)[0]
    assert a.expected_min_box_distance_m == pytest.approx(b.expected_min_box_distance_m, abs=1e-6)
    assert a.expected_agent1_yields != b.expected_agent1_yields
    assert a.agent1_share == pytest.approx(1.0 - b.agent1_share, abs=1e-6)


def test_theta_changes_the_equilibrium_and_never_breaks_down_on_the_scale():
    """On the scene's scale no |theta| <= 5 pair breaks down (no shrink), and the risk attitude
    moves the equilibrium: the averse agent makes more of the room than the seeking one."""
    game = merge_game(CONTESTED)
    neutral = None
    eqs = {}
    for pair in itertools.product((-5.0, 5.0), repeat=2):
        eqs[pair], neutral = solve_equilibrium(game, pair, neutral=neutral)
        assert eqs[pair].shrunk == () and eqs[pair].converged
        averse = np.array(pair) > 0  # inside the bound; the seeking side may reach beyond it
        reach = np.where(averse, 1.0, seeking_reach(RiskScale()) * (1 + 1e-12))
        assert np.all(np.abs(eqs[pair].theta_game) < reach * eqs[pair].bound)
    assert np.max(np.abs(eqs[(5.0, 5.0)].U - eqs[(-5.0, -5.0)].U)) > 0.1  # [m/s2]
    share_averse = separation_share(eqs[(5.0, -5.0)].X, CONTESTED)
    share_seeking = separation_share(eqs[(-5.0, 5.0)].X, CONTESTED)
    assert share_averse > share_seeking


def test_worst_case_bound_holds_for_every_sign_pattern_and_is_tight():
    """At theta* every pattern of averse / seeking players at the ends of the range (+theta*,
    -reach / rho theta*: the ratio of +-5 on the scale) passes the recursion; 10 % beyond it some pattern breaks down (the bisection's
    precision is 2^-6); and a risk-seeking opponent lowers the bound below the all-averse one of
    ``scene_bound``."""
    game = merge_game(CONTESTED)
    _, neutral = solve_equilibrium(game, (0.0, 0.0))
    lq = neutral.lq_game
    scale = RiskScale()
    b = worst_case_bound(lq, scale)
    assert np.all(np.isfinite(b)) and np.all(b > 0)
    ends = [direction(5.0 * np.array(signs), scale) for signs in itertools.product((1.0, -1.0), repeat=2)]
    for e in ends:
        riccati_pass(lq.with_theta(e * b), bound=False)  # does not raise
    broke = 0
    for e in ends:
        try:
            riccati_pass(lq.with_theta(1.1 * e * b), bound=False)
        except BreakdownError:
            broke += 1
    assert broke >= 1
    assert np.all(b <= scene_bound(lq, scale) + 1e-12)
    assert np.all(b < scene_bound(lq, scale))  # measured here: about 0.27 against 0.46


def test_theta_decides_the_order_only_at_the_tie():
    """Measured mechanism behind claim 4: at the tie (offset 0) the thetas break the symmetry and
    the more risk-averse agent passes the merge point first (the other brakes); 1 m apart the
    agent ahead at the start passes first whatever the thetas (nominal paths: ``expected_*``;
    the noise stays in the game, the risk acts on it)."""
    tie = ZipperMerge(offset_m=0.0)
    assert not simulate_merge(5.0, -5.0, 0, tie)[0].expected_agent1_yields
    assert simulate_merge(-5.0, 5.0, 0, tie)[0].expected_agent1_yields
    ahead2 = replace(tie, offset_m=1.0)
    assert simulate_merge(5.0, -5.0, 0, ahead2)[0].expected_agent1_yields
    assert simulate_merge(-5.0, 5.0, 0, ahead2)[0].expected_agent1_yields
    near = RiskScale(rho=0.95)  # closer to the bound: still no change of order half a metre apart
    half = replace(tie, offset_m=0.5)
    assert simulate_merge(5.0, -5.0, 0, half, scale=near)[0].expected_agent1_yields
    assert simulate_merge(-5.0, 5.0, 0, half, scale=near)[0].expected_agent1_yields


def test_both_orders_are_equilibria_at_the_tie():
    """At the tie with (+5, -5) the solver converges to either order, depending on its start: from
    the symmetric risk-neutral path the averse agent 1 goes first, from a guess in which it brakes
    it yields. Equilibrium selection, not a single equilibrium, decides claim 4 here."""
    from riskgame.experiments.equilibrium import SETTINGS, _passes_first
    from riskgame.solvers.ileq import solve_ileq

    tie = ZipperMerge(offset_m=0.0)
    game = merge_game(tie)
    eq, _ = solve_equilibrium(game, (5.0, -5.0))
    assert _passes_first(eq.X, tie) == 0
    guess = np.zeros((tie.steps, 4))
    guess[:20, 0], guess[:20, 2] = -1.0, 1.0  # [m/s2] agent 1 brakes, agent 2 speeds up for 2 s
    res = solve_ileq(replace(game, theta=eq.theta_game), guess, SETTINGS)
    assert res.converged and not res.shrunk
    assert _passes_first(res.X, tie) == 1


def test_order_equilibria_and_their_criteria():
    """From a start with either agent first the solver reaches that order at the tie; the criteria
    mirror with the scene (thetas swapped: the same numbers, the players exchanged), and with equal
    thetas each player's criterion is lower in the order in which it goes first by as much as the
    other's (the two orders mirror each other)."""
    from riskgame.experiments.equilibrium import order_equilibria

    tie = ZipperMerge(offset_m=0.0)
    game = merge_game(tie)
    eq, _ = solve_equilibrium(game, (5.0, -5.0))
    a1, a2 = order_equilibria(game, tie, eq.theta_game)
    assert (a1.passes_first, a2.passes_first) == (0, 1) and a1.converged and a2.converged
    m1, m2 = order_equilibria(game, tie, eq.theta_game[::-1])
    np.testing.assert_allclose(m2.criteria[::-1], a1.criteria, rtol=1e-6)
    np.testing.assert_allclose(m1.criteria[::-1], a2.criteria, rtol=1e-6)
    same, _ = solve_equilibrium(game, (5.0, 5.0))
    s1, s2 = order_equilibria(game, tie, same.theta_game)
    np.testing.assert_allclose(s1.criteria, s2.criteria[::-1], rtol=1e-6)


def test_fixed_design_shares_configurations_and_draws_across_cells():
    """The paper's design: every cell has the same fixed offsets, and configuration c the same
    noise seed and number of draws in every cell (common random numbers); the randomised offsets
    follow, one per run."""
    from riskgame.experiments import exp_equilibrium as E

    cells = E.cells("full", None)
    fixed = [c for c in cells if c.params.get("design") == "fixed"]
    g = E.GRIDS["full"]
    k = len(g["thetas"]) ** 2
    assert len(fixed) == k * len(g["configs"])
    assert sum(c.params.get("design", "random") == "random" for c in cells) == k * g["runs"]
    # payoff-dominant selection: the fixed configurations again, and the confirmation ones with both
    payoff = [c for c in cells if c.params.get("design") == "fixed-payoff"]
    assert [(c.params["seed"], c.params["human_offset_m"]) for c in payoff] == \
        [(c.params["seed"], c.params["human_offset_m"]) for c in fixed]
    confirm = [c for c in cells if c.params.get("design", "").startswith("confirm-")]
    assert len(confirm) == 2 * k * len(g["confirm"])
    assert not {c.params["seed"] for c in confirm} & {c.params["seed"] for c in fixed}  # draws of their own
    assert len(cells) == len(fixed) + k * g["runs"] + len(payoff) + len(confirm)
    assert E.DEFAULT_SPEED == ZipperMerge().speed
    assert 0.0 in g["configs"] and sorted(g["configs"]) == sorted(-o for o in g["configs"])  # the tie, symmetric
    assert g["draws"] >= 20
    per_config = {}
    for c in fixed:
        per_config.setdefault(c.params["human_offset_m"], set()).add((c.params["seed"], c.params["samples"]))
    assert set(per_config) == set(g["configs"]) and all(len(v) == 1 for v in per_config.values())
    assert len({next(iter(v))[0] for v in per_config.values()}) == len(g["configs"])


def test_tiny_grid_analysis_writes_the_report_and_heat_maps(tmp_path):
    from riskgame.experiments import exp_equilibrium as E

    cells = E.cells("tiny", None)
    results = [E.run_cell(c.params) for c in cells]
    again = [E.run_cell(c.params) for c in cells[:1]]
    assert again[0]["samples"] == results[0]["samples"]  # determinism for a fixed seed
    summary = E.analyse_merge(cells, results, tmp_path, {})
    for fig in ("equilibrium_merge.png", "equilibrium_merge_tie.png", "equilibrium_merge_random.png"):
        assert (tmp_path / fig).stat().st_size > 0
    text = (tmp_path / "report.md").read_text()
    assert "claim 3" in text and "claim 4" in text and "Per configuration" in text and "randomised offsets" in text
    g = E.GRIDS["tiny"]
    k = len(g["thetas"]) ** 2
    assert summary["total_runs"] == k * (2 * len(g["configs"]) * g["draws"] + g["runs"] * g["samples"]
                                         + 2 * len(g["confirm"]) * g["draws"])
    assert "payoff dominance, with a confirmation" in text
    assert {"payoff_verdict_claim4", "confirm_start_verdict_claim4", "confirm_payoff_verdict_claim4"} <= set(summary)
    assert summary["random_verdict_claim3"] == "inconclusive"  # one randomised offset: no interval
    assert summary["verdict_claim3"] != "inconclusive"  # 2 configurations x 3 draws: an interval
    assert math.isfinite(summary["variance_explained_by_thetas"])
    assert set(summary["variance_explained_by_config"]) == {str(c) for c in g["configs"]}
    assert "Equilibrium selection" in text and set(summary["selection"]) == {str(c) for c in g["configs"]}
    base = E.baseline_cells("tiny", None)
    out = E.analyse_baseline(base, [E.run_cell(c.params) for c in base], tmp_path, {})
    assert out["rmse_true_m"] >= 0 and out["rmse_neutral_m"] >= 0 and out["random_rmse_true_m"] >= 0


def test_payoff_selection_plays_the_order_in_which_both_players_are_better_off():
    """``select_equilibrium`` at the tie: the equilibrium returned is one of the two orders; if it
    was decided by payoff dominance, both players' criteria are lower in it than in the other order;
    if not, it is the solve's own equilibrium unchanged."""
    from riskgame.experiments.equilibrium import _passes_first, criteria, order_guess, select_equilibrium
    from riskgame.solvers.ileq import solve_ileq

    setup = ZipperMerge(offset_m=0.0, accel_std=1.0)
    game = merge_game(setup)
    decided = 0
    for pair in ((5.0, -5.0), (-5.0, 5.0), (3.0, -1.0)):
        eq, _ = solve_equilibrium(game, pair)
        picked = select_equilibrium(game, setup, eq)
        if picked.selected == "start":
            assert picked is eq
            continue
        decided += 1
        mine = np.array(criteria(game, picked.result))
        other_first = 1 - _passes_first(picked.X, setup)
        res = solve_ileq(replace(game, theta=np.asarray(eq.theta_game)), order_guess(setup, other_first))
        assert _passes_first(res.X, setup) == other_first and res.converged
        assert np.all(mine < np.array(criteria(game, res)))
    assert decided >= 1  # measured: all three are decided by payoff dominance
    with pytest.raises(ValueError, match="selection"):
        simulate_merge(1.0, -1.0, 0, setup, selection="best")
