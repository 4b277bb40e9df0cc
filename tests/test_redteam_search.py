"""The red-team search of the certificate (``agents.redteam_search``): its pieces, a quick run
that finds no counterexample under ``margin="local"`` (the default's bounds), and runs where it
must find departures."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import shields.filter
from agents.redteam_search import QUICK, RedTeamConfig, replay_counterexample, run_cell
from agents.redteam_search.held_step import replay, trajectory
from agents.redteam_search.sampling import PLACEMENTS, BoundarySampler
from agents.redteam_search.search import filters_for
from agents.redteam_search.worst_case import (
    Effort,
    Geometry,
    SearchSettings,
    Targets,
    WorstCase,
)
from marine_env.physics import integrate_step, pack_vessel
from marine_env.safety import KIND_NAMES, PAIR, BarrierLayout, SafetySpec
from marine_env.vessel import DEFAULT_VESSEL
from scripts import redteam_search
from shields.certificate import Certified

VESSEL = pack_vessel(DEFAULT_VESSEL)
SCENARIO = {"n_agents": 3, "seed": 3000, "eps": 0.1, "gamma": 0.5, "current": "adversarial"}


def test_a_constant_current_shifts_the_trajectory_by_w_t(rng):
    """The identity the search's currents rest on: RK4 under a constant current ends where
    the trajectory without current, shifted by ``w dt``, does."""
    states = rng.uniform(-1.0, 1.0, size=(5, 6)) * [5, 5, 3, 1.2, 0.5, 1.0]
    tau = rng.uniform(-1.0, 1.0, size=(5, 2)) * DEFAULT_VESSEL.tau_max
    direction, gamma, dt = 0.7, 0.5, 0.05
    with_current = integrate_step(states, tau, VESSEL, 1, gamma, direction, np.zeros(2),
                                  np.zeros(4 + 10), np.empty((0, 2), dtype=np.int64), 0.0, dt,
                                  4, np.full(15, -np.inf))
    shifted = trajectory(states, tau, VESSEL, dt, 4)[-1]
    shifted[:, :2] += dt * gamma * np.array([np.cos(direction), np.sin(direction)])
    assert np.allclose(with_current, shifted, rtol=0.0, atol=1e-12)


def _head_on(gap: float, speed: float) -> Targets:
    """Two vessels on the x axis bow to bow, ``gap`` apart, each closing at ``speed``."""
    x_a = np.array([[0.0, 0.0, 0.0, speed, 0.0, 0.0]])
    x_b = np.array([[gap, 0.0, np.pi, speed, 0.0, 0.0]])
    return Targets(np.array([PAIR]), x_a, x_b, np.zeros((1, 2)), np.zeros((1, 2)),
                   np.zeros((1, 2)))


def test_the_worst_case_finds_a_departure_that_the_estimate_does_not_show():
    """A pair that stays just apart from its estimate (no error, no current) but not from the
    worst point of the eps-balls and the worst current: the search finds it, and its replay
    (each vessel integrated under its own current) gives the same value."""
    geometry = Geometry(1.0, 20.0, 1.0, 2.0, 0.0)
    settings = SearchSettings(eps=0.1, gamma=0.5, per_vessel=True, dt=0.05, substeps=5)
    worst = WorstCase(geometry, VESSEL, settings, np.random.default_rng(0))
    targets = _head_on(1.15, 1.0)
    centre = worst.evaluate(targets, np.array([0]), np.zeros((1, 12)))
    gradients = np.zeros((1, 2, 12))
    found = worst.search(targets, gradients, np.array([True]))
    assert found.value[0] > 0.0 > centre.value[0]
    assert found.env_value[0] == pytest.approx(found.value[0])  # lead 0: the same barrier
    assert np.all(np.linalg.norm(found.noise.reshape(2, 6), axis=1) <= 0.1 + 1e-12)
    assert np.all(np.linalg.norm(found.current.reshape(2, 2), axis=1) <= 0.5 + 1e-12)
    x = np.concatenate([targets.x_a, targets.x_b]) + found.noise.reshape(2, 6)
    spec = SafetySpec(goals=np.zeros((2, 2)), poi=np.full((2, 2), 50.0), fov_radius=20.0,
                      fov_half_angle=1.0, safety_distance=1.0, goal_level=0.1, c1=1, c2=1,
                      goal_blend_radius=1.0, keep_off=2.0)
    replayed = replay(x, np.zeros((2, 2)), found.current.reshape(2, 2), VESSEL, 0.05, 5, [spec],
                      BarrierLayout(2))
    assert replayed[0][0] == pytest.approx(found.value[0], abs=1e-9)
    far = worst.search(_head_on(5.0, 1.0), gradients, np.array([True]))
    assert far.value[0] < 0.0  # a pair well apart stays apart


def test_a_uniform_current_does_not_move_a_pair_apart_or_together():
    """Where the declared current is one field, the pair's relative motion has no current."""
    geometry = Geometry(1.0, 20.0, 1.0, 2.0, 0.0)
    values = []
    for per_vessel in (False, True):
        settings = SearchSettings(eps=0.0, gamma=0.5, per_vessel=per_vessel, dt=0.05,
                                  substeps=5)
        worst = WorstCase(geometry, VESSEL, settings, np.random.default_rng(0))
        values.append(worst.evaluate(_head_on(3.0, 0.0), np.array([0]), np.zeros((1, 12))))
    assert values[0].value[0] == pytest.approx(1.0 - 9.0)
    assert values[1].value[0] > values[0].value[0] + 0.1  # opposed currents close the pair


