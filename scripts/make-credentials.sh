#!/usr/bin/env bash
# Writes config/secrets/usrpwd.txt (the robot's user/password dictionary) with fresh random
# passwords for the users planner, sim and operator, and one Zenoh config per user
# (config/secrets/<user>.json5) that connects to ROBOT_ENDPOINT with those credentials; the
# planner's also checks callers against the dictionary (add --listen for the simulator).
# It also writes the message-signing keys to config/secrets/keys/ (operator.key signs goals,
# planner.key commands, robot.key odometry and lidar; 32 random bytes as hex each), which
# `onboard run`, `offboard run` and `sim-bridge run` take with --keys config/secrets/keys.
# Existing keys are kept: delete a file to replace it.
# Usage: scripts/make-credentials.sh [ROBOT_ENDPOINT]   (default tcp/192.168.1.10:7447)
set -euo pipefail
cd "$(dirname "$0")/.."
endpoint="${1:-tcp/192.168.1.10:7447}"
mkdir -p config/secrets
chmod 700 config/secrets
dict=config/secrets/usrpwd.txt
: > "$dict"
chmod 600 "$dict"
for user in planner sim operator; do
  password="$(head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n')"
  echo "$user:$password" >> "$dict"
  cat > "config/secrets/$user.json5" <<JSON
{
  mode: "peer",
  connect: { endpoints: ["$endpoint"], timeout_ms: -1,
             retry: { period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 } },
  scouting: { multicast: { enabled: false }, gossip: { enabled: false } },
  transport: { auth: { usrpwd: { user: "$user", password: "$password"$([ "$user" = planner ] && echo ', dictionary_file: "config/secrets/usrpwd.txt"') } } },
}
JSON
  chmod 600 "config/secrets/$user.json5"
done
mkdir -p config/secrets/keys
chmod 700 config/secrets/keys
for signer in operator planner robot; do
  key="config/secrets/keys/$signer.key"
  if [ ! -e "$key" ]; then
    (umask 077; head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$key")
  fi
done
echo "wrote $dict, config/secrets/{planner,sim,operator}.json5 and config/secrets/keys/{operator,planner,robot}.key"
