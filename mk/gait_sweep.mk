# Gait sweep (issue 16; services/scenario/gait_sweep.py): the default configuration over a grid of
# step lengths x periods, widths, backward, sideways and turning in place, 12 footsteps each.
#   make gait-sweep [GAIT_SWEEP_ARGS='--jobs 2 --only L0.50_T0.80']   table, runs/gait_sweep.{json,md,png}
GAIT_SWEEP_ARGS ?=

.PHONY: gait-sweep

gait-sweep: $(STAMP_KERNELS)
	$(PY) -m services.scenario.gait_sweep $(GAIT_SWEEP_ARGS)
