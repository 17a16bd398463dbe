# Timing monitor, LCM spy, log playback and analysis (services/monitor, services/tools).
#   make spy [LCM_URL=...]                         lcm-spy decoding every project type
#   make replay LOG=runs/<run>/lcm.log [SPEED=1]   play a log back live on the LCM URL
#   make replay-check LOG=... [SERVICE=all]        re-run the services (all but the sim) on a log, as the run
#                                                  started them (its RUN_CONFIG record); compare outputs bit for bit
#   make analyze LOG=...                           plots + summary.md/json in the log's folder
#   make monitor-log LOG=...                       the monitor's timing numbers of a recorded log (JSON)
SPEED ?= 1
SERVICE ?= all
LCM_URL ?=
TOOLS_URL_ARG = $(if $(LCM_URL),--lcm-url '$(LCM_URL)')

define tools_need_log
	@test -n "$(LOG)" || { echo "usage: make $@ LOG=runs/<run>/lcm.log $(1)" >&2; exit 2; }
endef

.PHONY: spy replay replay-check analyze monitor-log

spy: $(STAMP_TYPES)
	$(PY) -m services.tools.spy $(TOOLS_URL_ARG)

replay: $(STAMP_TYPES)
	$(call tools_need_log,[SPEED=1])
	$(PY) -m services.tools.replay '$(LOG)' --speed $(SPEED) $(TOOLS_URL_ARG)

replay-check: $(STAMP_KERNELS)
	$(call tools_need_log,[SERVICE=all])
	$(PY) -m services.tools.replay_check '$(LOG)' --service $(SERVICE)

analyze: $(STAMP_TYPES)
	$(call tools_need_log,)
	$(PY) -m services.tools.analyze '$(LOG)'

monitor-log: $(STAMP_TYPES)
	$(call tools_need_log,)
	$(PY) -m services.monitor --from-log '$(LOG)'
