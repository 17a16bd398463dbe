# Push sweep (issue 17; services/scenario/push_sweep.py): the largest 0.1 s pelvis push at mid single
# support a flat walk (0.45 m x 0.8 s, estimated state, in process, lockstep) survives, by bisection,
# in four directions, with fixed footsteps, with step adjustment in the DDP, and with tube replans.
#   make push-sweep [PUSH_SWEEP_ARGS='--jobs 2 --only away_from_stance']   table, runs/push_sweep.{json,md,png}
PUSH_SWEEP_ARGS ?=

.PHONY: push-sweep

push-sweep: $(STAMP_KERNELS)
	$(PY) -m services.scenario.push_sweep $(PUSH_SWEEP_ARGS)
