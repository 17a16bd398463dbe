"""The fast state read path (plain floats) against the array code it replaced
(reference_read.ReferenceAtlasSim): every sensor and ground-truth value bit for bit, compared as
the lcm-gen encoded bytes, over seeded runs with commands, a push, the fallback and a fall."""

from __future__ import annotations

import numpy as np
from reference_read import ReferenceAtlasSim
from sim_helpers import KD, KP, Q_NOMINAL

from services.common import atlas_model as am
from sim.core import AtlasSim, JointCommand, Push, SimConfig
from sim.messages import ground_truth_to_msg, sensors_to_msg


def wobble(k: int) -> JointCommand | None:
    """Wobbling PD torques (so that everything moves), no command for ticks 200-229 (fallback)."""
    if 200 <= k < 230:
        return None
    tau = np.sin(0.05 * k + np.arange(am.NUM_JOINTS)) * 20.0
    return JointCommand(tau, KP, KD, Q_NOMINAL, np.zeros(am.NUM_JOINTS))


def assert_same_runs(config: SimConfig, ticks: int, command) -> tuple:
    new, old = AtlasSim(config), ReferenceAtlasSim(config)
    try:
        for k in range(ticks + 1):
            if k > 0:
                for sim in (new, old):
                    sim.set_command(command(k))
                    sim.step()
            gn, go = new.ground_truth(), old.ground_truth()
            assert ground_truth_to_msg(gn).encode() == ground_truth_to_msg(go).encode(), f"tick {k}"
            sn, so = new.sensors(), old.sensors()
            assert sensors_to_msg(sn).encode() == sensors_to_msg(so).encode(), f"tick {k}"
            np.testing.assert_array_equal(new.applied_torque, old.applied_torque)
        return gn, new.counters
    finally:
        new.close()
        old.close()


def test_read_path_is_bit_identical_with_commands_push_and_fallback():
    push = Push(0.1, (150.0, -80.0, 0.0), 0.1)
    gt, counters = assert_same_runs(SimConfig(seed=3, pushes=(push,)), 400, wobble)
    assert counters["hold_ticks"] == 30 and gt.foot_contact.all() and not gt.fell


def test_read_path_is_bit_identical_through_a_fall():
    gt, counters = assert_same_runs(SimConfig(seed=4), 600, lambda k: None)  # damping only: it falls
    assert gt.non_foot_contact and counters["damping_ticks"] == 600
