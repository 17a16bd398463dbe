"""The one override path (services/common/overrides.py): `--set PATH=VALUE` parsed once, merged into
every service's config dataclass with type checks, and the scenario registry's configs passed to
the services as those options."""

from __future__ import annotations

import dataclasses
import json

import pytest

from services.common.overrides import ConfigError, deep_update, merge, parse_sets, set_args
from services.controller.config import ControllerConfig
from services.estimator.core import EstimatorConfig
from services.planner.config import PlannerConfig


def test_parse_sets_nests_dotted_paths_and_reads_json():
    got = parse_sets(["contact.mu=0.5", "dt=0.002", "solver.name=osqp", "a.b.c=[1, 2]", "x=null", "dt=0.001"])
    assert got == {"contact": {"mu": 0.5}, "dt": 0.001, "solver": {"name": "osqp"}, "a": {"b": {"c": [1, 2]}},
                   "x": None}
    for bad in ("mu", "=1", "contact.=1", "contact..mu=1"):
        with pytest.raises(ConfigError, match="expected SECTION.FIELD=VALUE"):
            parse_sets([bad])
    with pytest.raises(ConfigError, match="not a section"):
        parse_sets(["a=1", "a.b=2"])


def test_set_args_is_the_inverse_of_parse_sets():
    cfg = {"contact": {"toe_off_free_pitch": True, "mu": 0.5}, "swing_height_profile": "chord", "n": None}
    args = set_args(cfg)
    assert args == ["--set", "contact.toe_off_free_pitch=true", "--set", "contact.mu=0.5",
                    "--set", "swing_height_profile=\"chord\"", "--set", "n=null"]
    assert parse_sets(args[1::2]) == cfg
    assert deep_update({"a": {"b": 1, "c": 2}, "d": 3}, {"a": {"c": 4}}) == {"a": {"b": 1, "c": 4}, "d": 3}


def test_merge_checks_names_and_types():
    with pytest.raises(ConfigError, match=r"contact\.nope: unknown field of ContactConfig \(known: mu, "):
        merge(ControllerConfig(), {"contact": {"nope": 1}})
    with pytest.raises(ConfigError, match="contact is a section: set its fields"):
        merge(ControllerConfig(), {"contact": 1})
    contact = dataclasses.replace(ControllerConfig().contact, mu=0.5)
    assert merge(ControllerConfig(), {"contact": contact}).contact is contact  # a whole section
    with pytest.raises(ConfigError, match="solver.max_iter: expected an integer"):
        merge(ControllerConfig(), {"solver": {"max_iter": 1.5}})
    with pytest.raises(ConfigError, match="expected true/false"):
        merge(ControllerConfig(), {"solver": {"warm_start": 1}})
    cfg = merge(PlannerConfig(), {"com_height_double_support_m": 0.74, "weights": {"r_cop": 9000},
                                  "solver": {"line_search": [1, 0.5]}})
    assert cfg.com_height_double_support_m == 0.74 and cfg.solver.line_search == (1.0, 0.5)
    assert type(cfg.weights.r_cop) is float and cfg.weights.q_z == PlannerConfig().weights.q_z
    assert merge(cfg, {"com_height_double_support_m": None}).com_height_double_support_m is None
    with pytest.raises(ConfigError, match=r"limits.feet_relative_yaw_range_rad: expected 2 values"):
        merge(PlannerConfig(), {"limits": {"feet_relative_yaw_range_rad": [0.1]}})
    with pytest.raises(ValueError, match="swing_apex_fraction"):  # the dataclass's own checks still run
        merge(PlannerConfig(), {"swing_apex_fraction": 0.9})


