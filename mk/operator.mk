# Operator commands for a running stack (services/footsteps; README "Operator"): start one with
# `make scenario NAME=operator [ARGS='--terrain stairs --duration 300']`, which prints its LCM URL.
#   make walk-to LCM_URL=... X=2.0 [Y=0.5] [YAW=0.3] [WALK_TO_ARGS='--state ground_truth']
#   make teleop LCM_URL=...                  drive it from the keyboard (below)
X ?=
Y ?= 0
YAW ?= 0
WALK_TO_ARGS ?=

.PHONY: walk-to

walk-to: $(STAMP_TYPES)
	@test -n "$(X)" || { echo "usage: make walk-to LCM_URL=<the stack's URL> X=<m> [Y=<m>] [YAW=<rad>]" >&2; exit 2; }
	$(PY) -m services.footsteps.walk_to $(if $(LCM_URL),--lcm-url '$(LCM_URL)') --x $(X) --y $(Y) --yaw $(YAW) $(WALK_TO_ARGS)

# Velocity command mode (teleoperation): footsteps generated online from WALK_VELOCITY_COMMAND.
#   make teleop LCM_URL=... [TELEOP_ARGS='--state ground_truth']   w/s a/d q/e: speed, sideways, turn; space: stop; x: quit
TELEOP_ARGS ?=

.PHONY: teleop

teleop: $(STAMP_TYPES)
	$(PY) -m services.footsteps.teleop $(if $(LCM_URL),--lcm-url '$(LCM_URL)') --keys $(TELEOP_ARGS)
