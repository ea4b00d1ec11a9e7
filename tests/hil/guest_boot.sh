#!/bin/sh
# Guest entry (hilcmd=): runs the RPC agent with the interpreter the host's tests run
# (kernel command line hilpy=PATH, see hil.prerequisites.guest_python).
cd "$(dirname "$0")/../.." || exit 1
PY=$(tr ' ' '\n' < /proc/cmdline | sed -n 's/^hilpy=//p')
if [ -z "$PY" ] || [ ! -x "$PY" ]; then
  echo "[guest] missing prerequisite: interpreter '$PY' not found in the guest (host paths below /tmp or /run are hidden)"
  exit 1
fi
echo "[guest] uptime $(cut -d' ' -f1 /proc/uptime) starting agent with $PY"
PYTHONDONTWRITEBYTECODE=1 exec "$PY" tests/hil/guest_agent.py
