#!/usr/bin/env bash
# The whole node graph for a scenario (the project's main job): guidewire_sim_node (robot + wire + FBG
# interrogator), carm_sim_node (C-arm), fbg_shape_node, fluoro_motion_node (motion network) and nav_policy_node,
# with the scenario's parameter file from ros_ws/src/guidewire_bringup/guidewire_bringup/config/.
#
# usage: scripts/run_graph.sh [--anatomy heart|liver|ybif|FILE.json] [--episodes N (0: until Ctrl-C)]
#          [--condition static|dynamic|dynamic-update] [--shape fbg|truth] [--centerlines predicted|truth|rest]
#          [--biplane] [--rate-factor F] [--catch-up-steps N] [--catch-up-backlog S] [--frame-nice N] [--device-nice N] [--seed S] [--out DIR] [--duration S]
#          [--record] [--json] [--help]
# Prints one line per episode and the success rate; writes DIR/summary.json, DIR/run.png, DIR/params.yaml,
# DIR/logs/. Stops every process it started on exit, error, Ctrl-C or SIGTERM.
# Environment: ROS_DOMAIN_ID (default 0); ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST: this host only).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="$root/.venv/bin/python"
[ -x "$root/.venv/bin/nav_policy_node" ] || { echo "run_graph: run 'bash scripts/setup.sh' first" >&2; exit 2; }
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
exec "$py" -m guidewire_bringup.run_graph "$@"
