"""The learned planners in the registry, and a smoke run on the real environment."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.config import offline_config, ssl_config
from sslnbv.learning.offline import train_pcnbv
from sslnbv.learning.online import train_sslnbv
from sslnbv.planners import make_planner, planner_names
from test_learning_fakes import FakeCycle, fake_factory

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return train_sslnbv(ssl_config("tiny", iterations=6), fake_factory, out, 0, device=CPU)
    finally:
        torch.set_num_threads(threads)


def test_registered_under_both_names(checkpoint):
    assert {"sslnbv", "pcnbv"} <= set(planner_names())
    planner = make_planner("sslnbv", checkpoint=checkpoint, device=CPU)
    assert planner.name == "sslnbv" and planner.method == "sslnbv"
    with pytest.raises(ValueError, match="needs a checkpoint"):
        make_planner("pcnbv")


def test_select_is_argmax_of_predictions_among_unvisited(checkpoint):
    planner = make_planner("pcnbv", checkpoint=checkpoint, device=CPU)
    cycle = FakeCycle(np.random.default_rng(4))
    planner.reset(cycle, np.random.default_rng(0))
    state = cycle.reset(2)
    seen = [2]
    while state.step < 6:
        view = planner.select(state)
        assert view not in seen
        # the same points (same rng) give the same prediction: the pick is its argmax
        planner.rng = np.random.default_rng(state.step)
        pred = planner.predict(state)
        planner.rng = np.random.default_rng(state.step)
        assert planner.select(state) == view
        assert view == max((v for v in range(6) if v not in seen), key=lambda v: pred[v])
        state = cycle.step(view)
        seen.append(view)
    assert len(planner.predict_times_s) > 0


def test_view_count_mismatch_is_refused(checkpoint):
    planner = make_planner("sslnbv", checkpoint=checkpoint, device=CPU)
    with pytest.raises(ValueError, match="trained on this view set"):
        planner.reset(FakeCycle(np.random.default_rng(0), n_candidates=5),
                      np.random.default_rng(0))


def test_smoke_real_environment(make_cycle, tmp_path):
    """Online and offline training, then planning, on the toy plant in small S1."""

    def factory(rng):
        return make_cycle(int(rng.integers(2**31)))

    cfg = ssl_config("tiny", iterations=5, eval_every=5, eval_cycles=1)
    ckpt = train_sslnbv(cfg, factory, tmp_path / "ssl", 0, device=CPU)
    loaded = load_checkpoint(ckpt)
    assert loaded["n_candidates"] == 33 and loaded["iteration"] == 5
    off = train_pcnbv(offline_config("tiny", n_samples=3, epochs=1), factory,
                      tmp_path / "off", 0, device=CPU)
    assert load_checkpoint(off)["annotations"] == 3 * 33
    for name, path in (("sslnbv", ckpt), ("pcnbv", off)):
        planner = make_planner(name, checkpoint=path, device=CPU)
        cycle = make_cycle(7)
        planner.reset(cycle, np.random.default_rng(0))
        state = cycle.reset(0)
        for _ in range(3):
            state = cycle.step(planner.select(state))
        assert len(set(state.history)) == 4 and 0 < state.recon_ratio[-1] <= 1


def _s1_cycle():
    from types import SimpleNamespace

    from sslnbv.world.scenarios import get_scenario

    candidates = tuple(get_scenario("s1").candidates())
    return SimpleNamespace(candidates=candidates, n_candidates=len(candidates))


def test_votes_over_every_turn_make_the_prediction_turn_with_the_world():
    """With a vote at every symmetry of S1's cylinder, turning the state (cloud and V_t)
    by one step permutes the prediction the same way: the votes see the same inputs."""
    from types import SimpleNamespace

    from sslnbv.learning.augment import candidate_symmetry, turn_points

    cycle = _s1_cycle()
    sym = candidate_symmetry(cycle.candidates)
    planner = make_planner("sslnbv", checkpoint="s1-fold1", device=CPU,
                           votes=len(sym.angles_rad))
    planner.reset(cycle, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    # exactly n_points points: every sample is the whole cloud, in some order
    cloud = rng.normal([*sym.axis_xy_m, 0.5], 0.1, size=(planner.net.cfg.n_points, 3))
    visited = rng.random(cycle.n_candidates) < 0.3
    pred = planner.predict(SimpleNamespace(accumulated=cloud, visited=visited))
    src = sym.source[1]
    turned = planner.predict(SimpleNamespace(accumulated=turn_points(cloud, sym, 1),
                                             visited=visited[src]))
    np.testing.assert_allclose(turned, pred[src], rtol=0.02, atol=0.02 * np.abs(pred).max())
    single = make_planner("sslnbv", checkpoint="s1-fold1", device=CPU)
    single.reset(cycle, np.random.default_rng(0))
    assert not np.allclose(single.predict(SimpleNamespace(accumulated=turn_points(cloud, sym, 1),
                                                          visited=visited[src])), pred[src],
                           rtol=0.02, atol=0.02 * np.abs(pred).max())


def test_vote_turns_are_evenly_spread():
    from sslnbv.learning.planner import vote_turns

    assert vote_turns(11, 11).tolist() == list(range(11))
    assert vote_turns(1, 11).tolist() == [0]
    for votes in (4, 7, 22, 33, 40):  # every turn votes // 11 or one more times
        counts = np.bincount(vote_turns(votes, 11), minlength=11)
        assert counts.sum() == votes and counts.max() - counts.min() <= 1
        assert np.all(np.diff(vote_turns(votes, 11)) >= 0)


def test_votes_need_a_symmetric_view_set():
    from sslnbv.world.scenarios import get_scenario

    candidates = tuple(get_scenario("rw").candidates())
    planner = make_planner("sslnbv", checkpoint="s1-fold1", device=CPU, votes=4)
    with pytest.raises(ValueError, match="no rotational symmetry"):
        from types import SimpleNamespace
        planner.reset(SimpleNamespace(candidates=candidates, n_candidates=33),
                      np.random.default_rng(0))
    with pytest.raises(ValueError, match="votes must be at least 1"):
        make_planner("sslnbv", checkpoint="s1-fold1", device=CPU, votes=0)


def test_votes_map_each_turn_back_to_its_own_candidates(monkeypatch):
    """A predictor that is exactly symmetric (a candidate's score is its distance to the
    cloud, plus its V_t bit) gives the same M gains from every turn, so the vote of all
    turns must equal one prediction: any mix-up of turned and original indices shows."""
    from types import SimpleNamespace

    import sslnbv.learning.planner as learned

    cycle = _s1_cycle()
    centres = np.array([c.position_m for c in cycle.candidates])

    def symmetric(net, points, visited, device):  # a batch, as predict_ig's: (B, M)
        dist = np.linalg.norm(centres[:, None] - points[:, None], axis=-1).min(axis=-1)
        return (dist + 10 * visited).astype(np.float32)

    monkeypatch.setattr(learned, "predict_ig", symmetric)
    rng = np.random.default_rng(2)
    for mirror in (False, True):  # the stand-in is mirror-symmetric too
        planner = make_planner("sslnbv", checkpoint="s1-fold1", device=CPU, votes=7,
                               mirror=mirror)
        planner.reset(cycle, np.random.default_rng(0))
        cloud = rng.normal([*planner.symmetry.axis_xy_m, 0.6], 0.15, size=(40, 3))
        visited = rng.random(cycle.n_candidates) < 0.3
        planner.net.cfg = SimpleNamespace(n_points=len(cloud), input_organs=())  # all points
        np.testing.assert_allclose(
            planner.predict(SimpleNamespace(accumulated=cloud, visited=visited)),
            symmetric(None, cloud[None], visited[None], CPU)[0], rtol=1e-5)


def test_mirror_votes_need_a_mirror_symmetric_view_set():
    """S1's cameras all yawed by 10 degrees keep the turns but not the mirror."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from sslnbv.geometry.pose import Pose

    yaw = Rotation.from_euler("z", 10, degrees=True)
    chiral = tuple(Pose(c.position_m, (yaw * Rotation.from_quat(c.quaternion_xyzw)).as_quat())
                   for c in _s1_cycle().candidates)
    planner = make_planner("sslnbv", checkpoint="s1-fold1", device=CPU, mirror=True)
    with pytest.raises(ValueError, match="own mirror image"):
        planner.reset(SimpleNamespace(candidates=chiral, n_candidates=33),
                      np.random.default_rng(0))
