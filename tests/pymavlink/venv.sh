#!/usr/bin/env bash
# Creates (once per machine, cached by the hash of requirements.txt) a small virtual environment
# with pymavlink and prints its path on the last line.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
hash=$(sha256sum "$here/requirements.txt" | cut -c1-12)
venv="${XDG_CACHE_HOME:-$HOME/.cache}/mqnav/pymavlink-$hash"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import pymavlink" 2>/dev/null; then
  rm -rf "$venv"
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q -r "$here/requirements.txt"
fi
echo "$venv"
