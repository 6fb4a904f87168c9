"""State/action boxes, RBF encoder, CACLA and policy files (docs/DESIGN.md §8)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softarm_learner import policy as policy_module
from softarm_learner.cacla import CACLA, Exploration
from softarm_learner.policy import Policy, PolicyError
from softarm_learner.rbf import RBFEncoder
from softarm_learner.spaces import SIMULATION_ACTIONS, ActionSpace, StateSpace

pytestmark = pytest.mark.unit

RNG = np.random.default_rng(0)
# A workspace-like cloud whose φZX covers the whole circle and whose φYX straddles ±π.
CLOUD = np.column_stack(
    [
        RNG.uniform(0.01, 0.05, 500),
        RNG.uniform(0.01, 0.05, 500),
        RNG.uniform(0.0, 0.01, 500),
        np.angle(np.exp(1j * RNG.uniform(np.pi - 0.6, np.pi + 0.6, 500))),
        RNG.uniform(-np.pi, np.pi, 500),
    ]
)
SPACE = StateSpace.from_features(CLOUD)


def test_state_space_handles_ranges_across_pi_and_full_circles():
    assert list(SPACE.periodic) == [False, False, False, False, True]
    assert SPACE.width[3] == pytest.approx(1.2 * 1.04, rel=0.05)  # the arc, not the complement
    assert np.all(SPACE.contains(CLOUD))
    outside = CLOUD[0].copy()
    outside[3] = 0.0  # opposite side of the circle from the φYX arc
    assert not SPACE.contains(outside)
    far = CLOUD[0].copy()
    far[0] = 0.5
    assert not SPACE.contains(far, tolerance=0.1)


@given(st.lists(st.floats(-10, 10), min_size=5, max_size=5).map(np.array))
@settings(max_examples=200, deadline=None)
def test_rbf_is_a_partition_of_unity(state):
    phi = RBFEncoder(SPACE, centers=4, width=0.8).encode(state)
    assert phi.shape == (4**5,)
    assert np.all(phi >= 0) and phi.sum() == pytest.approx(1.0)


def test_rbf_uses_circular_distance_on_periodic_phases():
    enc = RBFEncoder(SPACE, centers=5)
    a, b = CLOUD[0].copy(), CLOUD[0].copy()
    a[4], b[4] = np.pi - 1e-9, -np.pi + 1e-9
    np.testing.assert_allclose(enc.encode(a), enc.encode(b), atol=1e-7)
    a[3], b[3] = np.pi - 1e-9, -np.pi + 1e-9  # inside the non-periodic φYX arc: also continuous
    np.testing.assert_allclose(enc.encode(a), enc.encode(b), atol=1e-7)


def test_rbf_batch_matches_single():
    enc = RBFEncoder(SPACE, centers=3)
    np.testing.assert_allclose(enc.encode(CLOUD[:4])[2], enc.encode(CLOUD[2]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"low": (0.01,) * 5, "high": (0.02, 0.02, 0.02, 1.0, 0.005)}, "non-empty"),
        ({"low": (-0.01, 0.0, 0.0, 0.0, 0.0), "high": (0.02,) * 5}, ">= 0"),
        ({"low": (np.nan, 0.0, 0.0, 0.0, 0.0), "high": (0.02,) * 5}, "finite"),
    ],
)
def test_bad_action_ranges_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ActionSpace(**kwargs)


@pytest.mark.parametrize("kwargs", [{"centers": 1}, {"width": 0.0}, {"width": np.nan}])
def test_bad_rbf_configuration_is_refused(kwargs):
    with pytest.raises(ValueError, match="RBF"):
        RBFEncoder(SPACE, **kwargs)


@pytest.mark.parametrize("kwargs", [{"h": 0}, {"b": -1}, {"c": np.inf}])
def test_bad_exploration_is_refused(kwargs):
    with pytest.raises(ValueError, match="exploration"):
        Exploration(**kwargs)


def test_exploration_shrinks_as_reward_improves():
    e = Exploration(h=0.2, b=0.2, c=22.0)
    sig = [e.sigma(r) for r in (-5.0, -0.5, -0.1, -0.02, 0.0)]
    assert sig[0] == pytest.approx(0.2, rel=1e-3) and np.all(np.diff(sig) < 0)
    assert e.sigma(-0.2) == pytest.approx(0.1)  # h/2 at R = −b


def test_cacla_improves_on_a_small_linear_problem():
    """A 2-D-state toy with a known optimal action: plain CACLA (no hindsight) must learn it."""
    space = StateSpace((0.0,) * 5, (1.0, 1.0, 1.0, 1.0, 1.0))
    agent = CACLA(RBFEncoder(space, centers=3, width=0.8))
    rng = np.random.default_rng(1)
    targets = rng.random((40, 5)) * [1, 1, 0, 0, 0]

    def best(s):
        return np.clip(0.2 + 0.6 * np.array([s[0], s[1], 0.5, 1 - s[0], 0.5]), 0, 1)

    def reward_of(s, a):
        return -float(np.linalg.norm(a - best(s)))

    def mean_error():
        return np.mean([-reward_of(s, agent.actor(agent.features(s))) for s in targets])

    before = mean_error()
    exploration = Exploration(h=0.3, b=0.1, c=10.0)
    for _ in range(30):
        for s in targets:
            phi, r = agent.features(s), -1.0
            for _ in range(10):
                a = agent.explore(phi, exploration.sigma(r), rng)
                r = reward_of(s, a)
                agent.update(phi, a, r, critic_rate=0.2, actor_rate=0.2)
    assert mean_error() < 0.6 * before


def test_critic_learns_the_reward_and_actor_moves_only_on_positive_td():
    space = StateSpace((0.0,) * 5, (1.0,) * 5)
    agent = CACLA(RBFEncoder(space, centers=2))
    phi = agent.features(np.full(5, 0.5))
    before = agent.actor_weights.copy()
    delta = agent.update(phi, np.full(5, 0.9), reward=-3.0, critic_rate=0.5, actor_rate=0.5)
    assert delta == pytest.approx(-2.0)  # V started at −1
    np.testing.assert_array_equal(agent.actor_weights, before)
    assert agent.value(phi) == pytest.approx(-2.0)  # NLMS: half-way from −1 to −3
    agent.update(phi, np.full(5, 0.9), reward=0.0, critic_rate=0.5, actor_rate=0.5)
    np.testing.assert_allclose(agent.actor(phi), 0.5 + 0.5 * 0.4)


def make_policy() -> Policy:
    agent = CACLA(RBFEncoder(SPACE, centers=3, width=0.7))
    agent.actor_weights[:] = np.random.default_rng(2).random(agent.actor_weights.shape)
    agent.critic_weights[:] = -np.random.default_rng(3).random(agent.critic_weights.shape)
    return Policy(agent, SIMULATION_ACTIONS, np.array([0.03, 0.04, 0.01]), {"seed": 7})


def test_policy_survives_save_and_load(tmp_path):
    pol = make_policy()
    path = pol.save(tmp_path / "sub" / "policy.npz")
    loaded = Policy.load(path)
    np.testing.assert_array_equal(loaded.predict(CLOUD[:10]), pol.predict(CLOUD[:10]))
    np.testing.assert_array_equal(loaded.agent.critic_weights, pol.agent.critic_weights)
    assert loaded.states == pol.states and loaded.actions == pol.actions
    assert loaded.metadata == {"seed": 7}
    assert [p.name for p in path.parent.iterdir()] == ["policy.npz"]  # no temporary left behind


def test_a_crash_mid_save_leaves_the_old_policy_intact(tmp_path, monkeypatch):
    path = make_policy().save(tmp_path / "policy.npz")
    old = path.read_bytes()
    real_savez = np.savez

    def crash_half_way(fh, **arrays):
        real_savez(fh, **arrays)
        fh.truncate(fh.tell() // 2)  # half the bytes are on disk when the process dies
        raise KeyboardInterrupt

    monkeypatch.setattr(policy_module.np, "savez", crash_half_way)
    pol2 = make_policy()
    pol2.agent.actor_weights[:] = 0.0
    with pytest.raises(KeyboardInterrupt):
        pol2.save(path)
    assert path.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]
    Policy.load(path)


def test_a_killed_writer_leaves_the_old_policy_intact(tmp_path):
    """SIGKILL a real process while it rewrites the policy file in a loop."""
    path = make_policy().save(tmp_path / "policy.npz")
    src = Path(__file__).resolve().parents[1]  # the softarm_learner package directory
    code = (
        "import sys, numpy as np\n"
        "from softarm_learner.policy import Policy\n"
        f"p = Policy.load({str(path)!r})\n"
        "print('ready', flush=True)\n"
        "while True:\n"
        "    p.agent.actor_weights += 1.0\n"
        "    p.save(sys.argv[1])\n"
    )
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join(
            [str(src)] + [str(src.parent / d) for d in ("softarm_core", "softarm_estimator", "softarm_cpg")]
        ),
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, env=env)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        # Let it complete some saves, then kill it at an arbitrary point of its write loop.
        deadline = path.stat().st_mtime_ns
        for _ in range(2000):
            if path.stat().st_mtime_ns != deadline:
                break
            os.sched_yield()
        proc.kill()
    finally:
        proc.kill()
        proc.wait(10)
    Policy.load(path)  # whatever moment it died at, the file is a whole policy


@pytest.mark.parametrize("content", [b"", b"not a policy", None])
def test_broken_or_missing_policy_files_give_a_clear_error(tmp_path, content):
    path = tmp_path / "policy.npz"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(PolicyError, match="policy"):
        Policy.load(path)


def test_unknown_policy_version_is_refused(tmp_path):
    path = make_policy().save(tmp_path / "policy.npz")
    with np.load(path) as data:
        header = json.loads(str(data["header"]))
        arrays = {k: data[k] for k in ("actor", "critic")}
    header["version"] = 99
    np.savez(path, header=np.array(json.dumps(header)), **arrays)
    with pytest.raises(PolicyError, match="version 99"):
        Policy.load(path)


def test_policy_with_mismatched_weights_is_refused(tmp_path):
    path = make_policy().save(tmp_path / "policy.npz")
    with np.load(path) as data:
        header, critic = data["header"], data["critic"]
    np.savez(path, header=header, actor=np.zeros((10, 5)), critic=critic)
    with pytest.raises(PolicyError, match="do not match"):
        Policy.load(path)


# --- corrupt, non-finite and mis-shaped policy files, and what saving leaves -------------
def _rewrite(path: Path, header_edit=None, **arrays) -> None:
    """Rewrite a saved policy with its header edited and/or arrays replaced."""
    with np.load(path) as data:
        header = json.loads(str(data["header"]))
        stored = {k: data[k] for k in ("actor", "critic")}
    if header_edit is not None:
        header = header_edit(header)
    stored.update(arrays)
    np.savez(path, header=np.array(json.dumps(header)), **stored)


def _set(*keys, value):
    def edit(header):
        node = header
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
        return header

    return edit


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside the actor weights: the zip's CRC no longer matches
    path.write_bytes(bytes(data))


CORRUPTIONS = {
    "truncated zip": _truncate,
    "flipped byte": _flip_byte,
    "header a list": lambda p: _rewrite(p, lambda h: [h]),
    "header a string": lambda p: _rewrite(p, lambda h: "softarm-policy"),
    "string state ranges": lambda p: _rewrite(p, _set("state_space", "low", value="0,0,0,0,0")),
    "string action ranges": lambda p: _rewrite(p, _set("action_space", "high", value=["0.02"] * 5)),
    "string amplitude ranges": lambda p: _rewrite(p, _set("amplitude_ranges", value="0.03")),
    "string rbf centres": lambda p: _rewrite(p, _set("rbf", "centers", value="3")),
    "layout not a dict": lambda p: _rewrite(p, _set("layout", value=7)),
    "metadata not a dict": lambda p: _rewrite(p, _set("metadata", value=[1])),
}


@pytest.mark.parametrize("corrupt", CORRUPTIONS.values(), ids=CORRUPTIONS.keys())
def test_a_corrupt_policy_file_raises_policy_error(tmp_path, corrupt):
    path = make_policy().save(tmp_path / "policy.npz")
    corrupt(path)
    with pytest.raises(PolicyError, match="policy.npz"):
        Policy.load(path)


def _nan_actor(p: Path) -> None:
    pol = Policy.load(p)
    actor = pol.agent.actor_weights.copy()
    actor[3, 1] = np.nan
    _rewrite(p, actor=actor)


def _inf_critic(p: Path) -> None:
    pol = Policy.load(p)
    critic = pol.agent.critic_weights.copy()
    critic[0] = np.inf
    _rewrite(p, critic=critic)


INVALID = {
    "NaN actor": (_nan_actor, "non-finite"),
    "inf critic": (_inf_critic, "non-finite"),
    "actor of another shape": (lambda p: _rewrite(p, actor=np.zeros((243, 4))), "actor"),
    "critic of another shape": (lambda p: _rewrite(p, critic=np.zeros((243, 2))), "critic"),
    "string weights": (lambda p: _rewrite(p, critic=np.array(["1"] * 243)), "critic"),
    "action low >= high": (
        lambda p: _rewrite(p, _set("action_space", "low", value=[0.03, 0.005, 0.005, 1.8, 3.9])),
        "action",
    ),
    "negative amplitude range": (
        lambda p: _rewrite(p, _set("amplitude_ranges", value=[0.03, -0.04, 0.01])),
        "amplitude_ranges",
    ),
    "zero amplitude range": (
        lambda p: _rewrite(p, _set("amplitude_ranges", value=[0.03, 0.0, 0.01])),
        "amplitude_ranges",
    ),
    "NaN amplitude range": (
        lambda p: _rewrite(p, _set("amplitude_ranges", value=[0.03, float("nan"), 0.01])),
        "amplitude_ranges",
    ),
    "two amplitude ranges": (lambda p: _rewrite(p, _set("amplitude_ranges", value=[0.03, 0.04])), "amplitude_ranges"),
    "state box of 4": (lambda p: _rewrite(p, _set("state_space", "low", value=[0.0] * 4)), "state"),
    "state width 0": (
        lambda p: _rewrite(p, _set("state_space", "width", value=[0.01, 0.0, 0.01, 1.0, 6.283])),
        "state",
    ),
    "inf state low": (
        lambda p: _rewrite(p, _set("state_space", "low", value=[0.0, 0.0, float("inf"), 0.0, 0.0])),
        "state",
    ),
}


@pytest.mark.parametrize(("corrupt", "what"), INVALID.values(), ids=INVALID.keys())
def test_non_finite_or_mis_shaped_policies_are_refused_naming_file_and_fault(tmp_path, corrupt, what):
    path = make_policy().save(tmp_path / "policy.npz")
    corrupt(path)
    with pytest.raises(PolicyError, match="policy.npz") as info:
        Policy.load(path)
    assert what in str(info.value)


@pytest.mark.parametrize("which", ["actor", "critic"])
def test_saving_non_finite_weights_is_refused_and_leaves_the_file(tmp_path, which):
    path = make_policy().save(tmp_path / "policy.npz")
    old = path.read_bytes()
    pol = make_policy()
    getattr(pol.agent, f"{which}_weights")[1] = np.inf
    with pytest.raises(PolicyError, match="non-finite"):
        pol.save(path)
    assert path.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]


def test_saving_keeps_an_existing_files_mode_and_a_new_file_gets_the_umask_mode(tmp_path):
    path = make_policy().save(tmp_path / "policy.npz")
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    path.chmod(0o640)
    make_policy().save(path)
    assert path.stat().st_mode & 0o777 == 0o640


def test_orphaned_temporaries_are_found_and_removed(tmp_path):
    from softarm_core.atomic import remove_orphans

    path = make_policy().save(tmp_path / "policy.npz")
    orphans = [tmp_path / ".policy.npz.k2j4_x9a.tmp", tmp_path / ".policy.npz.abc.tmp"]
    keep = [tmp_path / ".other.npz.k2j4_x9a.tmp", tmp_path / "policy.npz.tmp", tmp_path / ".policy.npz.x.bak"]
    for p in orphans + keep:
        p.write_bytes(b"half a policy")
    removed = remove_orphans(path)
    assert sorted(removed) == sorted(orphans)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in [path, *keep])
    assert remove_orphans(tmp_path / "missing" / "policy.npz") == []


# --- the training loop's hot path, pinned to the general (batched) code --------------------


def test_single_state_unit_box_and_encoding_equal_the_batched_ones():
    from softarm_learner.rbf import _outer_chain

    rng = np.random.default_rng(8)
    states = CLOUD[:200] + rng.normal(0, 0.003, (200, 5)) * [1, 1, 1, 300, 300]  # some outside the box
    linear = StateSpace.from_features(CLOUD[:, [0, 1, 2, 3, 3]])  # no periodic phase
    for space in (SPACE, linear):
        enc = RBFEncoder(space, centers=5, width=0.8)
        batch_unit, batch_inside, batch_phi = space.to_unit(states), space.contains(states), enc.encode(states)
        assert not batch_inside.all() and batch_inside.any()
        for i, s in enumerate(states):
            unit = space.unit_one(s)
            np.testing.assert_array_equal(unit, batch_unit[i])
            assert space.contains_unit(unit) == batch_inside[i]
            assert space.contains_unit(unit, 0.1) == space.contains(s, 0.1)
            np.testing.assert_array_equal(enc.encode_unit(unit), batch_phi[i])
            np.testing.assert_array_equal(enc.encode(s), batch_phi[i])
    rows = rng.random((100, 5, 5))
    for r in rows:  # dgemm's rank-1 outer products are the broadcast's, bit for bit
        np.testing.assert_array_equal(_outer_chain(r), RBFEncoder._tensor(r[None])[0])


def test_target_reward_equals_the_vectorised_reward():
    from softarm_learner.reward import TargetReward, reward

    ranges = np.array([0.03, 0.04, 0.01])
    for target in CLOUD[:20]:
        r = TargetReward(target, ranges)
        np.testing.assert_array_equal([r(a) for a in CLOUD[20:120]], reward(target, CLOUD[20:120], ranges))


def test_action_box_from_unit_clips_like_np_clip():
    unit = np.random.default_rng(9).uniform(-0.5, 1.5, (50, 5))
    lo, hi = np.array(SIMULATION_ACTIONS.low), np.array(SIMULATION_ACTIONS.high)
    np.testing.assert_array_equal(SIMULATION_ACTIONS.from_unit(unit), lo + (hi - lo) * np.clip(unit, 0.0, 1.0))
    np.testing.assert_array_equal(SIMULATION_ACTIONS.from_unit(unit[3]), SIMULATION_ACTIONS.from_unit(unit)[3])
    for u in unit[:10]:
        np.testing.assert_array_equal(SIMULATION_ACTIONS.from_unit_one(u.tolist()), SIMULATION_ACTIONS.from_unit(u))


@pytest.mark.parametrize("hindsight", [False, True])
@pytest.mark.parametrize("reward_value", [-0.2, -3.0])  # δ > 0 (actor moves) and δ < 0 (critic only)
def test_fused_cacla_step_equals_the_sequential_update_and_hindsight(hindsight, reward_value):
    rng = np.random.default_rng(11)
    fused, sequential = CACLA(RBFEncoder(SPACE, centers=5)), CACLA(RBFEncoder(SPACE, centers=5))
    for agent in (fused, sequential):
        agent.actor_weights[:] = np.random.default_rng(2).random(agent.actor_weights.shape)
        agent.critic_weights[:] = -np.random.default_rng(3).random(agent.critic_weights.shape)
    phis = np.empty((fused.encoder.size, 2), order="F")
    phis[:, 0], phis[:, 1] = fused.features(CLOUD[0]), fused.features(CLOUD[1])
    norm = float(phis[:, 0] @ phis[:, 0])
    for _ in range(5):
        action = rng.random(5)
        delta, outputs = fused.step(phis if hindsight else phis[:, 0], norm, action, reward_value, 0.3, 0.2)
        expected = sequential.update(phis[:, 0], action, reward_value, critic_rate=0.3, actor_rate=0.2, norm=norm)
        if hindsight:
            sequential.hindsight(phis[:, 1].copy(), action, 0.2)
        assert delta == pytest.approx(expected, rel=1e-12, abs=1e-15)
        assert (delta > 0) == (reward_value > -1.0)
        np.testing.assert_allclose(fused.actor_weights, sequential.actor_weights, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(fused.critic_weights, sequential.critic_weights, rtol=1e-12, atol=1e-15)
        # The outputs the step returns for the next proposal are the weights' at φ.
        np.testing.assert_allclose(outputs, sequential.outputs(phis[:, 0]), rtol=1e-12, atol=1e-15)


def test_weights_are_views_of_one_array_and_assignment_writes_into_it():
    agent = CACLA(RBFEncoder(SPACE, centers=3))
    view = agent.actor_weights
    agent.actor_weights = np.zeros(view.shape)
    agent.critic_weights += 2.0
    assert np.all(view == 0.0) and np.all(agent.critic_weights == 1.0)
    np.testing.assert_array_equal(agent.outputs(np.full(agent.encoder.size, 1.0)), [0.0] * 5 + [agent.encoder.size])
    with pytest.raises(ValueError):
        agent.actor_weights = np.zeros((4, 5))


def test_episode_trials_equal_explore_update_and_hindsight():
    from softarm_learner.learner import LearnSettings

    settings = LearnSettings(rate=0.1)
    pol, ref = make_policy(), make_policy()
    target = CLOUD[5]
    episode = pol.episode(target, settings, -1.0)
    rng, ref_rng = np.random.default_rng(4), np.random.default_rng(4)
    phi, last = ref.agent.features(target), -1.0
    for k in range(20):
        achieved = CLOUD[10 + k] if k % 3 else CLOUD[10 + k] + [0, 0, 1.0, 0, 0]  # some outside the box
        proposal = episode.propose(rng)
        unit = ref.agent.explore(phi, settings.exploration.sigma(last), ref_rng)
        np.testing.assert_allclose(proposal.unit, unit, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(proposal.action, ref.actions.from_unit(unit), rtol=1e-12)
        r = episode.observe(proposal, achieved)
        assert r == ref.reward(target, achieved)
        ref.agent.update(phi, unit, r, critic_rate=0.1, actor_rate=0.1)
        if ref.knows(achieved, 0.0):
            ref.agent.hindsight(ref.agent.features(achieved), unit, 0.1)
        last = r
    np.testing.assert_allclose(pol.agent.actor_weights, ref.agent.actor_weights, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pol.agent.critic_weights, ref.agent.critic_weights, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(episode.propose(rng, explore=False).unit, ref.agent.actor(phi), rtol=1e-12, atol=1e-15)
