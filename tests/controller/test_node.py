"""The LCM shell in process on memq://: every state answered once with its tick, status published."""

from __future__ import annotations

import numpy as np

from services.common import lcm_util
from services.controller.node import ControllerNode, balance_target, build_parser

from .conftest import make_controller, nominal_state


def test_node_answers_each_state_once(robot):
    import lcm
    from atlas_lcm import controller_status_t, ground_truth_t, joint_command_t

    lc = lcm.LCM("memq://")
    args = build_parser().parse_args(["--mode", "balance"])
    node = ControllerNode(lc, make_controller(robot), "ground_truth", "balance", balance_target(args))
    cmds, stats = [], []
    lc.subscribe(lcm_util.COMMAND, lambda c, d: cmds.append(joint_command_t.decode(d)))
    lc.subscribe(lcm_util.CONTROLLER_STATUS, lambda c, d: stats.append(controller_status_t.decode(d)))
    for tick in range(3):
        gt = ground_truth_t()
        st = nominal_state(robot, tick=tick)
        if tick == 1:
            st.q[9] = np.nan  # a bad state is still answered (held command, error status)
        gt.utime, gt.tick = st.utime, st.tick
        gt.state = lcm_util.state_to_msg(st)
        lc.publish(lcm_util.GROUND_TRUTH, gt.encode())
        for _ in range(3):
            lc.handle_timeout(50)
    assert [c.sensor_tick for c in cmds] == [0, 1, 2]
    assert [s.sensor_tick for s in stats] == [0, 1, 2]
    assert [s.qp_status for s in stats] == [0, 1, 0]
    assert stats[2].rejected_state_count == 1 and stats[0].solver == "daqp"
    assert all(np.all(np.isfinite(c.tau_commanded)) for c in cmds)
    assert cmds[1].tau_commanded == cmds[0].tau_commanded  # held
    assert node.ticks == 3
