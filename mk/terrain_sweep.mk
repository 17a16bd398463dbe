# Terrain sweep (issue 16; services/scenario/terrain_sweep.py): the default configuration on stairs
# (rise 0.1-0.2 m x tread 0.3-0.4 m, up and down), slopes 0.1-0.4 rad up and down, rough seeds 1-10.
#   make terrain-sweep [TERRAIN_SWEEP_ARGS='--jobs 2 --only slope0.2']   table, runs/terrain_sweep.{json,md,png}
TERRAIN_SWEEP_ARGS ?=

.PHONY: terrain-sweep

terrain-sweep: $(STAMP_KERNELS)
	$(PY) -m services.scenario.terrain_sweep $(TERRAIN_SWEEP_ARGS)
