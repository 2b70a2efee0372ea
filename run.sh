#!/usr/bin/env bash
# Set up the local virtual environment (if needed) and run one task.
#   ./run.sh bake [OUTPUT]   bake samples/cornell_box.usda and print a summary
#   ./run.sh test [ARGS...]  run the test suite (pytest ARGS; default: all but the slow cases)
#   ./run.sh slow            run only the slow cases
set -euo pipefail
cd "$(dirname "$0")"
VENV=.venv
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for c in python3.11 python3; do command -v "$c" >/dev/null 2>&1 && { PY=$c; break; }; done
fi
stamp=$(sha256sum pyproject.toml | cut -c1-16)
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$VENV/.stamp" 2>/dev/null)" != "$stamp" ]; then
  echo "setting up $VENV (first run only) ..." >&2
  [ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
  log="$VENV/install.log"
  if ! { "$VENV/bin/python" -m pip install --upgrade pip && "$VENV/bin/python" -m pip install -e '.[test]'; } > "$log" 2>&1; then
    tail -n 30 "$log" >&2
    echo "error: installing the project into $VENV failed (full log: $log)" >&2
    exit 1
  fi
  echo "$stamp" > "$VENV/.stamp"
fi
task=${1:-}
shift || true
case "$task" in
  bake)
    out=${1:-out/cornell_box_baked.usda}
    mkdir -p "$(dirname "$out")"
    exec "$VENV/bin/radiosity-usd" bake samples/cornell_box.usda -o "$out"
    ;;
  test|slow)
    if [ "$task" = slow ]; then set -- -m slow "$@"; fi
    set +e
    "$VENV/bin/python" -m pytest -q "$@"
    rc=$?
    set -e
    if [ $rc -eq 5 ]; then
      if [ "$task" = slow ]; then echo "no slow tests selected" >&2; exit 0; fi
      echo "error: pytest collected no tests" >&2; exit 1
    fi
    exit $rc
    ;;
  *)
    echo "usage: ./run.sh bake [OUTPUT] | test [PYTEST ARGS] | slow" >&2
    exit 2
    ;;
esac