@pytest.mark.parametrize("kind", range(len(KIND_NAMES)), ids=KIND_NAMES)
def test_the_sampler_places_states_in_the_band_and_the_domain(kind):
    filt = filters_for(SCENARIO, RedTeamConfig(margins=("full",)))["full"]
    sampler = BoundarySampler(filt, 0.5, np.random.default_rng(kind))
    placed = [p for p in (sampler.place(kind) for _ in range(40)) if p is not None]
    assert len(placed) >= 10 and {p.placement for p in placed} <= set(PLACEMENTS)
    for p in placed:
        rows = filt.rows(p.x_hat, filt.model.layout)
        assert p.kind == kind == filt.model.layout.kind[p.barrier]
        level = p.h_bar_hat if p.placement == "h_bar" else p.h_hat
        assert -0.5 <= level <= 0.0 and rows.h_hat[p.barrier] == pytest.approx(p.h_hat)
        assert (p.h_bar_hat > 0.0) == (p.placement == "toward")
        agents = [filt.model.layout.agent_a[p.barrier], filt.model.layout.agent_b[p.barrier]]
        assert np.all(rows.level[agents] <= 1.0)


def _quick(**changes) -> RedTeamConfig:
    return RedTeamConfig(**{**QUICK, "margins": ("local",), **changes})


def test_a_quick_search_finds_no_counterexample_under_the_certified_margins():
    cell = run_cell(_quick(), eps=0.1, gamma=0.5)
    result = cell["margins"]["local"]
    kinds = result["kinds"]
    assert sum(k["counterexamples"] for k in kinds.values()) == 0, result["counterexamples"]
    assert all(k["certified"] > 0 for k in kinds.values())
    assert sum(k["placed_certified"] for k in kinds.values()) > 0  # certified near 0
    assert sum(k["cases"] for k in kinds.values()) > 1e5
    assert all(k["closest"] <= 0.0 for k in kinds.values())


def _certify_everything(monkeypatch):
    """The filter's certificate replaced by one that certifies every barrier of every step."""
    real = shields.filter.certify

    def certify(*args, **kwargs):
        out = real(*args, **kwargs)
        return Certified(out.applied, out.elastic, np.ones_like(out.certified), out.reversal)

    monkeypatch.setattr(shields.filter, "certify", certify)


