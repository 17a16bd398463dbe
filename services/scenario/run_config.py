"""What a run started, exactly: every process's command line and the environment variables that
change what the services do, recorded by the scenario runner so that a log can be replayed with
the configuration that made it (services.tools.replay_check).

The record is JSON (`FORMAT`). The runner writes it to <run folder>/services.json and publishes it
once on the RUN_CONFIG channel, before any service starts, as a service_status_t whose `service`
is "scenario" and whose `message` is the JSON: the log alone suffices for a replay.

    {"format": "atlas-run-config/1", "mode": "lockstep" | "realtime", "lcm_url": ...,
     "python": sys.executable, "cwd": the repository, "code": {"commit": ..., "dirty": ...},
     "env": {the behaviour-changing variables every service was started with},
     "services": [{"name", "argv" (exactly as started, interpreter and --lcm-url included),
                   "launch_prefix", "is_sim"}, ...]}
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from services.common import lcm_util

FORMAT = "atlas-run-config/1"
FILE_NAME = "services.json"
# variables that change what a service computes or publishes (ATLAS_*: link faults, the kernel
# channel filter, counters, the planner's checkpoint; the numeric libraries' threading and JIT)
ENV_PREFIXES = ("ATLAS_", "NUMBA_", "OMP_", "OPENBLAS_", "MKL_")
ENV_NAMES = ("LCM_DEFAULT_URL", "PYTHONHASHSEED")
# of those, the ones naming where a service writes (a replay must not write into the run's folder)
ENV_OUTPUT_PATHS = ("ATLAS_COUNTERS_DIR", "ATLAS_PLANNER_CHECKPOINT", "ATLAS_LINK_FAULTS_STATS")


class RunConfigError(ValueError):
    pass


def behaviour_env(env: dict) -> dict:
    return {k: v for k, v in sorted(env.items()) if k.startswith(ENV_PREFIXES) or k in ENV_NAMES}


def code_version(repo: Path) -> dict:
    """The commit of the checkout that ran, and whether its tracked files had changes (None: no git)."""
    def git(*args):
        r = subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, timeout=10)
        return r.stdout.strip() if r.returncode == 0 else None

    try:
        commit = git("rev-parse", "HEAD")
        status = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def build(procs: list[tuple[str, list[str], list[str], bool]], url: str, env: dict, repo: Path) -> dict:
    """procs: (name, argv as started, launch prefix, is_sim) of every process of the run."""
    sim = next((argv for _, argv, _, is_sim in procs if is_sim), [])
    return {
        "format": FORMAT,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "mode": "realtime" if "--realtime" in sim else "lockstep",
        "lcm_url": url,
        "python": sys.executable,
        "cwd": str(repo),
        "code": code_version(repo),
        "env": behaviour_env(env),
        "services": [{"name": n, "argv": list(argv), "launch_prefix": list(prefix), "is_sim": is_sim}
                     for n, argv, prefix, is_sim in procs],
    }


def to_lcm(cfg: dict) -> bytes:
    return lcm_util.status_msg("scenario", 0, 0, json.dumps(cfg, sort_keys=True), 0.0, {}).encode()


def from_lcm(data: bytes) -> dict:
    from atlas_lcm import service_status_t

    try:
        msg = service_status_t.decode(data)
        cfg = json.loads(msg.message)
    except (ValueError, json.JSONDecodeError) as e:
        raise RunConfigError(f"{lcm_util.RUN_CONFIG} message does not decode: {e}") from None
    return _checked(cfg, f"the {lcm_util.RUN_CONFIG} message")


def _checked(cfg, where: str) -> dict:
    if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
        raise RunConfigError(f"{where}: not a {FORMAT} record")
    return cfg


def publish(url: str, cfg: dict) -> None:
    lc = lcm_util.make_lcm(url)
    lc.publish(lcm_util.RUN_CONFIG, to_lcm(cfg))


def write(run_dir: Path, cfg: dict) -> Path:
    path = Path(run_dir) / FILE_NAME
    path.write_text(json.dumps(cfg, indent=2) + "\n")
    return path


def load(log_path: str | Path) -> tuple[dict, str]:
    """(record, where it came from): the log's RUN_CONFIG message, else services.json beside the log.
    RunConfigError when there is neither (a log made before the runner recorded its configuration)."""
    from services.tools.lcmlog import read_events

    for ev in read_events(log_path):
        if ev.channel == lcm_util.RUN_CONFIG:
            return from_lcm(ev.data), f"{lcm_util.RUN_CONFIG} in the log"
    side = Path(log_path).parent / FILE_NAME
    if side.exists():
        try:
            cfg = json.loads(side.read_text())
        except json.JSONDecodeError as e:
            raise RunConfigError(f"{side}: {e}") from None
        return _checked(cfg, str(side)), str(side)
    raise RunConfigError(f"{log_path}: no {lcm_util.RUN_CONFIG} message in the log and no {FILE_NAME} "
                         "beside it (a log from before the runner recorded its services' command lines)")


def service(cfg: dict, name: str) -> dict:
    for s in cfg["services"]:
        if s["name"] == name:
            return s
    names = ", ".join(s["name"] for s in cfg["services"])
    raise RunConfigError(f"this run started no {name!r} (it started {names})")


def module_argv(argv: list[str]) -> list[str]:
    """[module, args...] of a recorded `python -m module args... --lcm-url URL` command line: the
    interpreter and the run's --lcm-url taken off (the replay gives its own)."""
    try:
        i = argv.index("-m")
    except ValueError:
        raise RunConfigError(f"not a `python -m MODULE` command line: {argv}") from None
    rest, out, k = argv[i + 1:], [], 0
    while k < len(rest):
        if rest[k] == "--lcm-url":
            k += 2
            continue
        if rest[k].startswith("--lcm-url="):
            k += 1
            continue
        out.append(rest[k])
        k += 1
    if not out:
        raise RunConfigError(f"no module in {argv}")
    return out


def replay_env(cfg: dict, scratch: Path) -> dict:
    """The recorded behaviour variables for a replayed service, the ones naming the run's output files
    pointed into `scratch` instead (a replayed planner must not resume from the run's checkpoint)."""
    env = dict(cfg.get("env") or {})
    env.pop("LCM_DEFAULT_URL", None)
    for k in ENV_OUTPUT_PATHS:
        if k in env:
            p = scratch / Path(env[k]).name
            if k != "ATLAS_PLANNER_CHECKPOINT":
                p.mkdir(parents=True, exist_ok=True)
            env[k] = str(p)
    return env


def current_env_differences(cfg: dict) -> list[str]:
    """Behaviour variables set here (the replaying shell) that the run did not have: the replay
    does not pass them on, but says so."""
    rec = cfg.get("env") or {}
    return sorted(k for k in behaviour_env(dict(os.environ)) if k not in rec and k != "LCM_DEFAULT_URL")
