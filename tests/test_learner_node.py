"""learner_node in the running node graph on the simulated rig, seen only through ROS.

One graph per module (tests/conftest.py's ``graph``), each node its own process from
ros_ws/install: sim_node owns simulated time (publish_clock, time_scale 5), cpg_node,
estimator_node and learner_node run on use_sim_time, so every settle wait runs several times
faster than real time. The policy is trained once per session by ``softarm-experiment --quick
--epochs 2`` (generalisation error ~0.03). Learner processes: one shared by the reproduce,
refusal, progress and pre-emption tests, one for learning and saving, one started without a
policy.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from graph_support import (
    FINAL,
    NS,
    SETTLE_S,
    STARTUP,
    LearnerFactory,
    Probe,
    held_out,
    request_id,
    target_request,
)
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

import helpers
from softarm_core.layout import ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_interfaces.srv import SetTarget
from softarm_learner.policy import Policy
from softarm_learner.reward import error
from softarm_ros.stamps import stamp_to_seconds
from softarm_sim.plant import ExactPlant

pytestmark = pytest.mark.graph


# ================================================================== the shared learner


class TestSharedLearner:
    """reproduce, refusals, progress and pre-emption on one learner process."""

    def test_reproduce_held_out_targets_through_the_graph(
        self, learner, probe: Probe, procs: helpers.ProcessManager, trained: Path, workspace: dict[str, np.ndarray]
    ) -> None:
        policy = Policy.load(trained / "policy.npz")
        targets = held_out(workspace, 12)
        errors, walls, sims = [], [], []
        probe.client(SetTarget, f"{NS}/learner/set_target")  # discovery is not what is timed here
        sim_now: list[float] = []
        clock = probe.node.create_subscription(
            Clock, "/clock", lambda m: sim_now.append(stamp_to_seconds(m.clock)), QoSProfile(depth=1)
        )
        probe.spin_until(lambda: sim_now, STARTUP, "/clock")
        for t in targets:
            start, sim_start = time.monotonic(), sim_now[-1]
            resp = probe.set_target(t)
            probe.spin_until(lambda t0=sim_start: sim_now[-1] > t0, STARTUP, "/clock after the response")
            walls.append(time.monotonic() - start)
            sims.append(sim_now[-1] - sim_start)
            assert resp.success, resp.message + "\n" + procs.output(learner)
            assert resp.iterations == 1 and resp.message.startswith("reproduced")
            np.testing.assert_allclose(resp.cpg_params, policy.predict(t), rtol=1e-9)  # the mean, no noise
            assert np.all(np.isfinite(resp.achieved))
            assert resp.error == pytest.approx(float(error(t, np.array(resp.achieved), policy.amplitude_ranges)))
            errors.append(resp.error)
        print(
            f"reproduce: mean error {np.mean(errors):.4f} over {len(errors)} held-out targets, "
            f"wall per request median {np.median(walls):.2f} s (max {max(walls):.2f} s), "
            f"sim per request median {np.median(sims):.2f} s"
        )
        probe.node.destroy_subscription(clock)
        assert np.mean(errors) <= 0.15, errors
        # Every answer waited out the settle time on the sim clock (its features are stamped after
        # it): sim time is what the node's waits follow. A wall time proves nothing on a loaded
        # machine, so that figure is only printed.
        assert min(sims) >= SETTLE_S - 1e-3, sims

    @pytest.mark.parametrize(
        ("overrides", "reason"),
        [
            ({"amplitude_x": math.nan}, "finite"),
            ({"phase_zx": math.inf}, "finite"),
            ({"amplitude_y": -0.002}, ">= 0"),
            ({"amplitude_z": 5.0}, "absurd"),
            ({"amplitude_x": 0.5}, "outside what the policy knows"),
            ({"mode": "dance"}, "unknown mode"),
        ],
    )
    def test_refusals_and_the_node_keeps_serving(
        self,
        learner,
        probe: Probe,
        procs: helpers.ProcessManager,
        workspace: dict[str, np.ndarray],
        overrides: dict,
        reason: str,
    ) -> None:
        t = held_out(workspace, 1)[0]
        req = target_request(t)
        for k, v in overrides.items():
            setattr(req, k, v)
        resp = probe.call(SetTarget, f"{NS}/learner/set_target", req)
        assert not resp.success and resp.message.startswith("refused") and reason in resp.message, resp.message
        assert resp.iterations == 0
        assert learner.poll() is None, procs.output(learner)
        again = probe.set_target(t)
        assert again.success, again.message

    def test_wait_false_returns_at_once_and_progress_appears(
        self, learner, probe: Probe, workspace: dict[str, np.ndarray]
    ) -> None:
        t = held_out(workspace, 2)[1]
        start = time.monotonic()
        resp = probe.set_target(t, "learn", wait=False, max_iterations=3, tolerance=1e-6)
        answered = time.monotonic() - start
        assert resp.success and resp.message.startswith("accepted"), resp.message
        assert resp.iterations == 0
        rid = request_id(resp.message)
        done = probe.spin_until(
            lambda: [p for p in probe.progress_of(rid) if p["state"] in FINAL], 60.0, f"request #{rid} to finish"
        )
        final = done[-1]
        print(f"wait=false answered in {answered:.3f} s; 3 learn iterations took {time.monotonic() - start:.2f} s")
        assert final["state"] == "budget exhausted" and final["iteration"] == "3", final
        iterations = {p["iteration"] for p in probe.progress_of(rid)}
        assert {"1", "2", "3"} <= iterations
        for key in ("target", "mode", "iteration", "error", "sigma", "action", "state"):
            assert key in final
        # σ is 0 for Broyden's steps (refine: broyden), > 0 for CACLA's exploring trials
        assert final["mode"] == "learn" and math.isfinite(float(final["error"])) and float(final["sigma"]) >= 0

    def test_a_second_request_preempts_the_first(self, learner, probe: Probe, workspace: dict[str, np.ndarray]) -> None:
        first_target, second_target = held_out(workspace, 4)[2:4]
        # A long learn request waiting for its result: its service call blocks in the learner...
        first = probe.call_async(
            SetTarget,
            f"{NS}/learner/set_target",
            target_request(first_target, "learn", max_iterations=100000, tolerance=1e-9),
        )
        running = probe.spin_until(
            lambda: [p for p in probe.progress if p.get("max_iterations") == "100000" and p["iteration"] == "1"],
            60.0,
            "the long request to run an iteration",
        )
        rid = int(running[0]["request"])
        # ... and a second request still gets through and takes over.
        start = time.monotonic()
        second = probe.set_target(second_target)
        assert second.success and f"pre-empted request #{rid}" in second.message, second.message
        probe.spin_until(first.done, 10.0, "the pre-empted request's response")
        old = first.result()
        print(f"pre-empting reproduce request answered in {time.monotonic() - start:.2f} s")
        assert not old.success and "pre-empted by request" in old.message, old.message
        assert old.iterations >= 1
        assert probe.spin_until(lambda: any(p["state"] == "pre-empted" for p in probe.progress_of(rid)), 5.0)

    def test_a_graph_that_never_settles_fails_the_request_not_the_node(
        self, learner, probe: Probe, workspace: dict[str, np.ndarray]
    ) -> None:
        # Parameters are read per request: a dead time far beyond the wall-clock safety net.
        set_params(probe, settle_time_s=600.0, iteration_timeout_s=1.0)
        t = held_out(workspace, 1)[0]
        try:
            resp = probe.set_target(t)  # the wall-clock safety net answers, not the 600 s dead time
            assert not resp.success and resp.message.startswith("failed") and "within 1 s" in resp.message, resp.message
        finally:
            set_params(probe, settle_time_s=SETTLE_S, iteration_timeout_s=30.0)
        assert probe.set_target(t).success


def set_params(probe: Probe, **values: float) -> None:
    req = SetParameters.Request(
        parameters=[
            Parameter(name=k, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(v)))
            for k, v in values.items()
        ]
    )
    resp = probe.call(SetParameters, f"{NS}/learner_node/set_parameters", req)
    assert all(r.successful for r in resp.results), [r.reason for r in resp.results]


# ================================================================== learning and saving


def test_learn_improves_a_poor_target_and_policies_are_saved(
    own_learner: LearnerFactory,
    trained: Path,
    tmp_path: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    # Perturb the trained policy: every actor output halfway back to the centre of the box.
    policy = Policy.load(trained / "policy.npz")
    policy.agent.actor_weights[:] = 0.5 * policy.agent.actor_weights + 0.25
    perturbed, saved = tmp_path / "perturbed.npz", tmp_path / "saved.npz"
    policy.save(perturbed)
    # Rate 0.3: with it, 20 iterations cut this error to <= 0.5x for 16 of 16 exploration seeds
    # offline (exact plant); the node's default 0.2 is gentler on a policy that is mostly right.
    proc = own_learner(policy_file=perturbed, save_file=saved, learning_rate=0.3, refine="cacla")
    # The held-out target the perturbed policy fits worst (predicted with the exact steady
    # state; what counts below is measured through the graph).
    targets = held_out(workspace, 40)
    exact = ExactPlant(CPGConfig(frequency_hz=1.0), ModuleGeometry())
    t = targets[int(np.argmax(error(targets, exact.measure(policy.predict(targets)), policy.amplitude_ranges)))]
    before = probe.set_target(t)
    assert before.success, before.message + procs.output(proc)
    start = time.monotonic()
    learned = probe.set_target(t, "learn", max_iterations=20, tolerance=0.03, timeout=120.0)
    learn_wall = time.monotonic() - start
    assert learned.success, learned.message + procs.output(proc)
    assert 1 <= learned.iterations <= 20
    after = probe.set_target(t)
    print(
        f"learn: reproduce error {before.error:.3f} -> {after.error:.3f} after {learned.iterations} "
        f"iterations in {learn_wall:.1f} s wall ({learned.message})"
    )
    assert after.error < 0.7 * before.error, (before.error, after.error, learned.message)

    resp = probe.trigger("save_policy")
    assert resp.success and str(saved) in resp.message, resp.message
    loaded = Policy.load(saved)
    assert not np.allclose(loaded.agent.actor_weights, policy.agent.actor_weights)  # it learned
    np.testing.assert_allclose(loaded.predict(t), after.cpg_params, rtol=1e-9)
    assert not list(tmp_path.glob(".saved.npz.*"))  # atomic save leaves no temporary behind

    # Learn a little more, then stop the node: it saves on shutdown.
    more = probe.set_target(t, "learn", max_iterations=2, tolerance=1e-9)
    assert more.success, more.message
    mtime = saved.stat().st_mtime_ns
    assert procs.stop(proc) == 0, procs.output(proc)
    assert "saved policy" in procs.output(proc) and saved.stat().st_mtime_ns > mtime
    assert not np.array_equal(Policy.load(saved).agent.actor_weights, loaded.agent.actor_weights)


def test_without_a_policy_requests_are_refused_until_reload(
    own_learner: LearnerFactory,
    trained: Path,
    tmp_path: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    path = tmp_path / "later.npz"
    proc = own_learner(policy_file=path)
    t = held_out(workspace, 1)[0]
    resp = probe.set_target(t)
    assert not resp.success and "no policy loaded" in resp.message, resp.message
    assert "no policy file at" in procs.output(proc)
    assert not probe.trigger("save_policy").success

    path.write_bytes(b"not a policy")
    bad = probe.trigger("reload_policy")
    assert not bad.success and "not a readable policy" in bad.message, bad.message
    assert not probe.set_target(t).success

    shutil.copy(trained / "policy.npz", path)
    good = probe.trigger("reload_policy")
    assert good.success and "loaded policy" in good.message, good.message
    resp = probe.set_target(t)
    assert resp.success, resp.message
    assert procs.stop(proc) == 0
    assert "saved policy" not in procs.output(proc)  # nothing learned, nothing written