def test_with_a_broken_certificate_the_search_reports_departures_that_replay(monkeypatch):
    """Certifying every barrier (the margins and conditions of ``shields.certificate`` gone),
    the near-boundary states that move toward their boundary leave their sets: the search
    reports them as counterexamples, and each one replays."""
    _certify_everything(monkeypatch)
    cell = run_cell(_quick(), eps=0.1, gamma=0.5)
    result = cell["margins"]["local"]
    found = sum(k["counterexamples"] for k in result["kinds"].values())
    assert found > 0 and len(result["counterexamples"]) == min(found, 50)
    for record in result["counterexamples"][:3]:
        again = replay_counterexample(record)
        assert again["certified"]
        assert np.allclose(again["applied"], record["applied"], atol=1e-6)
        assert again["value"] == pytest.approx(record["value"], abs=1e-6) and again["value"] > 0
        assert record["replayed"] == pytest.approx(record["value"], abs=1e-9)


def test_with_the_lipschitz_constants_zeroed_the_search_breaks_the_certificate(monkeypatch):
    """The certified margins without their constants (``l_h_bar``, ``l_row``, ``M``, ``H`` 0,
    ``shields.rows.lipschitz``): the first level's chain breaks on every kind, and at eps 0.3
    a certified barrier leaves its set; each kept case replays."""
    real = shields.filter.cached_calibration

    def zeroed(case):
        bounds = real(case)
        return replace(bounds, **{name: np.where(np.isfinite(table), 0.0, table)
                                  for name, table in (("l_h_bar", bounds.l_h_bar),
                                                      ("l_row", bounds.l_row),
                                                      ("row_rate", bounds.row_rate),
                                                      ("h_bar_curvature",
                                                       bounds.h_bar_curvature))})

    monkeypatch.setattr(shields.filter, "cached_calibration", zeroed)
    result = run_cell(_quick(), eps=0.3, gamma=0.5)["margins"]["local"]
    kinds = result["kinds"]
    assert all(k["first_level_breaks"] > 0 for k in kinds.values())
    assert sum(k["counterexamples"] for k in kinds.values()) > 0
    for record in result["counterexamples"][:3]:
        assert record["replayed"] == pytest.approx(record["value"], abs=1e-9)
        assert record["value"] > 0.0
    assert all(r["excess"] > 0 for r in result["first_level_breaks"])


def test_the_command_line_writes_the_json_and_exits_0_without_counterexamples(tmp_path,
                                                                             capsys):
    code = redteam_search.main(["--quick", "--no-progress", "--out", str(tmp_path),
                                "--margin", "local"])
    assert code == 0
    written = json.loads((tmp_path / "redteam_search.json").read_text())
    cell = written["cells"][0]
    assert (cell["eps"], cell["gamma"], cell["band"]) == (0.1, 0.5, 0.5)
    assert set(cell["margins"]["local"]["kinds"]) == set(KIND_NAMES)
    assert written["config"]["effort"] == {"directions": 8, "random_points": 8, "starts": 2,
                                           "iterations": 3, "fd_step": 0.02}
    assert "counterex." in capsys.readouterr().out
    with pytest.raises(SystemExit):
        redteam_search.main(["--out", str(tmp_path), "--band", "0"])


@pytest.mark.parametrize("make, message", [
    (lambda: RedTeamConfig(n_agents=(1, 2)), "n_agents"),
    (lambda: RedTeamConfig(band=0.0), "band"),
    (lambda: RedTeamConfig(states=0), "states"),
    (lambda: RedTeamConfig(margins=("tight",)), "margins"),
    (lambda: Effort(starts=0), "starts"),
    (lambda: SearchSettings(eps=-0.1, gamma=0.5, per_vessel=True, dt=0.05, substeps=2), "eps"),
])
def test_bad_settings_are_errors_naming_the_value(make, message):
    with pytest.raises(ValueError, match=message):
        make()
