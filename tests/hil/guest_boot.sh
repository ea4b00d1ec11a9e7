#!/bin/sh
# Guest entry (hilcmd=): runs the RPC agent with the project's own venv python.
cd "$(dirname "$0")/../.." || exit 1
echo "[guest] uptime $(cut -d' ' -f1 /proc/uptime) starting agent"
PYTHONDONTWRITEBYTECODE=1 exec .venv/bin/python tests/hil/guest_agent.py
