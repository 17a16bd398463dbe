# Browser viewer (services/viewer).
#   make view [LCM_URL=...] [PORT=7000]                  live: the stack running on the LCM URL
#   make view LOG=runs/<run>/lcm.log [SPEED=1]           replay with play/pause, speed and a time slider
#   make view-snapshot LOG=... T=<sim s> OUT=shot.png    the page at sim time T, from headless Chromium
PORT ?= 7000
T ?=

.PHONY: view view-snapshot

view: $(STAMP_TYPES)
	$(PY) -m services.viewer $(if $(LOG),--log '$(LOG)' --speed $(SPEED)) --port $(PORT) \
		$(if $(LCM_URL),--lcm-url '$(LCM_URL)')

view-snapshot: $(STAMP_TYPES)
	@test -n "$(LOG)" -a -n "$(T)" -a -n "$(OUT)" || \
		{ echo "usage: make view-snapshot LOG=runs/<run>/lcm.log T=<sim time s> OUT=shot.png" >&2; exit 2; }
	$(PY) -m services.viewer.snapshot '$(LOG)' $(T) '$(OUT)'
