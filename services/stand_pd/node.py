"""LCM shell of the stand_pd service: ATLAS_GROUND_TRUTH (or ATLAS_STATE) in, ATLAS_COMMAND out."""

from __future__ import annotations

import argparse

from services.common import lcm_util
from services.common.state import StateError
from services.stand_pd.core import JointCommand, StandPD


def command_msg(cmd: JointCommand, utime: int, tick: int, source: str):
    return lcm_util.joint_command_msg(
        utime, tick, cmd.tau, cmd.kp, cmd.kd, cmd.q_desired, cmd.v_desired, source
    )


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m services.stand_pd", description=__doc__)
    ap.add_argument("--lcm-url", default=None)
    ap.add_argument("--state", choices=["ground_truth", "estimated"], default="ground_truth")
    return ap


def main(argv=None) -> None:
    args = build_parser().parse_args(argv)
    log = lcm_util.setup_logging("stand_pd")
    from atlas_lcm import ground_truth_t, robot_state_t

    lc = lcm_util.make_lcm(args.lcm_url)
    core = StandPD()
    rejects = lcm_util.RejectCounter("stand_pd")
    last_cmd: list = []

    def on_state(channel, data):
        try:
            if args.state == "ground_truth":
                msg = ground_truth_t.decode(data).state
            else:
                msg = robot_state_t.decode(data)
            st = lcm_util.state_from_msg(msg)
        except (ValueError, StateError) as e:
            rejects.reject("bad_state", str(e))
            if last_cmd:  # hold the last safe command
                lc.publish(lcm_util.COMMAND, last_cmd[0])
            return
        out = command_msg(core.step(st), st.utime, st.tick, "stand_pd").encode()
        last_cmd[:] = [out]
        lc.publish(lcm_util.COMMAND, out)

    channel = lcm_util.GROUND_TRUTH if args.state == "ground_truth" else lcm_util.STATE
    lc.subscribe(channel, on_state)
    lcm_util.receive_only(lc, args.lcm_url, [channel], log)
    log.info("holding the nominal posture from %s on %s", channel, lcm_util.resolve_url(args.lcm_url))
    lcm_util.spin(lc, 100)
    if rejects.total:
        log.warning("rejected %d state messages: %s", rejects.total, dict(rejects.counts))
