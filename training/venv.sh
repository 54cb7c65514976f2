#!/usr/bin/env bash
# Create (or reuse) the cached virtual environment for mqnav_training.
# Path: ${MQNAV_VENV:-$HOME/.cache/mqnav/venv-<first 12 hex of sha256(requirements.lock)>}
# The last line of stdout is the venv path:   VENV=$(training/venv.sh | tail -1)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
lock="$here/requirements.lock"
py="${PYTHON:-python3}"
hash="$(sha256sum "$lock" | cut -c1-12)"
venv="${MQNAV_VENV:-$HOME/.cache/mqnav/venv-$hash}"
stamp="$venv/.mqnav-installed-$hash"
if [ ! -f "$stamp" ]; then
  echo "venv.sh: creating $venv" >&2
  mkdir -p "$(dirname "$venv")"
  "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip >&2
  "$venv/bin/python" -m pip install --quiet -r "$lock" >&2
  "$venv/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e "$here" >&2
  touch "$stamp"
else
  # make sure the editable install points at this checkout (CI clones elsewhere)
  if ! "$venv/bin/python" -c "import mqnav_training, os, sys; sys.exit(0 if os.path.realpath(mqnav_training.__file__).startswith(os.path.realpath('$here')) else 1)" 2>/dev/null; then
    "$venv/bin/python" -m pip install --quiet --no-deps --no-build-isolation -e "$here" >&2
  fi
fi
echo "$venv"
