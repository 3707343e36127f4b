#!/usr/bin/env bash
# Creates .venv with the pinned real MAVLink clients (pymavlink, MAVProxy) the black-box tests use.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
venv="$root/.venv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c 'import pymavlink, MAVProxy' 2>/dev/null; then
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$root/tests/python/requirements.txt"
fi
echo "$venv/bin/python"
