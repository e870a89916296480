# Sourced by scripts/selfex (LOCK=run) and scripts/test (LOCK=test): makes $VENV (.venv) from the lock.
#
# Every call checks the installed versions against the lock the venv was built from
# (scripts/lockcheck.py, a fraction of a second). On any difference, a version moved by hand,
# a locked package missing or one the lock does not name, the venv is built again from scratch
# with hashes checked, so nothing kept from an earlier install can change a result. A venv built
# from a lock that holds every pin of the one asked for serves it too (test.txt covers run.txt).
# LOCK_EXTRA=1 accepts packages installed beside the lock's (scripts/mutation's mutmut).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${VENV:-$ROOT/.venv}"
PYTHON="${PYTHON:-python3}"
LOCK="${LOCK:-run}"
_selfex_as_locked() {
    local built
    [ -x "$VENV/bin/python" ] && built="$(cat "$VENV/.selfex-lock" 2>/dev/null)" && [ -f "$ROOT/requirements/$built.txt" ] \
        || return 1
    # one interpreter start: the versions, the lock asked for, and this checkout installed editable
    "$VENV/bin/python" "$ROOT/scripts/lockcheck.py" "$ROOT/requirements/$built.txt" \
        --covers "$ROOT/requirements/$LOCK.txt" --project "$ROOT" ${LOCK_EXTRA:+--allow-extra} >&2
}
if ! _selfex_as_locked; then
    echo "bootstrap: building $VENV from requirements/$LOCK.txt (the first time: a few minutes)" >&2
    rm -rf "$VENV"
    "$PYTHON" -m venv "$VENV"
    "$VENV/bin/python" -m pip install --quiet --require-hashes --no-deps -r "$ROOT/requirements/$LOCK.txt"
    "$VENV/bin/python" -m pip install --quiet --no-deps -e "$ROOT"
    echo "$LOCK" > "$VENV/.selfex-lock"
    "$VENV/bin/python" "$ROOT/scripts/lockcheck.py" "$ROOT/requirements/$LOCK.txt" >&2
fi
unset -f _selfex_as_locked
export MUJOCO_GL="${MUJOCO_GL:-egl}"
