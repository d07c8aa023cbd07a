#!/usr/bin/env bash
# The closed loop on the ROS graph: guidewire_sim_node and nav_policy_node (the shipped policy) on the
# simulator's truth topics, until Ctrl-C (which stops both). Subscribe from another shell, e.g.
#   ros2 topic echo /navigation/episode     (or python with rclpy: the topics of ARCHITECTURE.md)
#
# usage: scripts/run_closed_loop.sh [ANATOMY [MOTION [CENTERLINES]]]
#   ANATOMY      ybif | heart | liver | FILE.json            (default heart)
#   MOTION       none | sway | heart | breathing              (default: heart for heart, breathing for liver, else none)
#   CENTERLINES  truth (the current vessels: dynamic-update) | rest (none sent: the anatomy's rest centerlines)
# environment: ROS_DOMAIN_ID (default 0), RATE_FACTOR (sim seconds per wall second, default 1.0), SEED (0: the
#   simulator's initial rotations and targets, and for heart and liver the growth seed of the tree, Table I's = 0)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$root/.venv/bin"
[ -x "$bin/nav_policy_node" ] || { echo "run_closed_loop: run scripts/setup.sh first" >&2; exit 2; }
anatomy="${1:-heart}"
case "$anatomy" in heart) default_motion=heart ;; liver) default_motion=breathing ;; *) default_motion=none ;; esac
motion="${2:-$default_motion}"
centerlines="${3:-truth}"
case "$centerlines" in
  truth) remap_cl=(-r vessels/centerlines:=vessels/centerlines_truth) ;;
  rest) remap_cl=() ;;
  *) echo "run_closed_loop: CENTERLINES must be truth or rest, got '$centerlines'" >&2; exit 2 ;;
esac
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
pids=()
stop() { for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done; wait; }
trap stop INT TERM EXIT
"$bin/nav_policy_node" --ros-args -p "anatomy:=$anatomy" -p "anatomy_seed:=${SEED:-0}" \
  -r guidewire/tip_shape:=guidewire/shape_truth \
  "${remap_cl[@]}" & pids+=($!)
"$bin/guidewire_sim_node" --ros-args -p "anatomy:=$anatomy" -p "motion:=$motion" -p target:=random \
  -p "seed:=${SEED:-0}" -p "rate_factor:=${RATE_FACTOR:-1.0}" & pids+=($!)
wait -n
