#!/usr/bin/env bash
# Re-record the committed reference bag tests/data/bags/liver_reference/ (issue 37; see tests/data/bags/README.md):
# the simulated devices' output of the start of one liver episode with breathing, the wire driven by the shipped
# policy.
#
# usage: scripts/record_reference_bag.sh [--out DIR] [--sim-seconds S] [--rate-factor F] [--force]
#   --out DIR          bag directory to write (default tests/data/bags/liver_reference); must not exist unless
#   --force            (then it is replaced)
#   --sim-seconds S    seconds of sim time kept, from the first step every topic was recorded at (~0.07 s)
#                      (default 2.05: sim time 0 to 2 s is half a breathing cycle, end-inhale to end-exhale,
#                      every breathing level once; ~4.5 MB)
#   --rate-factor F    the simulator's sim seconds per wall second while recording (default 0.25, so the three
#                      nodes keep their pace on a loaded 2-core machine)
#
# 1. Starts, with the liver scenario's parameter file (guidewire_bringup/config/liver.yaml):
#      carm_sim_node       binning:=2 (128 x 128 32FC1 frames = the motion network's input), 15 Hz of sim time
#      nav_policy_node     the shipped policy on the simulator's truth (tip_shape:=shape_truth,
#                          centerlines:=centerlines_truth): it drives the wire; its commands are not recorded
#      guidewire_sim_node  liver, breathing, FBG on (the dense legacy-dense fibre, which tests/test_replay.py
#                          pins fbg_shape_node to), episode 0 from sim time 0 (started last: it is the clock)
#    and records with `gwnav bag record` the device and truth topics (TOPICS below) into a raw bag.
# 2. Writes DIR from the raw bag: the same topics, QoS profiles, definitions and serialized bytes (nothing is
#    re-encoded); the messages of S s of sim time from the first step at which every topic has begun (the
#    recorder's subscriptions match one after the other), with each latched topic's newest message before it;
#    each logged at the recording's first wall stamp plus its sim stamp (header.stamp; /clock's value), those of
#    one stamp in a fixed order (ORDER below). So the bag plays in real sim time whatever speed the recording
#    machine managed, and every re-recording has the same timing.
# Logs and the raw bag stay in a temporary folder (printed). Every process it started is stopped by PID on exit,
# error, Ctrl-C or SIGTERM. Environment: ROS_DOMAIN_ID (default: a free id in 1..101, reserved with the tests'
# lock files in /tmp, so no test or other recording shares it); ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$root/.venv/bin"
params="$root/ros_ws/src/guidewire_bringup/guidewire_bringup/config/liver.yaml"
out="$root/tests/data/bags/liver_reference"
sim_seconds=2.05
rate_factor=0.25
force=0
TOPICS=(/clock /joint_states fluoro/image fluoro/camera_info fluoro/extrinsics fbg/strain guidewire/introducer_pose
        guidewire/shape_truth vessels/centerlines_truth navigation/target navigation/episode)

while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --sim-seconds) sim_seconds="$2"; shift 2 ;;
    --rate-factor) rate_factor="$2"; shift 2 ;;
    --force) force=1; shift ;;
    -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) echo "record_reference_bag: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ -x "$bin/guidewire_sim_node" ] || { echo "record_reference_bag: run 'bash scripts/setup.sh' first" >&2; exit 2; }
if [ -e "$out" ] && [ "$force" != 1 ]; then
  echo "record_reference_bag: $out exists (use --force to replace it)" >&2; exit 2
fi
# wall seconds to record: the sim time wanted at the chosen rate, with room for a slower machine
wall=$("$bin/python" -c "import sys; s, f = map(float, sys.argv[1:]); assert 0 < s <= 60 and 0.01 <= f <= 1; \
print(round(2.0 * (s + 0.2) / f + 2.0, 1))" "$sim_seconds" "$rate_factor") \
  || { echo "record_reference_bag: need 0 < --sim-seconds <= 60 and 0.01 <= --rate-factor <= 1" >&2; exit 2; }
work="$(mktemp -d /tmp/record_reference_bag.XXXXXX)"
logs="$work/logs"; mkdir -p "$logs"
raw="$work/raw"

if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  for id in $(seq 1 101); do
    exec 9>"/tmp/gwnav-ros-domain-$id.lock"
    if flock -n 9; then export ROS_DOMAIN_ID=$id; break; fi
  done
  [ -n "${ROS_DOMAIN_ID:-}" ] || { echo "record_reference_bag: no free ROS domain id" >&2; exit 1; }
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export PYTHONUNBUFFERED=1 RCUTILS_COLORIZED_OUTPUT=0
echo "record_reference_bag: ROS_DOMAIN_ID=$ROS_DOMAIN_ID, rate factor $rate_factor, up to $wall s of wall time;" \
     "logs and the raw bag in $work"

pids=()
cleanup() {
  local p
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do
    for _ in $(seq 100); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$p" 2>/dev/null || true
  done
}
trap cleanup EXIT
trap 'exit 130' INT TERM

start() {   # start NAME ARGS...: a node in the background, its output in $logs/NAME.log
  local name="$1"; shift
  "$bin/$name" --ros-args --params-file "$params" "$@" >"$logs/$name.log" 2>&1 &
  pids+=($!)
}
wait_ready() {   # wait_ready NAME: until the node logged "NAME ready" (its models are loaded)
  local name="$1" pid="${pids[-1]}"
  for _ in $(seq 3000); do
    grep -q "$name ready" "$logs/$name.log" 2>/dev/null && return 0
    kill -0 "$pid" 2>/dev/null || { echo "record_reference_bag: $name exited:" >&2; tail -n 20 "$logs/$name.log" >&2
                                     exit 1; }
    sleep 0.1
  done
  echo "record_reference_bag: $name not ready after 300 s" >&2; exit 1
}