def _leaves(obj, prefix=""):
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _leaves(v, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", v


@pytest.mark.parametrize("config", [ControllerConfig(), PlannerConfig(), EstimatorConfig()],
                         ids=lambda c: type(c).__name__)
def test_every_field_of_every_service_config_can_be_set(config):
    """Each field set to its own value through --set text gives the same config back."""
    items = [f"{path}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for path, v in _leaves(config)]
    assert merge(config, parse_sets(items)) == config


def test_the_nodes_refuse_unknown_fields_naming_them(capsys):
    from services.controller.node import build_parser as controller_parser
    from services.controller.node import config_from_args as controller_config
    from services.estimator.node import config_from_args as estimator_config
    from services.estimator.node import make_parser as estimator_parser
    from services.planner.node import build_parser as planner_parser
    from services.planner.node import config_from_args as planner_config

    for parser, config, item, want in (
        (controller_parser, controller_config, "gains.kp_comm=1", "gains.kp_comm: unknown field of Gains"),
        (planner_parser, planner_config, "swing_clearance=0.1",
         "swing_clearance: unknown field of PlannerConfig"),
        (estimator_parser, estimator_config, "base.sigma_q=1", "base.sigma_q: unknown field of BaseKFConfig"),
    ):
        ap = parser()
        with pytest.raises(SystemExit):
            config(ap, ap.parse_args(["--set", item]))
        assert want in capsys.readouterr().err


def test_planner_aliases_and_set_give_one_config():
    from services.planner.node import build_parser, config_from_args

    ap = build_parser()
    alias = config_from_args(ap, ap.parse_args(["--swing-clearance", "0.07", "--com-height", "0.72",
                                                "--swing-height-profile", "chord"]))
    sets = config_from_args(ap, ap.parse_args(set_args({"swing_clearance_m": 0.07, "com_height_m": 0.72,
                                                        "swing_height_profile": "chord"})))
    assert alias == sets and alias.swing_clearance_m == 0.07
    both = config_from_args(ap, ap.parse_args(["--swing-clearance", "0.07",
                                               "--set", "swing_clearance_m=0.1"]))
    assert both.swing_clearance_m == 0.1  # --set is applied last


def test_solver_names_come_from_the_registry():
    from services.controller.node import build_parser
    from services.controller.qp import SOLVERS
    from services.scenario.cli import common_parser

    for ap in (build_parser(), common_parser("x")):
        action = next(a for a in ap._actions if a.dest == "solver")
        assert list(action.choices) == list(SOLVERS)


@pytest.mark.parametrize("name", ["flat", "long_steps", "slope", "stairs", "rough", "ci_walk", "sway",
                                  "one_foot"])
def test_scenario_configs_reach_the_services(name):
    """Each scenario's config dicts become the services' --set options in one place
    (scenarios.service): the services' own parsers rebuild exactly those configs."""
    from services.controller.config import load_config
    from services.controller.node import build_parser as controller_parser
    from services.controller.node import config_from_args as controller_config
    from services.estimator.core import estimator_config
    from services.estimator.node import config_from_args as est_config
    from services.estimator.node import make_parser as estimator_parser
    from services.planner.node import build_parser as planner_parser
    from services.planner.node import config_from_args as planner_config
    from services.scenario import scenarios as sc
    from services.scenario.cli import common_parser

    args = common_parser("x").parse_args([name, "--controller-set", "weights.w_qdd=0.2"])
    built = {p.name: p.argv for p in sc.SCENARIOS[name](args).services}
    parsers = {"controller": (controller_parser, controller_config),
               "planner": (planner_parser, planner_config), "estimator": (estimator_parser, est_config)}
    got = {}
    for service, argv in built.items():
        assert argv[0] == f"services.{service}"
        parser, config = parsers[service]
        ap = parser()
        got[service] = config(ap, ap.parse_args(argv[1:]))
    assert got["controller"].weights.w_qdd == 0.2  # the command line's override on top
    # every scenario runs the default configurations (issue 16); the gait is the planner's rules'
    assert got["controller"] == load_config(weights={"w_qdd": 0.2})
    if "estimator" in got:
        assert got["estimator"] == estimator_config()
    if "planner" in got:
        assert got["planner"] == PlannerConfig(mass_kg=got["planner"].mass_kg)
    if name == "sway":
        assert "--sway-hz" in built["controller"] and "0.5" in built["controller"]


@pytest.mark.parametrize("argv,expected", [
    (["flat"], 0.0),  # lockstep: commands applied at the tick they answer
    (["flat", "--realtime"], 2.0),  # the sim's one-tick pacing + the chain's median latency
    (["flat", "--realtime", "--realtime-delay-ticks", "2"], 3.0),
    (["flat", "--realtime", "--realtime-delay-ticks", "2", "--controller-set", "predict_ticks=1"], 1.0),
])
def test_the_controller_predicts_as_far_as_the_sim_delays(argv, expected):
    """The controller's delay compensation (ControllerConfig.predict_ticks) as the controller
    process resolves it from the scenario's command line."""
    from services.controller.config import resolve_predict_ticks
    from services.controller.node import build_parser, config_from_args
    from services.scenario import scenarios as sc
    from services.scenario.cli import common_parser

    args = common_parser("x").parse_args(argv)
    ctrl_argv = next(p.argv for p in sc.SCENARIOS["flat"](args).services if p.name == "controller")
    ap = build_parser()
    cargs = ap.parse_args(ctrl_argv[1:])
    assert resolve_predict_ticks(config_from_args(ap, cargs), cargs.realtime).predict_ticks == expected
