#!/usr/bin/env bash
# The agent against a ROS 2 robot written with code nobody here wrote: scripts/ros2_robot.py
# (rosbags' CDR serializer and the official Zenoh Python binding, installed in .venv) plays
# the robot; `onboard run --io ros2` and `offboard run` are the release binaries. Runs both
# forms (rmw_zenoh, bridge) with both command types; each must reach its goal past the pole.
# Usage: scripts/ros2-e2e.sh   (after `cargo build --release`)
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/pip install --quiet --disable-pip-version-check "rosbags==0.11.9" "eclipse-zenoh==1.10.2"
tmp="$(mktemp -d)"
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; rm -rf "$tmp"; }
trap cleanup EXIT
free_port() { .venv/bin/python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
failed=0
for combo in "rmw_zenoh Twist current" "rmw_zenoh TwistStamped keyed" "bridge Twist current" "bridge TwistStamped current"; do
  read -r format cmd_type attachment <<< "$combo"
  port="$(free_port)"
  ep="tcp/127.0.0.1:$port"
  cat > "$tmp/ros2.toml" <<TOML
[ros2]
format = "$format"
cmd_type = "$cmd_type"
attachment = "$attachment"
lidar_mount = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
TOML
  ./target/release/onboard run --robot g1 --io ros2 --ros2-config "$tmp/ros2.toml" --listen "$ep" 2> "$tmp/agent.log" &
  agent=$!
  ./target/release/offboard run --robot g1 --connect "$ep" 2> "$tmp/planner.log" &
  planner=$!
  pids=("$agent" "$planner")
  if timeout 120 .venv/bin/python scripts/ros2_robot.py --connect "$ep" --format "$format" \
      --cmd-type "$cmd_type" --attachment "$attachment"; then
    echo "ros2 e2e: $format $cmd_type ($attachment): ok"
  else
    echo "ros2 e2e: $format $cmd_type ($attachment): FAILED"; tail -20 "$tmp/agent.log" "$tmp/planner.log"
    failed=1
  fi
  kill -TERM "$agent" "$planner" 2>/dev/null || true
  wait "$agent" "$planner" 2>/dev/null || true
  grep "onboard: ros2:" "$tmp/agent.log" || true
done
exit "$failed"
