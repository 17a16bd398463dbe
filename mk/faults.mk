# Fault injection (docs/FAULTS.md, services/scenario/fault_suite.py).
#   make faults [FAULTS_ARGS='--only lossy_links']   the fault set, one run each; table in runs/faults.{json,md}
FAULTS_ARGS ?=

.PHONY: faults

faults: $(STAMP_KERNELS)
	$(PY) -m services.scenario.fault_suite $(FAULTS_ARGS)
