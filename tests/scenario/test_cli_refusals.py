"""Bad input on the scenario command is refused before any process starts, with its reason."""

from __future__ import annotations

import pytest

from services.scenario import cli


@pytest.mark.parametrize("argv,reason", [
    (["flat", "--push", "garbage"], "push 'garbage': expected 'T:FX,FY,FZ:DURATION'"),
    (["flat", "--step-length", "3"], "the planner refuses this footstep plan: footstep 0: too long"),
    (["flat", "--step-length", "-1"], "footsteps refused: step length -1.0"),
    (["turn", "--step-length", "0.35", "--steps", "4", "--push", "1:0,0,0:-1"], "duration > 0 s"),
    (["flat", "--lan"], "--lan: packets would leave this host; set ATLAS_LCM_LAN=1"),
    (["flat", "--launch-prefix", "controller"], "expected SERVICE=COMMAND"),
    (["flat", "--launch-prefix", "viewer=ip netns exec b"], "this scenario runs no 'viewer'"),
    (["flat", "--planner-set", "swing_clearance=0.1"], "swing_clearance: unknown field of PlannerConfig"),
    (["flat", "--controller-set", "contact.mu=fast"], "contact.mu: expected a number, got 'fast'"),
    (["long_steps", "--estimator-set", "base.nope=1"], "base.nope: unknown field of BaseKFConfig"),
    (["stand", "--controller-set", "solver.name=cplex"], "solver.name = 'cplex': expected one of daqp"),
    (["flat", "--realtime-delay-ticks", "2"], "--realtime-delay-ticks 2: needs --realtime"),
    (["flat", "--realtime", "--realtime-delay-ticks", "-1"], "N >= 0"),
    (["flat", "--controller-set", "predict_ticks=-2"], "predict_ticks = -2.0: expected null or a number"),
])
def test_refused_up_front_with_the_reason(argv, reason, capsys, monkeypatch):
    monkeypatch.delenv("ATLAS_LCM_LAN", raising=False)
    started = []
    monkeypatch.setattr(cli, "run_stack", lambda *a, **k: started.append(a))  # no stack may start
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert reason in err, err
    assert not started