start carm_sim_node -p binning:=2; wait_ready carm_sim_node
start nav_policy_node -r guidewire/tip_shape:=guidewire/shape_truth -r vessels/centerlines:=vessels/centerlines_truth
wait_ready nav_policy_node
# the recorder polls for every topic's publisher, so it subscribes as soon as the simulator is constructed
"$bin/gwnav" bag record --out "$raw" --topics "${TOPICS[@]}" --duration "$wall" --discovery-timeout 300 \
  >"$logs/bag_record.log" 2>&1 &
rec=$!
pids+=($rec)
sleep 8      # the recorder's interpreter start (under load); step 2 trims to the steps every topic has
start guidewire_sim_node -p "rate_factor:=$rate_factor" -p fbg_sensor:=legacy-dense; wait_ready guidewire_sim_node
if ! wait "$rec"; then echo "record_reference_bag: the recorder failed:" >&2; cat "$logs/bag_record.log" >&2; exit 1; fi
cat "$logs/bag_record.log"
grep -h "episode" "$logs/guidewire_sim_node.log" | sed 's/^/  /' || true
cleanup; pids=()

rm -rf "$out"; mkdir -p "$(dirname "$out")"
"$bin/python" - "$raw" "$out" "$sim_seconds" <<'EOF'
"""Write the bag at sim time from the raw recording (step 2 of the script's header)."""
import sys

from rclpy.serialization import deserialize_message

from guidewire_bringup.core.bag_read import open_bag
from guidewire_bringup.core.bag_write import BagWriter
from guidewire_bringup.ros.bag_qos import message_class

raw, out, sim_seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
#: the order of the messages of one sim stamp: the clock, the latched state, what a sample is processed with
#: (joints, the introducer's pose, the C-arm's geometry), then the samples (the receive order is arbitrary, and a
#: fixed one makes the replays repeatable: fbg_shape_node and fluoro_motion_node use the newest pose / geometry)
ORDER = ['/clock', '/navigation/episode', '/navigation/target', '/vessels/centerlines_truth', '/joint_states',
         '/guidewire/introducer_pose', '/fbg/strain', '/guidewire/shape_truth', '/fluoro/camera_info',
         '/fluoro/extrinsics', '/fluoro/image']


def stamp_ns(msg) -> int:
    if hasattr(msg, 'clock'):
        s = msg.clock
    elif hasattr(msg, 'header'):
        s = msg.header.stamp
    else:                                   # MarkerArray
        s = msg.markers[0].header.stamp
    return s.sec * 1_000_000_000 + s.nanosec


with open_bag(raw) as bag:
    classes = {name: message_class(t.msgtype) for name, t in bag.topics.items()}
    rows = []
    for i, (topic, wall_ns, data) in enumerate(bag.messages()):
        rows.append((stamp_ns(deserialize_message(data, classes[topic])), ORDER.index(topic), i, topic, wall_ns,
                     data))
    clocks = [r[0] for r in rows if r[3] == '/clock']
    if not clocks:
        sys.exit('record_reference_bag: the raw bag has no /clock')
    # the recorder's subscriptions match one after the other: the bag starts at the first step at which every
    # topic has begun (the episode status is latched from the episode's start)
    firsts = {}
    for s, _, _, topic, _, _ in rows:
        firsts.setdefault(topic, s)
    missing = set(bag.topics) - set(firsts)
    if missing:
        sys.exit(f'record_reference_bag: nothing recorded on {sorted(missing)}')
    t0 = max(s for topic, s in firsts.items() if topic != '/navigation/episode')
    t0 = min(c for c in clocks if c >= t0)
    end = t0 + int(sim_seconds * 1e9)
    if max(clocks) < end:
        sys.exit(f'record_reference_bag: the simulator reached only {(max(clocks) - t0) / 1e9:.2f} s of sim time '
                 f'after the start; lower --rate-factor')
    wall0 = min(r[4] for r in rows)
    latched = {name for name, t in bag.topics.items()
               if t.qos_profiles and all(q.durability.name == 'TRANSIENT_LOCAL' for q in t.qos_profiles)}
    newest_before = {}       # a latched topic's newest message before the start is logged with the first step
    for s, rank, i, topic, _, data in rows:
        if topic in latched and s < t0:
            newest_before[topic] = (t0, rank, i, topic, data)
    for s, _, _, topic, _, _ in rows:
        if s == t0:
            newest_before.pop(topic, None)     # it has a message at the start itself
    kept = sorted([(s, rank, i, topic, data) for s, rank, i, topic, _, data in rows if t0 <= s <= end]
                  + list(newest_before.values()))
    clock_walls = [r[4] for r in rows if r[3] == '/clock']
    sim_rate = (max(clocks) - min(clocks)) / max(1, max(clock_walls) - min(clock_walls))
    with BagWriter(out) as w:
        for name, t in sorted(bag.topics.items()):
            w.add_topic(name, t.msgtype, t.qos_profiles, msgdef=t.msgdef or None, rihs01=t.rihs01 or None)
        for s, _, _, topic, data in kept:
            w.write(topic, wall0 + (s - t0), data)
print(f'record_reference_bag: sim time {t0 / 1e9:.3f} .. {end / 1e9:.3f} s (every topic has begun at the start), '
      f'{len(kept)} of {len(rows)} messages kept (the simulator ran at {sim_rate:.2f}x real time while recording) '
      f'-> {out}')
EOF
"$bin/gwnav" bag info "$out"
du -sh "$out"
